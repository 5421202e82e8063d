"""Simulated seconds of traffic per second of wall time: MergeRampTraffic-v0 beside highway-env.

    python benchmarks/traffic_speed.py [--seconds 2000] [--num-envs 1024] [--repeats 3] [--json PATH]

MergeRampTraffic-v0 runs at ``--q-main`` and ``--q-ramp`` vehicles an hour (the mean number of
vehicles on the roads is printed and recorded), random actions, resetting when an episode ends;
each step simulates ``dt`` = 0.2 s. It runs compiled (its default) and in numpy (``compiled=False``,
the reference, which steps the same episodes), and its vector env of ``--num-envs`` episodes
(``gym.make_vec``, each episode the single env's of its seed) counts the simulated seconds of all
of them. highway-env's ``merge-v0`` (five vehicles; the optional
``highway-env`` package, ``pip install -e ".[bench]"``, skipped without it) simulates one second
a step (its policy frequency).
Timings interleave the two over ``--repeats`` rounds and keep each one's best, so that load on a
shared machine hits all alike. Targets: the single env at least 500 times highway-env's
simulated seconds a second, the vector env at least 20 times the single env.

Beside them, what the single env's target asks of a step: ``Pendulum-v1`` (through
``gym.make``, as the traffic env is timed) simulating ``dt`` a step, the steps a second of about
the simplest env gymnasium has, set against highway-env's rate.
"""

from __future__ import annotations

import argparse
import importlib.util
import time

import gymnasium as gym
import numpy as np
from env_speed import single_env_rate  # benchmarks/ is this script's own directory

import merge_env  # noqa: F401  (registers the envs)
from merge_env.traffic.config import make_traffic_config
from train.jobs.files import write_json

TARGET, VECTOR_TARGET = 500.0, 20.0


def traffic_rate(seconds: float, q_main: float, q_ramp: float, compiled: bool = True) -> tuple[float, float]:
    """Simulated seconds per wall second, and the mean number of vehicles on the roads."""
    env = gym.make("MergeRampTraffic-v0", q_main=q_main, q_ramp=q_ramp, compiled=compiled)
    env.reset(seed=0)
    env.action_space.seed(0)
    dt = env.unwrapped.config.scenario.dt
    steps = int(seconds / dt)
    actions = [env.action_space.sample() for _ in range(1000)]
    counts = []
    start = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, info = env.step(actions[k % 1000])
        counts.append(info["vehicles"])
        if terminated or truncated:
            env.reset()
    return steps * dt / (time.perf_counter() - start), float(np.mean(counts))


def vector_rate(num_envs: int, seconds: float, q_main: float, q_ramp: float) -> tuple[float, float]:
    """The vector env's simulated seconds per wall second, all its episodes together, and the
    mean number of vehicles on the roads of an episode."""
    venv = gym.make_vec("MergeRampTraffic-v0", num_envs=num_envs, q_main=q_main, q_ramp=q_ramp)
    venv.reset(seed=0)
    dt = venv.config.scenario.dt
    steps = max(int(seconds / dt / num_envs), 10)
    actions = np.random.default_rng(0).uniform(*venv.config.scenario.cav_accel, (16, num_envs)).astype(np.float32)
    counts = []
    start = time.perf_counter()
    for k in range(steps):
        counts.append(venv.step(actions[k % 16])[4]["vehicles"].mean())
    return steps * num_envs * dt / (time.perf_counter() - start), float(np.mean(counts))


