"""Predictors of the HDV's future ``(z2_hat, v2_hat)`` at steps ``1..H``, as MPC plug-ins.

The protocol: ``reset(observation)`` at an episode's start, ``update(observation)`` with each new
observation, ``predict(observation, plan)`` given the CAV's planned accelerations (H,).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from merge_env.backend import SCALAR


class Predictor(Protocol):
    """What the iterative MPC needs from a model of the HDV."""

    def reset(self, observation: np.ndarray) -> None: ...

    def update(self, observation: np.ndarray) -> None: ...

    def predict(self, observation: np.ndarray, plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class ConstantVelocityPredictor:
    """The HDV keeps its current speed: ``z2_hat_k = z2 + k dt v2``."""

    def __init__(self, horizon: int, dt: float):
        self._k_dt = dt * np.arange(1, horizon + 1)

    def reset(self, observation: np.ndarray) -> None:
        pass

    def update(self, observation: np.ndarray) -> None:
        pass

    def predict(self, observation: np.ndarray, plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z2, v2 = float(observation[3]), float(observation[4])
        return z2 + self._k_dt * v2, np.full(len(self._k_dt), v2)


class OraclePredictor:
    """The env's own HDV driver rolled out against the plan: privileged, an upper bound.

    It steps the env's :class:`~merge_env.scenario.Scenario` from the env's exact float64 state
    with the current episode's true driver, so its prediction is what the env will do if the CAV
    follows the plan.

    Args:
        env: a MergeRamp-v0 env (wrapped or not) whose current episode is being controlled.
    """

    def __init__(self, env: Any):
        self._env = env.unwrapped
        if not hasattr(self._env, "scenario") or not hasattr(self._env, "driver"):
            raise ValueError("the oracle predictor needs a single MergeRamp-v0 env (env=...), not a vector env")

    def reset(self, observation: np.ndarray) -> None:
        pass

    def update(self, observation: np.ndarray) -> None:
        pass

    def predict(self, observation: np.ndarray, plan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        env = self._env
        d = env.driver
        driver = (d.w1, d.w2, d.w3, d.v_ref)
        state = tuple(float(x) for x in env.state)
        stats = env.scenario.initial_stats(state[0], state[3], SCALAR)
        z2_hat, v2_hat = np.empty(len(plan)), np.empty(len(plan))
        for k, u in enumerate(plan):
            state, stats = env.scenario.step(state, stats, float(u), driver, SCALAR)[:2]
            z2_hat[k], v2_hat[k] = state[3], state[4]
        return z2_hat, v2_hat
