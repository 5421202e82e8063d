"""What an agent may read from the env it controls, however that env is wrapped or batched.

Agents plan with the env's :class:`~merge_env.config.MergeRampConfig`; privileged agents (the
oracle) also read each episode's exact state and driver.  :class:`EnvView` gives both for:

- a ``MergeRamp-v0`` env, wrapped or not (one episode);
- :class:`~merge_env.vector_env.MergeRampVectorEnv`, wrapped or not;
- any vector env of ``MergeRamp-v0`` envs with ``get_attr``: gymnasium's ``SyncVectorEnv`` and
  ``AsyncVectorEnv``, and stable-baselines3's ``DummyVecEnv`` and ``SubprocVecEnv`` (from
  ``make_vec_env``), also under ``VecNormalize`` and other VecEnv wrappers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from merge_env.config import MergeRampConfig, make_config
from merge_env.env import MergeRampEnv
from merge_env.traffic.config import TrafficConfig, make_traffic_config
from merge_env.vector_env import MergeRampVectorEnv


class EnvView:
    """The config, and the true states and drivers, of the episodes an env runs.

    Args:
        env: one of the envs listed in the module's docstring.

    Raises:
        ValueError: for anything else, or a vector env whose sub-envs differ in config.
    """

    def __init__(self, env: Any):
        inner = getattr(env, "unwrapped", env)
        if isinstance(inner, (MergeRampEnv, MergeRampVectorEnv)):
            self._native, self._env = inner, None
            self.config: MergeRampConfig = inner.config
            return
        if not callable(getattr(env, "get_attr", None)):
            raise ValueError(
                f"env must be a MergeRamp-v0 env, a MergeRampVectorEnv, or a vector env of MergeRamp-v0 envs "
                f"(gymnasium or stable-baselines3), got {type(env).__name__}"
            )
        self._native, self._env = None, env
        try:
            configs = list(env.get_attr("config"))
        except AttributeError:
            raise ValueError(f"{type(env).__name__}: its sub-envs are not MergeRamp-v0 envs (no config)") from None
        if any(c != configs[0] for c in configs[1:]):
            raise ValueError(f"{type(env).__name__}: its sub-envs run different scenarios; an agent plans with one")
        self.config = configs[0]

    @property
    def num_envs(self) -> int:
        """Episodes the env runs at once."""
        if self._native is not None:
            return getattr(self._native, "num_envs", 1)
        return int(self._env.num_envs)

    def states(self) -> np.ndarray:
        """Each episode's current ``y_t`` at float64, (n, 6)."""
        if self._native is not None:
            return np.asarray(self._native.state, float).reshape(-1, 6)
        return np.stack([np.asarray(s, float) for s in self._env.get_attr("state")])

    def require_irl_driver(self, who: str) -> None:
        """Refuse, naming ``who``, an env whose HDV is not driven by the IRL driver (its weights
        are what a privileged agent reads)."""
        family = self.config.driver_family
        if family != "irl":
            raise ValueError(f"{who} reads the env's IRL driver weights, and this env's driver is {family!r}")

    def drivers(self) -> np.ndarray:
        """Each episode's HDV driver ``(w1, w2, w3, v_ref)``, (4, n)."""
        if self._native is not None:
            return np.asarray(self._native.driver_parameters, float).reshape(4, -1)
        return np.stack([np.asarray(d, float) for d in self._env.get_attr("driver_parameters")], axis=1)


def config_of(env: Any = None, config: MergeRampConfig | dict | None = None) -> MergeRampConfig:
    """The scenario config an agent plans with: the env's, or ``config`` (the default if neither)."""
    if env is not None:
        if config is not None:
            raise ValueError("pass either env= or config=, not both")
        return EnvView(env).config
    return make_config(config)


def traffic_config_of(name: str, env: Any = None, config: TrafficConfig | dict | None = None) -> TrafficConfig:
    """The traffic the agent ``name`` drives the ego of: ``env``'s (a MergeRampTraffic-v0 env,
    wrapped or not), or ``config`` (the default if neither)."""
    if env is None:
        return make_traffic_config(config)
    traffic = getattr(getattr(env, "unwrapped", env), "config", None)
    if not isinstance(traffic, TrafficConfig):
        raise ValueError(f"{name} drives MergeRampTraffic-v0's ego; env is {type(env).__name__}")
    return traffic
