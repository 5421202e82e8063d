"""merge_env: the on-ramp merging scenario and the ``MergeRamp-v0`` Gymnasium environment.

Importing the package registers ``MergeRamp-v0``; the ``gymnasium.envs`` entry point registers it
too, so ``gymnasium.make("MergeRamp-v0")`` works in a fresh process (a spawned worker, say).
"""

from __future__ import annotations

from merge_env.config import ConfigError, MergeRampConfig, RewardConfig, default_config, make_config
from merge_env.driver import PRESETS, Driver, DriverDistribution, DriverModel, preset
from merge_env.registration import ENV_ID, register_envs

register_envs()

from merge_env.env import MergeRampEnv  # noqa: E402
from merge_env.vector_env import MergeRampVectorEnv  # noqa: E402

__all__ = [
    "ENV_ID",
    "ConfigError",
    "Driver",
    "DriverDistribution",
    "DriverModel",
    "MergeRampConfig",
    "MergeRampEnv",
    "MergeRampVectorEnv",
    "PRESETS",
    "RewardConfig",
    "default_config",
    "make_config",
    "preset",
]
