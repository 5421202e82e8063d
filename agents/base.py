"""The agent protocol: stable-baselines3's ``predict``, on one observation or a batch."""

from __future__ import annotations

from typing import Any

import numpy as np

from merge_env.config import MergeRampConfig, make_config


def config_of(env: Any = None, config: MergeRampConfig | dict | None = None) -> MergeRampConfig:
    """The scenario config an agent plans with: the env's (``env.unwrapped.config``) or the given one."""
    if env is not None:
        if config is not None:
            raise ValueError("pass either env= or config=, not both")
        return env.unwrapped.config
    return make_config(config)


class Agent:
    """Base of every merge-ramp agent.

    Subclasses implement :meth:`act` on a batch of observations ``(N, 6)``; :meth:`predict` adds
    stable-baselines3's calling convention, so ``evaluate_policy`` runs any agent.
    """

    def __init__(self, config: MergeRampConfig):
        self.config = config

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        """CAV accelerations (N,) in m/s^2 for observations ``y_t`` (N, 6)."""
        raise NotImplementedError

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Actions for one observation (6,) or a batch (N, 6): shape (1,) or (N, 1), float32.

        Args:
            observation: ``y_t = (z1, v1, u1_prev, z2, v2, u2_prev)`` (m, m/s, m/s^2).
            state: unused by memoryless agents; returned unchanged.
            episode_start: (N,) bools, True where a new episode starts (resets per-episode memory).
            deterministic: accepted for the protocol; merge-ramp agents are deterministic.
        """
        obs = np.asarray(observation, dtype=np.float64)
        single = obs.ndim == 1
        batch = obs.reshape(1, -1) if single else obs
        if batch.ndim != 2 or batch.shape[1] != 6:
            raise ValueError(f"observation must have shape (6,) or (N, 6), got {obs.shape}")
        starts = np.ones(len(batch), bool) if episode_start is None else np.asarray(episode_start, bool).reshape(-1)
        u = np.asarray(self.act(batch, starts), dtype=np.float64).reshape(-1)
        lo, hi = self.config.cav_accel
        actions = np.clip(u, lo, hi).astype(np.float32).reshape(-1, 1)
        return (actions[0] if single else actions), state
