"""Who each vehicle reacts to: its leader on its lane, its conflict partner on the other road, and
the ego's nearest vehicles. Numpy over all pairs of the vehicles on the roads (tens of them).

Both roads measure position from the start of the control zone and meet at the conflict point
``z_c``, past which they are one lane:

- a vehicle's *conflict partner* is the vehicle of the other road that comes next to the conflict
  point (the nearest short of it), or, when none is short of it, the one nearest past it: the
  vehicle whose conflict term the paper's driver weighs;
- its *leader* is the nearest vehicle ahead on its own road, or past the conflict point on the
  other, other than its partner. With one vehicle a road there is no leader, and each vehicle's
  partner is the other: the pair of MergeRamp-v0.
"""

from __future__ import annotations

import numpy as np

from merge_env.backend import NUMPY, compilable

NONE = -1
"""The index of no vehicle."""


@compilable
def partner_rank(z, z_c, xp=NUMPY):
    """How soon each vehicle is a partner, smallest first: short of the point, its distance to
    come; past it, behind every vehicle short of it, its distance gone."""
    return xp.where(z < z_c, z_c - z, 1e9 + (z - z_c))


def partners(z: np.ndarray, road: np.ndarray, alive: np.ndarray, z_c: float) -> np.ndarray:
    """Each vehicle's conflict partner (index, or :data:`NONE`), (n,)."""
    other = alive[None, :] & (road[None, :] != road[:, None])
    distance = np.where(other, partner_rank(z, z_c)[None, :], np.inf)
    best = np.argmin(distance, axis=1)
    return np.where(np.isfinite(distance[np.arange(len(z)), best]) & alive, best, NONE)


def leaders(z: np.ndarray, road: np.ndarray, alive: np.ndarray, partner: np.ndarray, z_c: float) -> np.ndarray:
    """Each vehicle's leader (index, or :data:`NONE`), (n,), given its ``partner``."""
    n = len(z)
    same_lane = (road[None, :] == road[:, None]) | (z[None, :] >= z_c)
    ahead = alive[None, :] & same_lane & (z[None, :] > z[:, None])
    ahead[np.arange(n), np.where(partner >= 0, partner, 0)] &= partner < 0
    gap = np.where(ahead, z[None, :] - z[:, None], np.inf)
    best = np.argmin(gap, axis=1)
    return np.where(np.isfinite(gap[np.arange(n), best]) & alive, best, NONE)


def nearest(z: np.ndarray, alive: np.ndarray, ego: int, k: int) -> np.ndarray:
    """The ``k`` vehicles nearest the ego in position (indices, :data:`NONE`-padded), nearest first."""
    distance = np.where(alive, np.abs(z - z[ego]), np.inf)
    distance[ego] = np.inf
    order = np.argsort(distance, kind="stable")[:k]
    picked = np.where(np.isfinite(distance[order]), order, NONE)
    return np.concatenate([picked, np.full(k - len(picked), NONE)])
