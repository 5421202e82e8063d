"""The agent protocol: stable-baselines3's ``predict``, on one observation or a batch."""

from __future__ import annotations

from typing import Any

import numpy as np

from merge_env.config import MergeRampConfig

OBSERVATION_LIMIT = 1e6
"""Largest magnitude of an observation's entries (m, m/s, m/s^2) an agent accepts: far beyond any
state of the scenario, and small enough that no agent's arithmetic overflows."""


class Agent:
    """Base of every merge-ramp agent.

    Subclasses implement :meth:`act` on a batch of observations ``(N, 6)``; :meth:`predict` adds
    stable-baselines3's calling convention and checks its input, so ``evaluate_policy`` runs any
    agent and no agent sees a malformed or non-finite observation.
    """

    obs_dim = 6
    """Numbers in one observation: MergeRamp-v0's ``y_t`` (an agent of MergeRampTraffic-v0's own
    observation takes its ``(1 + K) * 6``)."""

    def __init__(self, config: MergeRampConfig):
        self.config = config

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        """CAV accelerations (N,) in m/s^2 for observations ``y_t`` (N, 6), float64 and finite."""
        raise NotImplementedError

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions for one observation (6,) or a batch (N, 6): shape (1,) or (N, 1), float32, m/s^2.

        Args:
            observation: ``y_t = (z1, v1, u1_prev, z2, v2, u2_prev)`` (m, m/s, m/s^2).
            state: unused by merge-ramp agents (they keep their memory themselves); returned unchanged.
            episode_start: (N,) bools, True where a new episode starts (resets per-episode memory);
                ``None`` means every observation starts one.
            deterministic: accepted for the protocol; merge-ramp agents are deterministic.

        Raises:
            ValueError: for an observation of another shape, a non-numeric or non-finite one, one
                with an entry beyond :data:`OBSERVATION_LIMIT`, or an ``episode_start`` of another
                length.
        """
        batch, single = observation_batch(observation, self.obs_dim)
        starts = episode_starts(episode_start, len(batch))
        u = np.asarray(self.act(batch, starts), dtype=np.float64).reshape(-1)
        lo, hi = self.config.cav_accel
        actions = np.clip(u, lo, hi).astype(np.float32).reshape(-1, 1)
        return (actions[0] if single else actions), state


def observation_batch(observation: Any, size: int = 6) -> tuple[np.ndarray, bool]:
    """``(batch (N, size) float64, single)`` from one observation (size,) or a batch (N, size).

    Raises:
        ValueError: naming what is wrong with ``observation``.
    """
    obs = np.asarray(observation)
    if obs.dtype.kind not in "iuf":
        raise ValueError(f"observation must be real numbers, got dtype {obs.dtype}")
    single = obs.ndim == 1
    batch = obs.reshape(1, -1) if single else obs
    if batch.ndim != 2 or batch.shape[1] != size or len(batch) == 0:
        raise ValueError(f"observation must have shape ({size},) or (N, {size}) with N >= 1, got {obs.shape}")
    batch = batch.astype(np.float64)
    if np.abs(batch).max() <= OBSERVATION_LIMIT:  # false for a NaN too: one test on the common path
        return batch, single
    bad = ~np.isfinite(batch).all(axis=1)
    if bad.any():
        raise ValueError(f"observation must be finite; rows {np.flatnonzero(bad).tolist()[:10]} are not")
    bad = (np.abs(batch) > OBSERVATION_LIMIT).any(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad).tolist()[:10]
        raise ValueError(f"observation entries must be within +-{OBSERVATION_LIMIT:g}; rows {rows} are not")
    return batch, single


def episode_starts(episode_start: Any, n: int) -> np.ndarray:
    """``episode_start`` as (n,) bools (all True for ``None``); a length other than ``n`` raises."""
    if episode_start is None:
        return np.ones(n, bool)
    starts = np.asarray(episode_start)
    if starts.dtype.kind not in "biuf":
        raise ValueError(f"episode_start must be bools, got dtype {starts.dtype}")
    starts = starts.reshape(-1)
    if len(starts) != n:
        raise ValueError(f"episode_start must have one entry per observation ({n}), got {len(starts)}")
    return starts.astype(bool)
