"""Run one episode of an agent in MergeRamp-v0 and keep its trajectory."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import merge_env  # noqa: F401  (registers MergeRamp-v0)
from agents.base import Agent


@dataclass
class EpisodeRecord:
    """One episode: ``states`` (T+1, 6) at float64, ``actions`` (T,) applied by the env, per-step
    ``rewards`` (T,), the episode ``metrics`` and the HDV's ``driver``."""

    dt: float
    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    metrics: dict[str, Any]
    driver: dict[str, float]
    infos: list[dict] = field(default_factory=list, repr=False)

    @property
    def times(self) -> np.ndarray:
        """Time of each state, s."""
        return np.arange(len(self.states)) * self.dt


def run_episode(env: gym.Env, agent: Agent, seed: int | None = None, options: dict | None = None) -> EpisodeRecord:
    """Roll ``agent`` out in ``env`` from ``reset(seed=seed, options=options)`` to the episode's end."""
    obs, info = env.reset(seed=seed, options=options)
    states, actions, rewards, infos = [info["state"]], [], [], []
    agent_state, start = None, np.array([True])
    while True:
        action, agent_state = agent.predict(obs, state=agent_state, episode_start=start, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        start = np.array([False])
        states.append(info["state"])
        actions.append(info["state"][2])
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            break
    metrics = env.unwrapped.episode_metrics()
    return EpisodeRecord(
        dt=env.unwrapped.config.dt,
        states=np.array(states),
        actions=np.array(actions),
        rewards=np.array(rewards),
        metrics=metrics,
        driver=info["driver"],
        infos=infos,
    )
