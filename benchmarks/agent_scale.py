"""Time and peak memory per observation of an agent's decision as the batch grows.

    python benchmarks/agent_scale.py [--agent mpc-irl] [--sizes 100 1000 10000]

Each size runs in a fresh process (so that its peak resident memory is its own): a vector env of
that many episodes, ``--warmup`` decisions, then the mean of the next ``--calls`` decisions.  The
ratios to the smallest batch, printed side by side, show whether time and memory per observation
stay flat.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time

import numpy as np


def measure(agent: str, n: int, calls: int, warmup: int) -> dict:
    """Seconds per decision and peak memory (MB) of ``agent`` on ``n`` observations at once, after
    ``warmup`` decisions (``mpc-irl``'s estimator fits a window of up to 20 past steps)."""
    from agents import load_agent
    from merge_env import MergeRampVectorEnv

    env = MergeRampVectorEnv(n)
    obs, _ = env.reset(seed=0)
    policy = load_agent(agent, env=env)
    start = np.ones(n, bool)
    for _ in range(1 + warmup):
        actions, _ = policy.predict(obs, episode_start=start)
        obs, *_ = env.step(actions)
        start = np.zeros(n, bool)
    t0 = time.perf_counter()
    for _ in range(calls):
        actions, _ = policy.predict(obs, episode_start=np.zeros(n, bool))
        obs, *_ = env.step(actions)
    seconds = (time.perf_counter() - t0) / calls
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {"n": n, "seconds": seconds, "peak_mb": peak_mb}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="mpc-irl")
    parser.add_argument("--sizes", nargs="+", type=int, default=[100, 1000, 10_000])
    parser.add_argument("--calls", type=int, default=3, help="timed decisions (default: 3)")
    parser.add_argument("--warmup", type=int, default=20, help="decisions before the timed ones (default: 20)")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # a child process measures one size
    args = parser.parse_args()
    if args.one:
        print(json.dumps(measure(args.agent, args.one, args.calls, args.warmup)))
        return
    rows = []
    for n in args.sizes:
        cmd = [
            sys.executable,
            __file__,
            "--agent",
            args.agent,
            "--one",
            str(n),
            "--calls",
            str(args.calls),
            "--warmup",
            str(args.warmup),
        ]
        rows.append(json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout))
    base = rows[0]
    print(f"{args.agent}: one decision for a batch of N observations ({args.calls} calls after {args.warmup})")
    print(f"{'N':>7} {'ms/decision':>12} {'us/obs':>9} {'x smallest':>11} {'peak MB':>9} {'MB/1000 obs':>12}")
    for r in rows:
        per_obs = r["seconds"] / r["n"]
        ratio = per_obs / (base["seconds"] / base["n"])
        print(
            f"{r['n']:>7} {1e3 * r['seconds']:>12.1f} {1e6 * per_obs:>9.1f} {ratio:>11.2f} {r['peak_mb']:>9.0f} "
            f"{1000 * r['peak_mb'] / r['n']:>12.1f}"
        )


if __name__ == "__main__":
    main()