def highway_rate(seconds: float) -> float:
    """highway-env merge-v0's simulated seconds per wall second (a step is 1 s of traffic)."""
    import highway_env

    gym.register_envs(highway_env)
    env = gym.make("merge-v0")
    env.reset(seed=0)
    env.action_space.seed(0)
    period = 1.0 / env.unwrapped.config["policy_frequency"]
    steps = max(int(seconds / period), 5)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps * period / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--seconds", type=float, default=2000.0, help="simulated seconds of MergeRampTraffic-v0 a round"
    )
    parser.add_argument("--highway-seconds", type=float, default=60.0, help="simulated seconds of merge-v0 a round")
    parser.add_argument("--q-main", type=float, default=1800.0, help="vehicles an hour on the main road")
    parser.add_argument("--q-ramp", type=float, default=1200.0, help="vehicles an hour on the ramp")
    parser.add_argument("--num-envs", type=int, default=1024, help="episodes of the vector env")
    parser.add_argument(
        "--vector-seconds", type=float, default=20000.0, help="simulated seconds of the vector env a round"
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", help="also write the figures as JSON")
    args = parser.parse_args()
    has_highway = importlib.util.find_spec("highway_env") is not None
    vector = f"MergeRampTraffic-v0 vector N={args.num_envs}"
    best = {"MergeRampTraffic-v0": 0.0, "MergeRampTraffic-v0 numpy": 0.0, vector: 0.0}
    best |= {"highway-env merge-v0": 0.0} if has_highway else {}
    best["Pendulum-v1 at the traffic step"] = 0.0
    dt = make_traffic_config().scenario.dt  # MergeRampTraffic-v0's step, s
    vehicles = 0.0
    for _ in range(args.repeats):
        pendulum = single_env_rate("Pendulum-v1", int(args.seconds / dt)) * dt
        best["Pendulum-v1 at the traffic step"] = max(best["Pendulum-v1 at the traffic step"], pendulum)
        rate, vehicles = traffic_rate(args.seconds, args.q_main, args.q_ramp)
        best["MergeRampTraffic-v0"] = max(best["MergeRampTraffic-v0"], rate)
        rate, _ = traffic_rate(args.seconds, args.q_main, args.q_ramp, compiled=False)
        best["MergeRampTraffic-v0 numpy"] = max(best["MergeRampTraffic-v0 numpy"], rate)
        rate, vector_vehicles = vector_rate(args.num_envs, args.vector_seconds, args.q_main, args.q_ramp)
        best[vector] = max(best[vector], rate)
        if has_highway:
            best["highway-env merge-v0"] = max(best["highway-env merge-v0"], highway_rate(args.highway_seconds))
    compiled = best["MergeRampTraffic-v0"] / best["MergeRampTraffic-v0 numpy"]
    print(f"MergeRampTraffic-v0: {best['MergeRampTraffic-v0']:,.0f} simulated s a second, {vehicles:.1f} vehicles")
    print(f"MergeRampTraffic-v0 in numpy: {best['MergeRampTraffic-v0 numpy']:,.0f} (compiled: {compiled:.1f}x)")
    over_single = best[vector] / best["MergeRampTraffic-v0"]
    print(
        f"its vector env of {args.num_envs}: {best[vector]:,.0f} simulated s a second, {vector_vehicles:.1f} vehicles"
    )
    print(
        f"vector env / single env {over_single:.1f}x (target >= {VECTOR_TARGET:.0f}x): "
        f"{'met' if over_single >= VECTOR_TARGET else 'NOT met'}"
    )
    out = {"simulated_seconds_per_second": best, "mean_vehicles": vehicles, "flows": [args.q_main, args.q_ramp]}
    out |= {"compiled_over_numpy": compiled, "vector_over_single": over_single, "vector_mean_vehicles": vector_vehicles}
    if has_highway:
        ratio = best["MergeRampTraffic-v0"] / best["highway-env merge-v0"]
        print(f"highway-env merge-v0: {best['highway-env merge-v0']:,.1f} simulated s a second")
        print(f"ratio {ratio:.0f}x (target >= {TARGET:.0f}x): {'met' if ratio >= TARGET else 'NOT met'}")
        out["ratio"] = ratio
        out["vector_ratio"] = best[vector] / best["highway-env merge-v0"]
        print(f"the vector env / highway-env merge-v0: {out['vector_ratio']:.0f}x")
        out["pendulum_ratio"] = best["Pendulum-v1 at the traffic step"] / best["highway-env merge-v0"]
        print(
            f"Pendulum-v1 simulating {dt} s a step: {best['Pendulum-v1 at the traffic step']:,.0f} simulated s a"
            f" second, {out['pendulum_ratio']:.0f}x highway-env merge-v0"
        )
    else:
        print("highway-env is not installed (pip install highway-env): no ratio")
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
