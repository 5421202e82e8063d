"""The traffic at the merge with every CAV an agent: a PettingZoo ``ParallelEnv``.

``merge_env.traffic.parallel_env(...)`` takes MergeRampTraffic-v0's settings. Agent ``cav_N`` is
the N-th CAV of the episode (``cav_0`` the ego, on the main road from the start; the others
arrive with the traffic's ``penetration``); each observes, acts and is rewarded as
MergeRampTraffic-v0's ego does, and its episode ends when it leaves the road or collides, or at
the time limit (truncated). Needs the ``traffic`` extra (``pip install -e ".[traffic]"``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium.utils import seeding

from merge_env.env import action_space, scalar_action
from merge_env.traffic.config import make_traffic_config
from merge_env.traffic.env import cav_reward, observation_space
from merge_env.traffic.sim import EGO, TrafficSim

try:
    from pettingzoo import ParallelEnv
except ImportError:  # the extra is missing: parallel_env says so
    ParallelEnv = object


def parallel_env(config=None, compiled: bool = True, **overrides: Any) -> MergeRampTrafficParallelEnv:
    """The traffic with every CAV an agent (the module's docstring); the same arguments as
    MergeRampTraffic-v0."""
    if ParallelEnv is object:
        raise ImportError('the PettingZoo env needs the traffic extra: pip install -e ".[traffic]"')
    return MergeRampTrafficParallelEnv(config, compiled, **overrides)


class MergeRampTrafficParallelEnv(ParallelEnv):
    """See the module's docstring. ``possible_agents`` names as many CAVs as the roads can hold
    vehicles over an episode at most (``max_vehicles`` at a time); most never arrive."""

    metadata: ClassVar[dict] = {"name": "merge_ramp_traffic_v0", "render_modes": []}

    def __init__(self, config=None, compiled: bool = True, **overrides: Any):
        self.config = make_traffic_config(config, **overrides)
        self.sim = TrafficSim(self.config, control_all_cavs=True, compiled=compiled)
        self.possible_agents = [f"cav_{n}" for n in range(self.config.max_vehicles)]
        self.agents: list[str] = []
        self._slots: dict[str, int] = {}
        self._count = 0
        self._rng, _ = seeding.np_random(None)
        self._observation_space = observation_space(self.config)
        self._action_space = action_space(self.config.scenario)

    def observation_space(self, agent: str):
        """Every agent's observation space (one object): MergeRampTraffic-v0's."""
        return self._observation_space

    def action_space(self, agent: str):
        """Every agent's action space (one object): the CAV's acceleration, m/s^2."""
        return self._action_space

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options`` may carry MergeRamp-v0's ``"state"`` and ``"driver"``
        (of the ego and the first HDV); other keys are ignored."""
        if seed is not None:
            self._rng, _ = seeding.np_random(seed)
        pair_options = {k: v for k, v in (options or {}).items() if k in ("state", "driver")}
        self.sim.reset(self._rng, pair_options)
        self._slots, self._count = {}, 0
        self._name(EGO)
        self.agents = list(self._slots)
        return {a: self.sim.observation(s) for a, s in self._slots.items()}, {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        """One step: every live agent's acceleration (m/s^2) in ``actions``."""
        missing = set(self.agents) - set(actions)
        if missing:
            raise ValueError(f"no action for the live agent(s) {sorted(missing)}")
        lo, hi = self.config.scenario.cav_accel
        controlled = {self._slots[a]: min(max(scalar_action(actions[a]), lo), hi) for a in self.agents}
        steps, arrived = self.sim.step(controlled)
        limit = self.sim.steps >= self.config.scenario.max_episode_steps
        obs, rewards, terminated, truncated, infos = {}, {}, {}, {}, {}
        for agent in self.agents:
            slot = self._slots[agent]
            step = steps[slot]
            rewards[agent], terms = cav_reward(step, self.config)
            terminated[agent] = step.collided or step.left
            truncated[agent] = limit and not terminated[agent]
            obs[agent] = self.sim.observation(slot)
            infos[agent] = {"reward_terms": terms}
            if terminated[agent] or truncated[agent]:
                infos[agent].update(step.metrics or self.sim.metrics(slot), collision=bool(step.collided))
        for slot in arrived:
            agent = self._name(slot)
            obs[agent], rewards[agent], infos[agent] = self.sim.observation(slot), 0.0, {}
            terminated[agent] = False
            truncated[agent] = limit
        finished = {a for a in obs if terminated[a] or truncated[a]}
        self.agents = [a for a in obs if a not in finished]
        return obs, rewards, terminated, truncated, infos

    def _name(self, slot: int) -> str:
        agent = f"cav_{self._count}"
        self._count += 1
        self._slots[agent] = slot
        return agent

    def state(self) -> np.ndarray:
        """Every vehicle on the roads: ``(n, 6)`` rows of road, position, speed, last acceleration,
        CAV flag and its number in the episode."""
        veh = self.sim.vehicles
        alive = veh.alive
        return np.stack(
            [veh.road[alive], veh.z[alive], veh.v[alive], veh.u[alive], veh.cav[alive], veh.ident[alive]], 1
        )
