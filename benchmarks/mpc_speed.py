"""MPC solve times side by side, in one process: IPOPT (the reference), SQP and the batched solver.

    python benchmarks/mpc_speed.py [--instances 200]

IPOPT and SQP each solve every instance from a cold guess (zeros) and warm-started from IPOPT's
optimum shifted by one step, as in a receding horizon; each solver is timed on its own, after one
untimed pass over the instances.  The batched solver takes N = 1, 100 and
1000 problems at once, from the two cold starts of the agent (hard braking, full acceleration);
its time per problem is compared with IPOPT's time per start.  Also the iterative agent's
decision time with the constant-velocity predictor at j_max = 3 (4 starts a solve; iterations 2
and 3 are skipped, as cv's prediction does not depend on the plan), for one env and, amortised per
episode-step, for 256 envs decided together.
Targets of the MPC issue: sqp <= 0.2 ms median a solve; batched <= 50 us a problem at N = 1000;
decision time <= 1 ms median.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import merge_env
from agents import load_agent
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
    batched = make_solver("batched", cfg)
    per_problem, steps = {}, {}
    for n in (1, 100, 1000):
        instances = random_instances(n, cfg, seed=2)
        data = [np.array([getattr(i, f) for i in instances]) for f in ("z0", "v0", "z2_hat", "v2_hat")]
        guesses = np.array([default_guesses(cfg)] * n)
        before = batched.newton_steps
        per_problem[n] = min(timed(lambda d=data, g=guesses: batched.solve_batch(*d, g)) for _ in range(3)) / n
        steps[n] = (batched.newton_steps - before) / (3 * 2 * n)
    decisions = {name: decision_times(name) for name in ("sqp", "batched")}
    amortised = batch_decision_time(256)
    ref = np.median(times["ipopt cold"])
    print(f"{'solver':26s} {'median ms':>10s} {'p95 ms':>8s} {'x IPOPT cold':>13s}")
    for name, t in times.items():
        print(f"{name:26s} {1e3 * np.median(t):10.3f} {1e3 * np.percentile(t, 95):8.3f} {ref / np.median(t):13.2f}")
    for n, t in per_problem.items():
        print(
            f"{f'batched N={n} (per problem)':26s} {1e3 * t:10.3f} {'':8s} {ref / t:13.2f}"
            f"   (2 starts a problem: {1e6 * t / 2:.0f} us and {steps[n]:.1f} Newton steps a start)"
        )
    for name, d in decisions.items():
        print(
            f"{f'mpc-cv j_max=3 ({name})':26s} {1e3 * np.median(d):10.3f} {1e3 * np.percentile(d, 95):8.3f}"
            f" {ref / np.median(d):13.2f}   (decision: cv solves once, 4 starts)"
        )
    print(
        f"{'mpc-cv j_max=3, 256 envs':26s} {1e3 * amortised:10.3f} {'':8s} {ref / amortised:13.2f}"
        "   (batched, per episode-step, vector env)"
    )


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


def decision_times(solver: str, steps: int = 200) -> list[float]:
    """Seconds per ``predict`` of mpc-cv (j_max = 3) driving one env for ``steps`` steps."""
    env = gym.make("MergeRamp-v0")
    agent = load_agent("mpc-cv", env=env, j_max=3, solver=solver)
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
