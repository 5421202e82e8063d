"""Rule-based CAV baselines: constant speed and IDM car-following with the HDV as virtual leader."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.base import Agent
from merge_env.config import MergeRampConfig


class ConstantSpeedAgent(Agent):
    """Holds its speed: zero acceleration, whatever the HDV does."""

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        return np.zeros(len(observations))


@dataclass(frozen=True)
class IDMParams:
    """Intelligent Driver Model parameters (Treiber et al. 2000).

    Attributes:
        desired_speed: m/s; ``None`` means the CAV's speed bound.
        time_headway: desired time gap T, s.
        min_gap: jam distance s0, m.
        max_accel: a, m/s^2; ``None`` means the CAV's upper acceleration bound.
        comfortable_decel: b, m/s^2 (positive).
        delta: free-road exponent.
        vehicle_length: subtracted from the bumper-to-bumper gap, m.
    """

    desired_speed: float | None = None
    time_headway: float = 1.5
    min_gap: float = 2.0
    max_accel: float | None = None
    comfortable_decel: float = 2.0
    delta: float = 4.0
    vehicle_length: float = 5.0


class IDMAgent(Agent):
    """IDM car-following where the HDV, mapped onto the main road, is the leader when ahead.

    Both roads measure position from the start of the control zone and meet at the same
    ``z_c``, so ramp position ``z2`` is the HDV's virtual position on the main road.
    """

    def __init__(self, config: MergeRampConfig, params: IDMParams | None = None):
        super().__init__(config)
        self.params = params or IDMParams()

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        z1, v1, _, z2, v2, _ = observations.T
        return self.accel(v1, np.where(z2 > z1, z2 - z1 - self.params.vehicle_length, np.inf), v2)

    def accel(self, v1: np.ndarray, gap: np.ndarray, v_leader: np.ndarray, min_gap=None) -> np.ndarray:
        """The IDM's acceleration, m/s^2, at speed ``v1`` (m/s) with ``gap`` (m, ``inf``: a free
        road) to a leader at ``v_leader`` (m/s); ``min_gap`` (m) replaces the jam distance."""
        p = self.params
        v0 = self.config.cav_speed[1] if p.desired_speed is None else p.desired_speed
        a = self.config.cav_accel[1] if p.max_accel is None else p.max_accel
        s0 = p.min_gap if min_gap is None else min_gap
        leader = np.isfinite(gap)
        gap = np.maximum(np.where(leader, gap, np.inf), 0.1)
        s_star = s0 + np.maximum(
            v1 * p.time_headway + v1 * (v1 - v_leader) / (2.0 * np.sqrt(a * p.comfortable_decel)), 0.0
        )
        interaction = np.where(leader, (s_star / gap) ** 2, 0.0)
        return a * (1.0 - (v1 / v0) ** p.delta - interaction)
