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


TRACK_TOLERANCE = 1.0
"""m: how far from its constant-velocity position a partner may be a step later and still be
recognised (a step of 0.2 s at the HDV's strongest acceleration moves it 0.1 m off it; vehicles
of one road are a length, 5 m, apart)."""


class PartnerTracker:
    """Who each of the ego's next ``count`` conflict partners is, from one observation to the next.

    The traffic observation names no vehicle, and a partner's rank changes (the first passes the
    conflict point, the second becomes the first, a new one arrives), so a predictor with a memory
    of each partner (the AIS model's state) needs to know which partner of the last step each one
    is. Vehicles of one road keep their order and stay a vehicle length apart, while a step moves
    a vehicle less than ``TRACK_TOLERANCE`` from where its speed would take it; so the partner
    found within that distance of a last-step partner's constant-velocity position is that one
    (one put back behind its leader after running into it may be taken for a new partner).

    Args:
        count: partners tracked (the MPC's ``partners``).
        dt: the step, s.
    """

    def __init__(self, count: int, dt: float):
        self.count, self.dt = count, dt
        self._z = np.zeros((0, count))  # last step's partners, (N, count): positions (m), speeds, presence
        self._v = np.zeros((0, count))
        self._present = np.zeros((0, count), bool)

    def update(self, seen: Neighbours, episode_start: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """This step's partners ``(picked, present, was)`` (N, count) each: the neighbours that are
        the next partners (soonest first, :meth:`Neighbours.partners`), whether each is there, and
        which slot of the last step each was in (-1: none, a partner new to the ego)."""
        picked = seen.partners(self.count)
        if picked.shape[1] < self.count:  # the observation shows fewer vehicles than the partners asked
            raise ValueError(f"{self.count} partners tracked but the observation shows {picked.shape[1]} vehicles")
        n = np.arange(len(picked))[:, None]
        present = np.isfinite(seen.rank[n, picked])
        z, v = seen.z[n, picked], seen.v[n, picked]
        if len(self._z) != len(picked):
            self._z, self._v = np.zeros_like(z), np.zeros_like(v)
            self._present = np.zeros_like(present)
        expected = self._z + self.dt * self._v
        close = np.abs(z[:, :, None] - expected[:, None, :]) < TRACK_TOLERANCE
        close &= present[:, :, None] & (self._present & ~np.asarray(episode_start, bool)[:, None])[:, None, :]
        was = np.where(close.any(axis=2), np.argmax(close, axis=2), -1)
        self._z, self._v, self._present = z, v, present
        return picked, present, was
