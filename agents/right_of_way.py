"""A right-of-way guard: the CAV never takes the right of way, whatever drives the HDV.

The responsibility rule of :mod:`merge_env.responsibility` blames the CAV for an unsafe episode
when it committed to the conflict zone (could no longer brake to a stop before it) while the ramp
vehicle could no longer stop before it. The guard keeps every applied action clear of that,
assuming nothing of the HDV but what the rule assumes (its response time, its worst-case
acceleration within it, its braking after it):

- an action is *admissible* when, after it, the CAV can still brake to a stop before the zone
  (:func:`~merge_env.dynamics.stopping_distance`, exact for the env's steps), or the CAV is
  already committed, or the ramp vehicle, in the state the CAV decides in, can still stop before
  the zone under the rule (the state the rule judges a committing step by);
- the applied action is the proposed one if admissible, otherwise the admissible action of a grid
  over the CAV's bounds nearest to it. Hard braking keeps a CAV that can stop able to stop, so an
  admissible action exists at every step of an episode that starts with the CAV able to stop (one
  that starts committed was judged by its first state, which no action changes).

What it guarantees: no episode in which the CAV is responsible, against any HDV. It does not
guarantee the episode safe (an HDV may ignore a CAV that has the right of way); the MPC and the
posterior shield under it are there for that.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.base import Agent
from merge_env.config import MergeRampConfig
from merge_env.dynamics import bounded_step
from merge_env.responsibility import cav_committed, ramp_committed

MARGIN = 1e-3  # m: observations are float32, rounded by up to 8e-6 m at these positions


@dataclass(frozen=True)
class GuardConfig:
    """The guard's settings.

    Attributes:
        grid: accelerations tried, evenly over the CAV's bounds, when the proposed one is not
            admissible.
    """

    grid: int = 11

    def __post_init__(self) -> None:
        if not (isinstance(self.grid, int) and self.grid >= 2):
            raise ValueError(f"guard grid must be an integer >= 2, got {self.grid!r}")


class RightOfWayGuard:
    """Replaces a CAV action that could take the right of way (see the module's docstring).

    Args:
        config: the scenario (its bounds, its conflict zone and its right-of-way rule).
        guard: the grid of fallback accelerations.
    """

    def __init__(self, config: MergeRampConfig, guard: GuardConfig | None = None):
        self.config, self.guard = config, guard or GuardConfig()
        self.rule = config.right_of_way_args
        # the zone's edges moved by the observations' rounding, each to the strict side of its test
        lo, hi = self.rule.zone_lo, self.rule.zone_hi
        self._early = self.rule._replace(zone_lo=lo - MARGIN, zone_hi=hi + MARGIN)
        self._late = self.rule._replace(zone_lo=lo + MARGIN)
        lo, hi = config.cav_accel
        self._grid = np.linspace(hi, lo, self.guard.grid)
        self.overrides = 0
        self.last_info: dict = {}

    def filter(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The actions (n,) to apply in the episodes at ``states`` (n, 6) given the proposed ones."""
        actions = np.asarray(actions, np.float64).reshape(-1)
        candidates = np.concatenate([actions[:, None], np.broadcast_to(self._grid, (len(actions), len(self._grid)))], 1)
        ok = self.admissible(states, candidates)
        nearest = np.where(ok, np.abs(candidates - actions[:, None]), np.inf)
        nearest[:, 0] = np.where(ok[:, 0], -1.0, np.inf)  # the proposed action first
        choice = np.argmin(nearest, axis=1)
        none = ~ok.any(axis=1)  # only from a start within MARGIN of committing: brake
        out = np.where(none, self.config.cav_accel[0], candidates[np.arange(len(actions)), choice])
        override = out != actions
        self.overrides += int(override.sum())
        self.last_info = {"guard_override": override, "guard_none_admissible": none}
        return out

    def admissible(self, states: np.ndarray, candidates: np.ndarray) -> np.ndarray:
        """Whether each candidate acceleration (n, C) is admissible in its episode's state."""
        c = self.config
        z1, v1, z2, v2 = (np.asarray(states, np.float64)[:, i, None] for i in (0, 1, 3, 4))
        z1n, v1n, _ = bounded_step(z1, v1, candidates, *c.cav_accel, *c.cav_speed, c.dt)
        can_stop = ~cav_committed(z1n, v1n, self._early)
        committed = cav_committed(z1, v1, self._late)
        return can_stop | committed | ~ramp_committed(z2, v2, self._early)


class GuardedAgent(Agent):
    """Any agent with the right-of-way guard on its actions (``load_agent(name, guard=True)``).

    Args:
        agent: the agent whose actions are guarded.
        guard: the guard, for the scenario the agent plans with.
    """

    def __init__(self, agent: Agent, guard: RightOfWayGuard):
        super().__init__(agent.config)
        self.agent, self.guard = agent, guard

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        actions, state = self.agent.predict(observation, state, episode_start, deterministic)
        batch = np.asarray(observation, np.float64).reshape(-1, 6)
        guarded = self.guard.filter(batch, np.asarray(actions, np.float64).reshape(-1))
        return guarded.astype(np.float32).reshape(np.shape(actions)), state

    @property
    def last_info(self) -> dict:
        return {**getattr(self.agent, "last_info", {}), **self.guard.last_info}
