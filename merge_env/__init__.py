"""merge_env: the on-ramp merging scenario and the ``MergeRamp-v0`` Gymnasium environment.

``import merge_env`` registers ``MergeRamp-v0``.  A process that has not imported it (a spawned
worker, say) gets the env with ``gymnasium.make("merge_env:MergeRamp-v0")``, which imports the
module first; ``gymnasium.register_envs(merge_env)`` marks the import as used for linters.
"""

from __future__ import annotations

from merge_env.config import ConfigError, MergeRampConfig, RewardConfig, default_config, make_config
from merge_env.driver import PRESETS, Driver, DriverDistribution, DriverModel, preset
from merge_env.env import MergeRampEnv
from merge_env.registration import ENV_ID, register_envs
from merge_env.vector_env import MergeRampVectorEnv

__version__ = "0.2.0"

register_envs()

__all__ = [
    "ENV_ID",
    "PRESETS",
    "ConfigError",
    "Driver",
    "DriverDistribution",
    "DriverModel",
    "MergeRampConfig",
    "MergeRampEnv",
    "MergeRampVectorEnv",
    "RewardConfig",
    "__version__",
    "default_config",
    "make_config",
    "preset",
]
