"""What the safety shield costs: an MPC agent's closed loop with and without it, side by side, and
the shield compiled (its posterior and its check) against its numpy reference.

    python benchmarks/shield_cost.py [--agents mpc-oracle impc-ais-safe] [--episodes 250] [--rho 0.6]
                                     [--repeats 2] [--json FILE]

Each agent runs the same seeded episodes (a vector env of 250) plain and as ``NAME-shielded``,
alternately, ``--repeats`` times; the ratio of the best wall times is printed with the unsafe
counts and mean travel times, so that the cost is read beside what it buys.  The shielded agents
also run with the shield in numpy (``ShieldConfig(compiled=False)`` and, but for the oracle, whose
shield has no posterior, ``PosteriorConfig(compiled=False)``), which must give the same episodes.
Last, the posterior kernel's first calls in a fresh process are timed, with an empty disk cache
(compiling) and with it (loading).

Target (the compiled-paths issue): a shielded AIS agent's time at most 1.3 times the plain one's.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from agents.shield import ShieldConfig
from evaluate.closed_loop import evaluate_agent

_NUMPY_SHIELD = ShieldConfig(compiled=False, posterior=dataclasses.replace(ShieldConfig().posterior, compiled=False))


def closed_loop(agent: str, episodes: int, rho: float, **kwargs) -> dict:
    """:func:`evaluate.closed_loop.evaluate_agent` of ``agent`` on seeds ``0..episodes-1``."""
    return evaluate_agent(agent, episodes, rho=rho, **kwargs)


def compare(agent: str, episodes: int, rho: float, repeats: int) -> dict:
    """Best wall times (s), unsafe counts and mean travel times of ``agent`` plain, shielded, and
    shielded with the numpy shield."""
    variants = {
        "plain": (agent, {}),
        "shielded": (agent + "-shielded", {}),
        "shielded_numpy": (agent + "-shielded", {"shield": _NUMPY_SHIELD}),
    }
    best, runs = dict.fromkeys(variants, np.inf), {}
    closed_loop(agent + "-shielded", 10, rho)  # untimed: loads models and kernels
    for _ in range(repeats):
        for key, (name, kwargs) in variants.items():
            runs[key] = closed_loop(name, episodes, rho, **kwargs)
            best[key] = min(best[key], runs[key]["seconds"])
    a, b = runs["shielded"], runs["shielded_numpy"]
    same = all(a[k] == b[k] for k in ("mean_travel_time", "mean_energy", "unsafe_episodes"))
    assert same, (
        "the compiled and the numpy shield gave different episodes (on a CPU with AVX-512, numpy's"
        " own loops round differently: docs/performance.md, 'Bits across CPUs')"
    )
    return {
        key: {
            "seconds": best[key],
            "unsafe": len(runs[key]["unsafe_episodes"]),
            "mean_travel_time": runs[key]["mean_travel_time"],
        }
        for key in variants
    }


def kernel_first_call() -> dict[str, float]:
    """Seconds of a first posterior update (tempering, resampling, moves) in a fresh process:
    with an empty disk cache (numba compiles the kernels) and then with that cache (it loads them)."""
    import os
    import subprocess
    import sys
    import tempfile

    probe = (  # its modules imported before the clock starts: the kernels alone are timed
        "import time, agents.bayes, merge_env.config, merge_env.driver; from evaluate.warmup import posterior;"
        "t = time.perf_counter(); posterior(); print(time.perf_counter() - t)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        compile_s, load_s = (
            float(
                subprocess.run(
                    [sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True
                ).stdout
            )
            for _ in range(2)
        )
    return {"compile_s": compile_s, "load_s": load_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["mpc-oracle", "impc-ais-safe"])
    parser.add_argument("--episodes", type=int, default=250)
    parser.add_argument("--rho", type=float, default=0.6)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--json", help="also write the figures to this JSON file")
    args = parser.parse_args()
    results = {agent: compare(agent, args.episodes, args.rho, args.repeats) for agent in args.agents}
    first_call = kernel_first_call()
    print(f"{args.episodes} episodes at rho = {args.rho}, best of {args.repeats}")
    print(f"{'agent':<24} {'variant':<27} {'s':>7} {'x plain':>8} {'unsafe':>7} {'travel (s)':>11}")
    for agent, rows in results.items():
        for key, r in rows.items():
            ratio = r["seconds"] / rows["plain"]["seconds"]
            label, travel = key.replace("_", " "), r["mean_travel_time"]
            print(f"{agent:<24} {label:<27} {r['seconds']:>7.1f} {ratio:>8.2f} {r['unsafe']:>7} {travel:>11.3f}")
        speedup = rows["shielded_numpy"]["seconds"] / rows["shielded"]["seconds"]
        print(f"{agent:<24} compiled shield: {speedup:.2f} times faster than the numpy one, the same episodes")
    print(
        f"posterior kernels, first call in a fresh process: {first_call['compile_s']:.1f} s compiling "
        f"(empty cache), {first_call['load_s']:.2f} s loading"
    )
    if args.json:
        from train.jobs.files import write_json

        write_json(args.json, {"closed_loop": results, "kernel_first_call_s": first_call, "arguments": vars(args)})


if __name__ == "__main__":
    main()
