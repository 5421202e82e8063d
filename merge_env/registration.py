"""Registration of MergeRamp-v0 with Gymnasium (done by ``import merge_env``)."""

from __future__ import annotations

import gymnasium as gym

from merge_env.config import default_config

ENV_ID = "MergeRamp-v0"
SUMO_ENV_ID = "MergeRampSumo-v0"
ENV_IDS = (ENV_ID, SUMO_ENV_ID)
"""The scenario's envs: the IRL driver's, then SUMO's (the ``sumo`` extra)."""
TRAFFIC_ENV_ID = "MergeRampTraffic-v0"
"""The merge with streams of vehicles on both roads (:mod:`merge_env.traffic`)."""


def register_envs() -> None:
    """Register ``MergeRamp-v0`` and its vector env, ``MergeRampSumo-v0`` (whose constructor
    needs the ``sumo`` extra) and ``MergeRampTraffic-v0``; idempotent."""
    if TRAFFIC_ENV_ID not in gym.registry:
        gym.register(
            id=TRAFFIC_ENV_ID,
            entry_point="merge_env.traffic.env:MergeRampTrafficEnv",
            vector_entry_point="merge_env.traffic.vector_env:MergeRampTrafficVectorEnv",
            max_episode_steps=default_config().max_episode_steps,
        )
    if SUMO_ENV_ID not in gym.registry:
        gym.register(
            id=SUMO_ENV_ID,
            entry_point="merge_env.sumo.env:MergeRampSumoEnv",
            vector_entry_point="merge_env.sumo.vector_env:MergeRampSumoVectorEnv",
            max_episode_steps=default_config().max_episode_steps,
        )
    if ENV_ID in gym.registry:
        return
    gym.register(
        id=ENV_ID,
        entry_point="merge_env.env:MergeRampEnv",
        vector_entry_point="merge_env.vector_env:MergeRampVectorEnv",
        max_episode_steps=default_config().max_episode_steps,
    )
