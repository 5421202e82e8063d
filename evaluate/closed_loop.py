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
from evaluate.benchmark import rows_of
from evaluate.io import write_json
from evaluate.rollouts import run_vectorised
from merge_env.config import default_config



def evaluate_agent(name: str, episodes: int, seed: int = 0, n_envs: int = 250, **agent_kwargs) -> dict:
    """Unsafe %, collision %, mean travel time (s) and energy (m^2/s^3) of one agent."""
    agents = []

    def make(env):
        agents.append(load_agent(name, env=env, **agent_kwargs))
        return agents[-1]

    start = time.perf_counter()
    rows = run_vectorised(make, range(seed, seed + episodes), default_config(), n_envs=n_envs)
    travel = np.array([m["travel_time"] for m in rows], float)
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
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["mpc-cv", "mpc-oracle", "idm"])
    parser.add_argument("--rho", nargs="+", type=float, default=[0.6, 1.0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--solver", default="auto", help="ipopt, sqp, batched, or auto (batched for a batch)")
    parser.add_argument("--horizon", type=int, help="MPC horizon, steps (default: the paper's 10; an AIS agent needs its model's)")
    parser.add_argument("--n-envs", type=int, default=250, help="episodes stepped together")
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args()
    results = []
    for name, rho in rows_of(args.agents, args.rho):  # every rho for the MPC agents, once for the rest
        kwargs = {} if rho is None else {"rho": rho, "solver": args.solver}
        if rho is not None and args.horizon is not None:
            kwargs["horizon"] = args.horizon
        results.append(evaluate_agent(name, args.episodes, args.seed, args.n_envs, **kwargs))
        r = results[-1]
        print(f"{name:12s} rho={rho!s:4s} unsafe {r['unsafe_pct']:5.1f} %  collision {r['collision_pct']:5.1f} %  "
              f"travel {r['mean_travel_time']:6.2f} s  energy {r['mean_energy']:6.2f}  fallbacks {r['fallbacks']}  "
              f"({r['seconds']:.0f} s)", flush=True)
    if args.json:
        write_json(args.json, {"seed": args.seed, "episodes": args.episodes, "results": results})


if __name__ == "__main__":
    main()
