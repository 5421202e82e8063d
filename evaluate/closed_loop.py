"""Closed-loop figures: agents side by side on the same seeded episodes.

    python -m evaluate.closed_loop --agents mpc-cv mpc-oracle idm --rho 0.6 1.0 --episodes 1000 --json out.json

Episode ``i`` is ``reset(seed=seed + i)`` for every agent and every rho, so rows differ only by
the controller (common random numbers).  Episodes run in a vector env, ``--n-envs`` at a time;
the results do not depend on that number.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agents import load_agent
from evaluate import allocator
from evaluate.benchmark import AIS_AGENTS, rows_of
from evaluate.io import write_json
from evaluate.rollouts import RolloutHooks, run_vectorised
from merge_env.config import default_config
from merge_env.metrics import conflict_distance


class _ClosestApproach(RolloutHooks):
    """Each episode's state (z1, v1, u1, z2, v2, u2) when the pair came closest to the conflict point."""

    def __init__(self, episodes: int, z_c: float):
        self.z_c, self.distance, self.state = z_c, np.full(episodes, np.inf), np.zeros((episodes, 6))

    def on_step(self, owner, observations, info) -> None:
        live = owner >= 0
        state, episode = info["state"][live], owner[live]
        d = conflict_distance(state[:, 0], state[:, 3], self.z_c)
        closer = d < self.distance[episode]
        self.distance[episode[closer]], self.state[episode[closer]] = d[closer], state[closer]


def near_miss_kind(state: np.ndarray, z_c: float) -> str:
    """How an unsafe episode came close, from its state at the closest approach:
    ``hdv_stopped`` (the HDV stood short of the conflict point as the CAV crossed),
    ``hdv_behind`` (the HDV moved off behind a CAV that crossed first) or ``cav_behind``."""
    z1, z2, v2 = state[0], state[3], state[4]
    if z2 < z_c and v2 < 0.1:
        return "hdv_stopped"
    return "hdv_behind" if z1 >= z2 else "cav_behind"


def evaluate_agent(name: str, episodes: int, seed: int = 0, n_envs: int = 250, **agent_kwargs) -> dict:
    """Unsafe %, collision %, mean travel time (s) and energy (m^2/s^3) of one agent, and each
    unsafe episode's closest approach (seed, distance, state and :func:`near_miss_kind`)."""
    agents = []

    def make(env):
        agents.append(load_agent(name, env=env, **agent_kwargs))
        return agents[-1]

    config = default_config()
    closest = _ClosestApproach(episodes, config.conflict_point)
    start = time.perf_counter()
    rows = run_vectorised(make, range(seed, seed + episodes), config, n_envs=n_envs, hooks=closest)
    travel = np.array([m["travel_time"] for m in rows], float)
    unsafe = [{"seed": seed + i, "min_conflict_distance": float(closest.distance[i]),
               "state": closest.state[i].round(3).tolist(), "kind": near_miss_kind(closest.state[i], config.conflict_point)}
              for i, m in enumerate(rows) if m["unsafe"]]
    return {
        "agent": name,
        **agent_kwargs,
        "episodes": episodes,
        "unsafe_pct": 100.0 * np.mean([m["unsafe"] for m in rows]),
        "collision_pct": 100.0 * np.mean([m["collision"] for m in rows]),
        "mean_travel_time": float(np.nanmean(travel)),
        "finished": int(np.sum(np.isfinite(travel))),
        "mean_energy": float(np.mean([m["energy"] for m in rows])),
        "fallbacks": int(getattr(agents[0], "fallbacks", 0)),
        "seconds": time.perf_counter() - start,
        "unsafe_episodes": unsafe,
    }


def main() -> None:
    allocator.keep_freed_memory()
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["mpc-cv", "mpc-oracle", "idm"])
    parser.add_argument("--rho", nargs="+", type=float, default=[0.6, 1.0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--solver", default="auto", help="ipopt, sqp, batched, or auto (batched for a batch)")
    parser.add_argument("--horizon", type=int, help="MPC horizon, steps (default: the paper's 10; an AIS agent's: its model's)")
    parser.add_argument("--model", help="the AIS agents' model: a shipped name (e.g. safe-h20) or a checkpoint")
    parser.add_argument("--n-envs", type=int, default=250, help="episodes stepped together")
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args()
    results = []
    for name, rho in rows_of(args.agents, args.rho):  # every rho for the MPC agents, once for the rest
        kwargs = {} if rho is None else {"rho": rho, "solver": args.solver}
        if rho is not None and args.horizon is not None:
            kwargs["horizon"] = args.horizon
        if args.model is not None and name in AIS_AGENTS:
            kwargs["model"] = args.model
        results.append(evaluate_agent(name, args.episodes, args.seed, args.n_envs, **kwargs))
        r = results[-1]
        print(f"{name:12s} rho={rho!s:4s} unsafe {r['unsafe_pct']:5.1f} %  collision {r['collision_pct']:5.1f} %  "
              f"travel {r['mean_travel_time']:6.2f} s  energy {r['mean_energy']:6.2f}  fallbacks {r['fallbacks']}  "
              f"({r['seconds']:.0f} s)", flush=True)
        for kind in ("hdv_stopped", "hdv_behind", "cav_behind"):
            seeds = [u["seed"] for u in r["unsafe_episodes"] if u["kind"] == kind]
            if seeds:
                print(f"    unsafe, {kind}: seeds {seeds}")
    if args.json:
        write_json(args.json, {"seed": args.seed, "episodes": args.episodes, "results": results})


if __name__ == "__main__":
    main()
