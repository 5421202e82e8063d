"""MergeRampTraffic-v0: MergeRamp-v0's roads with streams of vehicles on both, one ego CAV.

The ego CAV starts on the main road with the first ramp HDV as MergeRamp-v0 draws them (the same
seven uniforms of the same seed); more vehicles then arrive at the start of each road and leave
past the end of the main road's zone (:mod:`merge_env.traffic.sim`). The episode ends when the
ego CAV leaves or collides, or after the scenario's ``max_episode_steps``. With no arrivals
(``q_main = q_ramp = 0``) it is MergeRamp-v0's episode, bit for bit.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from merge_env.env import action_space, checked_seed, scalar_action
from merge_env.reward import total_reward
from merge_env.traffic.config import TrafficConfig, make_traffic_config
from merge_env.traffic.sim import EGO, FEATURES, FIRST_HDV, CavStep, TrafficSim
from merge_env.traffic.vehicles import RAMP

OBS_BOUND = 1e5  # beyond any position, speed or acceleration an episode reaches


def observation_space(config: TrafficConfig) -> spaces.Box:
    """Box of a CAV's observation: ``(1 + k_nearest)`` rows of :data:`FEATURES`, flattened."""
    size = (1 + config.k_nearest) * len(FEATURES)
    return spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(size,), dtype=np.float32)


def cav_reward(step: CavStep, config: TrafficConfig) -> tuple[float, dict]:
    """A controlled CAV's reward and its terms: MergeRamp-v0's against its conflict partner, with
    the collision penalty on a collision with its leader too."""
    terms = dict(step.outcome.reward_terms)
    if step.rear_end and not step.outcome.collision:
        terms["collision"] = -config.scenario.reward.collision_penalty
    return float(total_reward(terms)), terms


class MergeRampTrafficEnv(gym.Env):
    """Streams of vehicles on both roads of the merge, the ego CAV on the main road controlled.

    Observation: ``(1 + k_nearest) * 6`` float32, rows of :data:`FEATURES` one after another
    (``obs.reshape(1 + k_nearest, 6)``): the ego's row, then its ``k_nearest`` nearest vehicles
    (by distance along the roads, which both measure to the conflict point), nearest first, with
    ``z`` and ``v`` relative to the ego; absent ones all 0. Action: the ego's acceleration,
    m/s^2 (MergeRamp-v0's). Reward: :func:`cav_reward`. ``info["state"]`` is the ``y_t`` of the
    ego and its conflict partner; the last step's ``info`` holds the ego's MergeRamp-v0 metrics
    against its partners, and under ``"traffic"`` the traffic's
    (:meth:`~merge_env.traffic.sim.TrafficSim.traffic_metrics`).

    Args:
        render_mode: ``None`` or ``"rgb_array"``.
        config: a :class:`~merge_env.traffic.config.TrafficConfig` or a dict of its fields.
        compiled: step the vehicles with the numba kernels of :mod:`merge_env.traffic.kernel`
            (compiled, or loaded from numba's disk cache, on the first step); ``False`` steps
            them in numpy, the reference, with the same episodes bit for bit.
        **overrides: fields of the config, applied on top of ``config``.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(
        self,
        render_mode: str | None = None,
        config: TrafficConfig | dict | None = None,
        compiled: bool = True,
        **overrides: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = make_traffic_config(config, **overrides)
        self.render_mode = render_mode
        self.action_space = action_space(self.config.scenario)
        self.observation_space = observation_space(self.config)
        self.sim = TrafficSim(self.config, compiled=compiled)
        self._started = False
        self._done = False
        self._renderer = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options`` are MergeRamp-v0's (``"state"`` of the ego and the first
        HDV, ``"driver"`` of that HDV)."""
        super().reset(seed=checked_seed(seed))
        self.sim.reset(self.np_random, options)
        self._started, self._done = True, False
        return self.sim.observation(EGO), {"state": np.array(self.sim.pair_state(EGO, FIRST_HDV)), "vehicles": 2}

    def step(self, action):
        """Apply the ego's acceleration for one step of ``dt`` seconds; every other vehicle moves."""
        if not self._started or self._done:
            raise RuntimeError("call reset() before step(): the episode has not started or has ended")
        lo, hi = self.config.scenario.cav_accel
        u = scalar_action(action)
        u_box = min(max(u, lo), hi)
        steps, _ = self.sim.step({EGO: u_box})
        ego = steps[EGO]
        reward, terms = cav_reward(ego, self.config)
        terminated = ego.collided or bool(ego.outcome.reached_end)
        truncated = not terminated and self.sim.steps >= self.config.scenario.max_episode_steps
        self._done = terminated or truncated
        info = {
            "state": np.array(self.sim.pair_state(EGO, self.sim.partner[EGO])),
            "reward_terms": terms,
            "action_clipped": u_box != u,
            "vehicles": int(self.sim.vehicles.alive.sum()),
        }
        if self._done:
            info.update(self.sim.metrics(EGO))
            info["collision"] = bool(info["collision"]) or ego.collided
            info["traffic"] = self.sim.traffic_metrics()
        return self.sim.observation(EGO), reward, terminated, truncated, info

    def episode_metrics(self) -> dict[str, Any]:
        """The ego's MergeRamp-v0 metrics against its conflict partners so far."""
        return self.sim.metrics(EGO)

    def render(self):
        """A top-down ``(H, W, 3)`` uint8 frame of the roads and every vehicle."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        from merge_env.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.config.scenario)
        veh = self.sim.vehicles
        alive = veh.alive
        return self._renderer.draw_traffic(veh.z[alive], veh.road[alive] == RAMP, veh.cav[alive], EGO, self.sim.time)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
