"""What an agent of MergeRampTraffic-v0 reads off its observation: the ego's neighbours, its next
conflict partners and its leader, as the traffic env defines them
(:mod:`merge_env.traffic.neighbours`)."""

from __future__ import annotations

import numpy as np

from merge_env.traffic import TrafficConfig
from merge_env.traffic.neighbours import partner_rank
from merge_env.traffic.sim import FEATURES

PRESENCE, ROAD, Z, V, U, CAV = range(len(FEATURES))
"""Columns of an observation's rows."""


class Neighbours:
    """The ego's neighbours in traffic observations ``rows`` (N, 1 + k, 6), in absolute terms.

    Attributes:
        z, v: (N, k) each neighbour's position (m) and speed (m/s).
        rank: (N, k) how soon each ramp vehicle is a conflict partner
            (:func:`~merge_env.traffic.neighbours.partner_rank`, smallest first; ``inf`` for the
            absent and the main road's).
    """

    def __init__(self, rows: np.ndarray, traffic: TrafficConfig):
        self.rows, self.traffic = rows, traffic
        ego, others = rows[:, 0], rows[:, 1:]
        self.present = others[..., PRESENCE] > 0.5
        self.z = ego[:, None, Z] + others[..., Z]
        self.v = ego[:, None, V] + others[..., V]
        on_ramp = self.present & (others[..., ROAD] > 0.5)
        self.rank = np.where(on_ramp, partner_rank(self.z, traffic.scenario.conflict_point), np.inf)

    def partners(self, count: int) -> np.ndarray:
        """The neighbours (N, count) that are the ego's next ``count`` conflict partners, soonest
        first (the first is the traffic env's partner; ``rank`` says which are absent)."""
        return np.argsort(self.rank, axis=1, kind="stable")[:, :count]

    def leader(self, partner: np.ndarray, has_partner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The gap (m, ``inf`` without one) to the ego's leader, the nearest vehicle ahead on its
        road or past the conflict point other than its conflict partner ``partner`` (N,), and the
        leader's speed."""
        others, z_c, length = self.rows[:, 1:], self.traffic.scenario.conflict_point, self.traffic.follow.vehicle_length
        n = np.arange(len(others))
        is_partner = np.zeros_like(self.present)
        is_partner[n, partner] = has_partner
        ahead = self.present & ~is_partner & (others[..., Z] > 0.0) & ((others[..., ROAD] < 0.5) | (self.z >= z_c))
        gaps = np.where(ahead, others[..., Z] - length, np.inf)
        lead = np.argmin(gaps, axis=1)
        return gaps[n, lead], self.v[n, lead]
