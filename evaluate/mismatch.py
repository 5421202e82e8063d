"""How fast the posterior's mismatch test recognises a driver outside the IRL class, and how often
it wrongly flags an IRL driver: ``python -m evaluate.mismatch --drivers irl idm sumo``.

Runs the recommended agent (``impc-ais-robust``, whose shield's posterior carries the test)
against each family and records, per episode, the first step at which the test fired (none if it
never did); writes ``mismatch.json`` with the share of episodes flagged and the quantiles of the
step, per family.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from agents import load_agent
from evaluate.benchmark import driver_setting
from merge_env.registration import ENV_ID
from train.families import DRIVERS
from train.jobs.files import write_json
from train.rollouts import RolloutHooks, run_rounds, run_vectorised

AGENT = "impc-ais-robust"


class FirstFlag(RolloutHooks):
    """Records, per episode, the first step at which the agent reported its driver outside the
    posterior (``last_info["driver_outside_posterior"]``)."""

    def __init__(self, episodes: int):
        self.first = np.full(episodes, -1)
        self._steps: np.ndarray | None = None
        self._agent: Any = None

    def on_start(self, agent, slots, owner) -> None:
        self._agent = agent
        if self._steps is None or len(self._steps) != len(owner):
            self._steps = np.zeros(len(owner), int)
        self._steps[slots] = 0

    def on_step(self, owner, observations, info) -> None:
        self._steps += 1
        outside = np.asarray(self._agent.last_info["driver_outside_posterior"], bool)
        new = outside & (owner >= 0)
        new[new] &= self.first[owner[new]] < 0
        self.first[owner[new]] = self._steps[new]


def measure(driver: str, episodes: int, seed: int = 0, rho: float = 1.0) -> dict[str, Any]:
    """The mismatch test's record against ``driver`` over ``episodes`` seeded episodes."""
    env_id, config = driver_setting(driver)
    seeds = range(seed, seed + episodes)
    hooks = FirstFlag(episodes)

    def make(env):
        return load_agent(AGENT, env=env, rho=rho)

    if env_id == ENV_ID:
        run_vectorised(make, seeds, config, n_envs=min(episodes, 250), hooks=hooks)
    else:
        run_rounds(make, seeds, config, env_id, n_envs=min(episodes, 250), hooks=hooks)
    fired = hooks.first[hooks.first >= 0]
    steps = {f"p{q}": float(np.percentile(fired, q)) for q in (50, 90, 99, 100)} if len(fired) else {}
    return {"episodes": episodes, "flagged": len(fired), "flagged_pct": 100.0 * len(fired) / episodes, "step": steps}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m evaluate.mismatch", description=__doc__.split("\n\n")[0])
    parser.add_argument("--drivers", nargs="+", default=["irl", "idm", "sumo"], choices=DRIVERS, help="families")
    parser.add_argument("--episodes", type=int, default=500, help="episodes per family (seeds from --seed)")
    parser.add_argument("--seed", type=int, default=0, help="first episode's seed")
    parser.add_argument("--out", type=Path, default=Path("mismatch.json"), help="the JSON written")
    args = parser.parse_args(argv)
    result = {d: measure(d, args.episodes, args.seed) for d in args.drivers}
    write_json(args.out, {"agent": AGENT, **result})
    for d, r in result.items():
        print(f"{d}: {r['flagged']} of {r['episodes']} episodes flagged ({r['flagged_pct']:.1f} %), step {r['step']}")


if __name__ == "__main__":
    main()
