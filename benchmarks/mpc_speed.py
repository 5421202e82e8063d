"""MPC solve times side by side, in one process: IPOPT (the reference), SQP and the batched solver.

    python benchmarks/mpc_speed.py [--instances 200] [--json PATH]

IPOPT and SQP each solve every instance from a cold guess (zeros) and warm-started from IPOPT's
optimum shifted by one step, as in a receding horizon; each solver is timed on its own, after one
untimed pass over the instances.  The batched solver, in numpy (its reference) and compiled on
one thread and on numba's threads (a thread a core), takes N = 1, 100 and 1000 problems at
once, from the two cold starts of the agent (hard braking, full acceleration); its time per
problem is compared with IPOPT's time per start, and the largest difference between the numpy
and the compiled plans is printed (the threads' plans must equal the one thread's).  The
compiled kernel's first call in a fresh process is timed with an empty disk cache (compiling)
and with the cache it wrote (loading).  Also the iterative agent's decision time with the
constant-velocity predictor at j_max = 3 (4 starts a solve; iterations 2 and 3 are skipped, as
cv's prediction does not depend on the plan), for one env and, amortised per episode-step, for
256 envs decided together, and impc-ais-safe's in one env (its AIS model's prediction, j_max = 3 iterations).
Targets: sqp <= 0.2 ms median a solve; the compiled batched solver <= 10 us a problem at
N = 1000 and <= 0.1 ms for one problem; a decision <= 0.2 ms median.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numba
import numpy as np

import merge_env
from agents import load_agent
from agents.batched_solver import BatchedSolver
from agents.mpc_problem import MPCConfig, random_instances
from agents.solvers import default_guesses, make_solver

gym.register_envs(merge_env)


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=200)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    cfg = MPCConfig.from_env()
    solvers = {name: make_solver(name, cfg) for name in ("ipopt", "sqp")}
    instances = random_instances(args.instances, cfg, seed=1)
    cold = np.zeros(cfg.horizon)
    warm = []
    for inst in instances:
        found = solvers["ipopt"].solve_from(inst, cold)
        warm.append(cold if found is None else np.append(found[0][1:], found[0][-1]))
    times = {}
    # One solver at a time over all instances, as an agent uses it: interleaving two solvers
    # evicts each one's working memory from the cache and slows both.
    for name, solver in solvers.items():
        for inst in instances:  # an untimed pass first: the steady state of a long run is what an agent sees
            solver.solve_from(inst, cold)
        times[f"{name} cold"] = [timed(lambda s=solver, i=inst: s.solve_from(i, cold)) for inst in instances]
        times[f"{name} warm"] = [
            timed(lambda s=solver, i=inst, w=w: s.solve_from(i, w)) for inst, w in zip(instances, warm)
        ]
    per_problem, steps, differences = {}, {}, {}
    threads = numba.config.NUMBA_NUM_THREADS
    kinds = {"numpy": (False, 1), "compiled": (True, 1), "threads": (True, threads)}  # compiled, threads
    for n in (1, 100, 1000):
        instances = random_instances(n, cfg, seed=2)
        data = [np.array([getattr(i, f) for i in instances]) for f in ("z0", "v0", "z2_hat", "v2_hat")]
        guesses = np.array([default_guesses(cfg)] * n)
        plans = {}
        for kind, (compiled, count) in kinds.items():
            numba.set_num_threads(count)
            solver = BatchedSolver(cfg, compiled=compiled)
            plans[kind] = solver.solve_batch(*data, guesses).u  # untimed: compiles or loads the kernel
            repeats = 3 if compiled or n > 1 else 30
            key = f"batched {kind} N={n}"
            per_problem[key] = (
                min(timed(lambda s=solver, d=data, g=guesses: s.solve_batch(*d, g)) for _ in range(repeats)) / n
            )
            steps[key] = solver.newton_steps / ((repeats + 1) * 2 * n)
        numba.set_num_threads(1)
        differences[n] = float(np.abs(plans["compiled"] - plans["numpy"]).max())
        assert np.array_equal(plans["threads"], plans["compiled"]), "the threads changed a plan"
    decisions = {f"mpc-cv {name}": decision_times("mpc-cv", name, j_max=3) for name in ("sqp", "batched")}
    decisions["impc-ais-safe batched"] = decision_times("impc-ais-safe", "batched")
    amortised = batch_decision_time(256)
    first_call = kernel_first_call()
    ref = np.median(times["ipopt cold"])
    print(f"{'solver':30s} {'median ms':>10s} {'p95 ms':>8s} {'x IPOPT cold':>13s}")
    for name, t in times.items():
        print(f"{name:30s} {1e3 * np.median(t):10.3f} {1e3 * np.percentile(t, 95):8.3f} {ref / np.median(t):13.2f}")
    for name, t in per_problem.items():
        n = int(name.rsplit("=", 1)[1])
        print(
            f"{name + ' (a problem)':30s} {1e3 * t:10.4f} {'':8s} {ref / t:13.2f}"
            f"   ({1e6 * t:.1f} us a problem, {steps[name]:.1f} Newton steps a start;"
            f" plans differ by <= {differences[n]:.1e})"
        )
    for n in (1, 100, 1000):
        ratio = per_problem[f"batched numpy N={n}"] / per_problem[f"batched compiled N={n}"]
        print(f"{f'compiled x numpy, N={n}':30s} {ratio:10.2f}")
    for name, d in decisions.items():
        print(
            f"{name:30s} {1e3 * np.median(d):10.3f} {1e3 * np.percentile(d, 95):8.3f}"
            f" {ref / np.median(d):13.2f}   (a decision, one env)"
        )
    print(
        f"{'mpc-cv j_max=3, 256 envs':30s} {1e3 * amortised:10.3f} {'':8s} {ref / amortised:13.2f}"
        "   (batched, per episode-step, vector env)"
    )
    print(
        f"compiled kernel, first call in a fresh process: {first_call['compile_s']:.1f} s compiling (empty cache), "
        f"{first_call['load_s']:.2f} s loading (its cache); the threaded one "
        f"{first_call['compile_threaded_s']:.1f} s / {first_call['load_threaded_s']:.2f} s"
    )
    if args.json:
        from train.jobs.files import write_json

        write_json(
            args.json,
            {
                "median_ms": {name: 1e3 * float(np.median(t)) for name, t in times.items()},
                "batched_us_per_problem": {
                    kind: {str(n): 1e6 * per_problem[f"batched {kind} N={n}"] for n in (1, 100, 1000)} for kind in kinds
                },
                "numba_threads": threads,
                "newton_steps_per_start": {str(n): steps[f"batched compiled N={n}"] for n in (1, 100, 1000)},
                "compiled_vs_numpy": {
                    str(n): per_problem[f"batched numpy N={n}"] / per_problem[f"batched compiled N={n}"]
                    for n in (1, 100, 1000)
                },
                "largest_plan_difference": {str(n): d for n, d in differences.items()},
                "decision_median_ms": {name: 1e3 * float(np.median(d)) for name, d in decisions.items()},
                "decision_256_envs_ms": 1e3 * amortised,
                "kernel_first_call_s": first_call,
                "arguments": vars(args),
            },
        )


def kernel_first_call() -> dict[str, float]:
    """Seconds of the compiled kernels' first calls in a fresh process, the serial one (one
    problem) and the threaded one (200 problems on two threads): with an empty disk cache (numba
    compiles them and writes the cache), then again with that cache (numba loads them)."""
    import os
    import subprocess
    import sys
    import tempfile

    probe = (
        "import time; import numba, numpy as np; from agents.solvers import make_solver, default_guesses;"
        "from agents.mpc_problem import MPCConfig, random_instances; c = MPCConfig.from_env();"
        "s = make_solver('batched', c); i = random_instances(200, c); t = time.perf_counter();"
        "s.solve(i[0], default_guesses(c)); t1 = time.perf_counter(); numba.set_num_threads(2);"
        "d = [np.array([getattr(p, f) for p in i]) for f in ('z0', 'v0', 'z2_hat', 'v2_hat')];"
        "s.solve_batch(*d, np.array([default_guesses(c)] * 200)); print(t1 - t, time.perf_counter() - t1)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "NUMBA_NUM_THREADS": "2"}
        run = [sys.executable, "-c", probe]
        (compile_s, compile_threads_s), (load_s, load_threads_s) = (
            map(float, subprocess.run(run, env=env, capture_output=True, text=True, check=True).stdout.split())
            for _ in range(2)
        )
    return {
        "compile_s": compile_s,
        "load_s": load_s,
        "compile_threaded_s": compile_threads_s,
        "load_threaded_s": load_threads_s,
    }


def batch_decision_time(n: int, steps: int = 30) -> float:
    """Median seconds per episode-step of mpc-cv (j_max = 3) deciding for ``n`` envs at once."""
    from merge_env.vector_env import MergeRampVectorEnv

    env = MergeRampVectorEnv(n)
    agent = load_agent("mpc-cv", env=env, j_max=3, solver="batched")
    obs, _ = env.reset(seed=0)
    start, times = np.ones(n, bool), []
    for _ in range(steps):
        t0 = time.perf_counter()
        actions, _ = agent.predict(obs, episode_start=start)
        times.append((time.perf_counter() - t0) / n)
        obs, _, terminated, truncated, _ = env.step(actions)
        start = terminated | truncated
    return float(np.median(times))


def decision_times(agent_name: str, solver: str, steps: int = 200, **options) -> list[float]:
    """Seconds per ``predict`` of ``agent_name`` driving one env for ``steps`` steps."""
    env = gym.make("MergeRamp-v0")
    agent = load_agent(agent_name, env=env, solver=solver, **options)
    obs, _ = env.reset(seed=0)
    decisions, start = [], np.array([True])
    for _ in range(steps):
        t0 = time.perf_counter()
        action, _ = agent.predict(obs, episode_start=start)
        decisions.append(time.perf_counter() - t0)
        obs, _, terminated, truncated, _ = env.step(action)
        start = np.array([terminated or truncated])
        if terminated or truncated:
            obs, _ = env.reset()
    return decisions


if __name__ == "__main__":
    main()
