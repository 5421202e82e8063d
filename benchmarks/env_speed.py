"""Env steps per second: MergeRamp-v0 and its vector env against Pendulum-v1, in one process.

    python benchmarks/env_speed.py [--steps 50000] [--num-envs 1024] [--repeats 5] [--no-families] [--json PATH]

Each env is timed with random actions (resetting when an episode ends), through
``gymnasium.make`` with its default wrappers.  Timings interleave the envs over ``--repeats``
rounds and keep each one's best round, so that load on a shared machine hits all alike.
Targets: single env >= 1.0x Pendulum-v1; vector env (aggregate, compiled) >= 100x Pendulum-v1, beside
the vector env stepped in numpy (``compiled=False``, its reference); with the sumo
extra, MergeRampSumo-v0 (libsumo in this process) >= 0.2x MergeRamp-v0, and its vector env of
``--sumo-pairs`` pairs >= 5x its single env.  The SUMO vector env resets all pairs together, so
it counts only the steps of pairs whose episode is still running.  The other human-driver
families of MergeRamp-v0 (``idm``, ``replay``, ``replay-reactive``) run beside the IRL driver,
single and vector env; target: each >= 1 / 1.2 of the IRL driver's steps per second.
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import gymnasium as gym
import numpy as np

import merge_env

gym.register_envs(merge_env)

SINGLE_TARGET, VECTOR_TARGET, SUMO_TARGET, SUMO_VECTOR_TARGET = 1.0, 100.0, 0.2, 5.0
FAMILY_TARGET = 1.0 / 1.2  # of the IRL driver's steps per second
FAMILIES = ("idm", "replay", "replay-reactive")


def single_env_rate(env_id: str, steps: int, **kwargs) -> float:
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(1000)]
    start = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, _ = env.step(actions[k % 1000])
        if terminated or truncated:
            env.reset()
    rate = steps / (time.perf_counter() - start)
    env.close()
    return rate


def vector_env_rate(num_envs: int, steps: int, **kwargs) -> float:
    venv = gym.make_vec("MergeRamp-v0", num_envs=num_envs, **kwargs)
    venv.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-3.0, 2.0, (16, num_envs, 1)).astype(np.float32)
    start = time.perf_counter()
    for k in range(steps):
        venv.step(actions[k % 16])
    return steps * num_envs / (time.perf_counter() - start)


def sumo_vector_env_rate(num_envs: int, rounds: int) -> float:
    """Steps per second of the pairs still running, over ``rounds`` rounds of random actions."""
    venv = gym.make_vec("MergeRampSumo-v0", num_envs=num_envs)
    venv.reset(seed=0)  # loads the network: the rounds below go on in it, as the single env does
    rng = np.random.default_rng(0)
    actions = rng.uniform(-3.0, 2.0, (16, num_envs)).astype(np.float32)
    steps, start = 0, time.perf_counter()
    for _ in range(rounds):
        venv.reset()
        live, k = np.ones(num_envs, bool), 0
        while live.any():
            _, _, terminated, truncated, _ = venv.step(actions[k % 16])
            steps, k = steps + int(live.sum()), k + 1
            live &= ~(terminated | truncated)
    return steps / (time.perf_counter() - start)


def sumo_step_per_pair(num_envs: int, steps: int = 20) -> float:
    """SUMO's own step (libsumo's ``simulationStep``, nothing of the env's) per pair, s, with every
    pair of a fresh round driving: what the vector env could not go below."""
    venv = gym.make_vec("MergeRampSumo-v0", num_envs=num_envs).unwrapped
    venv.reset(seed=0)
    ls = venv._sim.libsumo
    start = time.perf_counter()
    for _ in range(steps):
        ls.simulationStep()
    return (time.perf_counter() - start) / steps / num_envs


def kernel_first_call() -> dict[str, float]:
    """Seconds of a compiled vector env's first step in a fresh process: with an empty disk cache
    (numba compiles the step kernel) and then with that cache (it loads it)."""
    import os
    import subprocess
    import sys
    import tempfile

    probe = (
        "import time, numpy as np; from merge_env import MergeRampVectorEnv; v = MergeRampVectorEnv(4);"
        "v.reset(seed=0); t = time.perf_counter(); v.step(np.zeros(4)); print(time.perf_counter() - t)"
    )
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        run = [sys.executable, "-c", probe]
        compile_s, load_s = (
            float(subprocess.run(run, env=env, capture_output=True, text=True, check=True).stdout) for _ in range(2)
        )
    return {"compile_s": compile_s, "load_s": load_s}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=50_000, help="single-env steps per round")
    parser.add_argument("--num-envs", type=int, default=1024, help="vector env size")
    parser.add_argument("--repeats", type=int, default=5, help="rounds; the best of each is kept")
    parser.add_argument("--sumo-pairs", type=int, default=256, help="SUMO vector env size")
    parser.add_argument("--no-families", action="store_true", help="leave out the idm and replay drivers")
    parser.add_argument("--json", help="also write the best rates (steps/s) and their ratios here")
    args = parser.parse_args()
    vector_steps = max(args.steps // args.num_envs * 4, 50)
    jobs = {
        "Pendulum-v1": lambda: single_env_rate("Pendulum-v1", args.steps),
        "MergeRamp-v0": lambda: single_env_rate("MergeRamp-v0", args.steps),
        f"MergeRamp-v0 vector N={args.num_envs}": lambda: vector_env_rate(args.num_envs, vector_steps),
        f"MergeRamp-v0 vector N={args.num_envs} numpy": lambda: vector_env_rate(
            args.num_envs, vector_steps, compiled=False
        ),
    }
    for family in () if args.no_families else FAMILIES:
        jobs[f"MergeRamp-v0 {family}"] = lambda f=family: single_env_rate("MergeRamp-v0", args.steps, driver=f)
        jobs[f"MergeRamp-v0 {family} vector N={args.num_envs}"] = lambda f=family: vector_env_rate(
            args.num_envs, vector_steps, driver=f
        )
    if importlib.util.find_spec("libsumo") is not None:
        jobs["MergeRampSumo-v0"] = lambda: single_env_rate("MergeRampSumo-v0", args.steps // 5)
        jobs[f"MergeRampSumo-v0 vector N={args.sumo_pairs}"] = lambda: sumo_vector_env_rate(args.sumo_pairs, 2)
    if importlib.util.find_spec("highway_env") is not None:
        import highway_env

        gym.register_envs(highway_env)

        jobs["highway-env merge-v0"] = lambda: single_env_rate("merge-v0", 300)
    best = dict.fromkeys(jobs, 0.0)
    sumo_floor = np.inf
    for _ in range(args.repeats):
        for name, job in jobs.items():
            best[name] = max(best[name], job())
        if "MergeRampSumo-v0" in best:
            sumo_floor = min(sumo_floor, sumo_step_per_pair(args.sumo_pairs))
    ref = best["Pendulum-v1"]
    print(f"{'env':34s} {'steps/s':>12s} {'x Pendulum-v1':>14s}")
    for name, rate in best.items():
        print(f"{name:34s} {rate:12,.0f} {rate / ref:14.2f}")
    single = best["MergeRamp-v0"] / ref
    vector = best[f"MergeRamp-v0 vector N={args.num_envs}"] / ref
    print(f"single env {single:.2f}x (target >= {SINGLE_TARGET}x): {'met' if single >= SINGLE_TARGET else 'NOT met'}")
    print(f"vector env {vector:.1f}x (target >= {VECTOR_TARGET}x): {'met' if vector >= VECTOR_TARGET else 'NOT met'}")
    numpy_rate = best[f"MergeRamp-v0 vector N={args.num_envs} numpy"]
    print(f"vector env compiled {best[f'MergeRamp-v0 vector N={args.num_envs}'] / numpy_rate:.2f}x its numpy reference")
    ratios = {}
    for family in () if args.no_families else FAMILIES:
        for kind, irl in (
            ("", "MergeRamp-v0"),
            (f" vector N={args.num_envs}", f"MergeRamp-v0 vector N={args.num_envs}"),
        ):
            ratio = ratios[f"{family}{kind}"] = best[f"MergeRamp-v0 {family}{kind}"] / best[irl]
            verdict = "met" if ratio >= FAMILY_TARGET else "NOT met"
            print(
                f"{family}{kind or ' single'}: {ratio:.2f}x the IRL driver (target >= {FAMILY_TARGET:.2f}x): {verdict}"
            )
    if "MergeRampSumo-v0" in best:
        sumo = best["MergeRampSumo-v0"] / best["MergeRamp-v0"]
        verdict = "met" if sumo >= SUMO_TARGET else "NOT met"
        print(f"SUMO env {sumo:.2f}x MergeRamp-v0 (target >= {SUMO_TARGET}x): {verdict}")
        batched = best[f"MergeRampSumo-v0 vector N={args.sumo_pairs}"] / best["MergeRampSumo-v0"]
        verdict = "met" if batched >= SUMO_VECTOR_TARGET else "NOT met"
        print(f"SUMO vector env {batched:.1f}x its single env (target >= {SUMO_VECTOR_TARGET}x): {verdict}")
        single_step = 1.0 / best["MergeRampSumo-v0"]
        print(
            f"  SUMO's own step: {sumo_floor * 1e6:.1f} us a pair at N={args.sumo_pairs}, against "
            f"{single_step * 1e6:.1f} us for a whole single-env step: the vector env cannot pass "
            f"{single_step / sumo_floor:.1f}x"
        )

    first_call = kernel_first_call()
    print(
        f"step kernel, first call in a fresh process: {first_call['compile_s']:.1f} s compiling (empty cache), "
        f"{first_call['load_s']:.2f} s loading"
    )
    if args.json:
        from train.jobs.files import write_json

        results = {"steps_per_second": best, "family_vs_irl": ratios, "kernel_first_call_s": first_call}
        if "MergeRampSumo-v0" in best:
            results["sumo_us"] = {
                "own_step_a_pair": sumo_floor * 1e6,
                "single_env_step": 1e6 / best["MergeRampSumo-v0"],
            }
        write_json(args.json, {**results, "arguments": vars(args)})


if __name__ == "__main__":
    main()
