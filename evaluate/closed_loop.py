"""Closed-loop figures: agents side by side on the same seeded episodes, with every unsafe
episode's closest approach (``merge-ramp closed-loop``).

Episode ``i`` is ``reset(seed=seed + i)`` for every agent and every rho, so rows differ only by
the controller (common random numbers).  Episodes run in a vector env, ``--n-envs`` at a time;
the results do not depend on that number.
"""

from __future__ import annotations

import time

import numpy as np

from agents import agent_spec, load_agent
from evaluate.benchmark import rows_of
from evaluate.report import format_rho
from merge_env.config import default_config
from merge_env.metrics import conflict_distance
from train.rollouts import RolloutHooks, run_vectorised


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
    unsafe = [
        {
            "seed": seed + i,
            "min_conflict_distance": float(closest.distance[i]),
            "state": closest.state[i].round(3).tolist(),
            "kind": near_miss_kind(closest.state[i], config.conflict_point),
        }
        for i, m in enumerate(rows)
        if m["unsafe"]
    ]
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


def closed_loop(
    agents,
    rhos,
    episodes: int = 1000,
    seed: int = 0,
    solver: str = "auto",
    horizon: int | None = None,
    model: str | None = None,
    n_envs: int = 250,
    report=print,
) -> dict:
    """:func:`evaluate_agent` for every (agent, rho) row; ``report(line)`` receives a line per row
    and per kind of unsafe episode as each row finishes.

    Args:
        horizon: the MPC agents' horizon, steps (``None``: the default, or an AIS agent's model's).
        model: the AIS agents' model (a shipped name or a checkpoint).
    """
    results = []
    for name, rho in rows_of(agents, rhos):
        kwargs = {} if rho is None else {"rho": rho, "solver": solver}
        if rho is not None and horizon is not None:
            kwargs["horizon"] = horizon
        if model is not None and agent_spec(name).takes_model:
            kwargs["model"] = model
        r = evaluate_agent(name, episodes, seed, n_envs, **kwargs)
        results.append(r)
        report(
            f"{name:12s} rho={format_rho(rho):4s} unsafe {r['unsafe_pct']:5.1f} %  "
            f"collision {r['collision_pct']:5.1f} %  "
            f"travel {r['mean_travel_time']:6.2f} s  energy {r['mean_energy']:6.2f}  fallbacks {r['fallbacks']}  "
            f"({r['seconds']:.0f} s)"
        )
        for kind in ("hdv_stopped", "hdv_behind", "cav_behind"):
            seeds = [u["seed"] for u in r["unsafe_episodes"] if u["kind"] == kind]
            if seeds:
                report(f"    unsafe, {kind}: seeds {seeds}")
    return {"seed": seed, "episodes": episodes, "results": results}
