"""Registration of MergeRamp-v0 with Gymnasium."""

from __future__ import annotations

import gymnasium as gym

ENV_ID = "MergeRamp-v0"


def register_envs() -> None:
    """Register ``MergeRamp-v0`` (idempotent: also called by the ``gymnasium.envs`` entry point)."""
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="merge_env.env:MergeRampEnv",
        vector_entry_point="merge_env.vector_env:MergeRampVectorEnv",
        max_episode_steps=200,
    )
