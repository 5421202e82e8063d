"""A Gymnasium wrapper that carries the AIS world model's information state through an episode."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from agents.ais_model import AISModel
from agents.predictors import AISPredictor


class AISWorldModelWrapper(gym.Wrapper):
    """Updates ``s_t = psi(s_{t-1}, y_t)`` on every ``reset`` and ``step`` of a MergeRamp-v0 env.

    ``info["ais_state"]`` holds ``s_t``; :meth:`predict` gives the model's HDV forecast for a
    candidate action or plan from the current state.  With ``record=True`` the wrapper keeps each
    episode's observations and both vehicles' actions in :attr:`rollouts`, in the layout of a
    dataset episode (``obs`` rows t = 0..T, ``u1``/``u2`` NaN on the final row), for retraining.

    Args:
        env: a MergeRamp-v0 env.
        model: a trained :class:`~agents.ais_model.AISModel`.
        record: keep the episodes' data.
    """

    def __init__(self, env: gym.Env, model: AISModel, record: bool = False):
        super().__init__(env)
        self.model = model.eval()
        self._predictor = AISPredictor(self.model)  # the model's compiled forward pass
        self.record = record
        self.rollouts: list[dict[str, np.ndarray]] = []
        self._state = self._predictor.inference.initial_state(1)
        self._obs: np.ndarray | None = None
        self._episode: dict[str, list] | None = None

    @property
    def information_state(self) -> np.ndarray:
        """``s_t`` (state_dim,)."""
        return self._state[0].copy()

    def reset(self, **kwargs) -> tuple[np.ndarray, dict[str, Any]]:
        self._finish_episode()
        obs, info = self.env.reset(**kwargs)
        self._state = self._encode(self._predictor.inference.initial_state(1), obs)
        self._obs = obs
        if self.record:
            self._episode = {"obs": [obs], "u1": [], "u2": []}
        return obs, {**info, "ais_state": self.information_state}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._state = self._encode(self._state, obs)
        self._obs = obs
        if self._episode is not None:
            self._episode["obs"].append(obs)
            self._episode["u1"].append(float(info["state"][2]))
            self._episode["u2"].append(float(info["state"][5]))
            if terminated or truncated:
                self._finish_episode()
        return obs, reward, terminated, truncated, {**info, "ais_state": self.information_state}

    def predict(self, plan) -> tuple[np.ndarray, np.ndarray]:
        """Predicted HDV positions (H,) and speeds (H,) if the CAV follows ``plan``: its H planned
        accelerations (m/s^2), or one action held for the whole horizon."""
        if self._obs is None:
            raise RuntimeError("call reset() before predict()")
        h = self.model.config.horizon
        plan = (
            np.broadcast_to(np.asarray(plan, float).reshape(-1), (h,))
            if np.size(plan) == 1
            else np.asarray(plan, float)
        )
        if plan.shape != (h,):
            raise ValueError(f"plan must be one action or {h} actions, got shape {np.shape(plan)}")
        self._predictor.state = self._state
        z, v = self._predictor.predict(np.asarray(self._obs, float)[None], plan[None])
        return z[0], v[0]

    def _encode(self, state: np.ndarray, obs) -> np.ndarray:
        return self._predictor.inference.encode(state, np.asarray(obs, np.float32)[None])

    def _finish_episode(self) -> None:
        if self._episode is not None and len(self._episode["obs"]) > 1:
            e = self._episode
            self.rollouts.append(
                {
                    "obs": np.array(e["obs"], np.float32),
                    "u1": np.array(e["u1"] + [np.nan]),
                    "u2": np.array(e["u2"] + [np.nan]),
                }
            )
        self._episode = None
