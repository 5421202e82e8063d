"""MPC solve times side by side, in one process: IPOPT (the reference) and SQP, cold and warm.

    python benchmarks/mpc_speed.py [--instances 200]

Per instance each solver runs once from a cold guess (zeros) and once warm-started from IPOPT's
optimum shifted by one step, as in a receding horizon.  Also the iterative agent's decision
time with the constant-velocity predictor at j_max = 3 (multi-start: 4 starts a solve).
Targets of the MPC issue: sqp <= 0.2 ms median a solve; decision time <= 1 ms median.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import merge_env  # noqa: F401
from agents import load_agent
from agents.mpc_problem import MPCConfig, random_instances
from agents.solvers import make_solver


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=200)
    args = parser.parse_args()
    cfg = MPCConfig()
    solvers = {name: make_solver(name, cfg) for name in ("ipopt", "sqp")}
    times = {f"{name} {mode}": [] for name in solvers for mode in ("cold", "warm")}
    for inst in random_instances(args.instances, cfg, seed=1):
        opt = solvers["ipopt"].solve_from(inst, np.zeros(cfg.horizon))
        warm = np.zeros(cfg.horizon) if opt is None else np.append(opt[1:], opt[-1])
        for name, solver in solvers.items():
            times[f"{name} cold"].append(timed(lambda: solver.solve_from(inst, np.zeros(cfg.horizon))))
            times[f"{name} warm"].append(timed(lambda: solver.solve_from(inst, warm)))
    env = gym.make("MergeRamp-v0")
    agent = load_agent("mpc-cv", env=env, j_max=3, solver="sqp")
    obs, _ = env.reset(seed=0)
    decisions, start = [], np.array([True])
    for _ in range(200):
        t0 = time.perf_counter()
        action, _ = agent.predict(obs, episode_start=start)
        decisions.append(time.perf_counter() - t0)
        obs, _, terminated, truncated, _ = env.step(action)
        start = np.array([terminated or truncated])
        if terminated or truncated:
            obs, _ = env.reset()
    ref = np.median(times["ipopt cold"])
    print(f"{'solver':22s} {'median ms':>10s} {'p95 ms':>8s} {'x IPOPT cold':>13s}")
    for name, t in times.items():
        print(f"{name:22s} {1e3 * np.median(t):10.3f} {1e3 * np.percentile(t, 95):8.3f} {ref / np.median(t):13.2f}")
    print(f"{'mpc-cv j_max=3 (sqp)':22s} {1e3 * np.median(decisions):10.3f} {1e3 * np.percentile(decisions, 95):8.3f}"
          f" {ref / np.median(decisions):13.2f}   (decision: 3 solves x 4 starts)")


if __name__ == "__main__":
    main()
