"""Running agents: one episode with its trajectory, or many seeded episodes in a vector env.

Episode ``seed`` is the episode a single ``MergeRamp-v0`` gives after ``reset(seed=seed)``,
whichever path runs it: the vector env reproduces single envs bit for bit, so results do not
depend on how many episodes run side by side.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from tqdm import tqdm

from agents.base import Agent
from merge_env.config import MergeRampConfig
from merge_env.vector_env import MergeRampVectorEnv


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


class RolloutHooks:
    """Callbacks of :func:`run_vectorised`, to record or steer episodes (the default does nothing).

    Slots are the vector env's sub-envs; ``owner[i]`` is the index into ``seeds`` of the episode
    slot ``i`` is running (-1 for a spare slot).
    """

    def on_start(self, agent: Agent, slots: np.ndarray, owner: np.ndarray) -> None:
        """Episodes just began in ``slots`` (their first observation is not acted on yet)."""

    def on_step(self, owner: np.ndarray, observations: np.ndarray, info: dict) -> None:
        """Every slot acted on ``observations`` (n, 6); ``info`` is the step's vector-env info."""


def run_vectorised(
    make_agent: Callable[[Any], Agent],
    seeds: Sequence[int],
    config: MergeRampConfig,
    n_envs: int = 256,
    progress: bool = True,
    hooks: RolloutHooks | None = None,
    options: Sequence[dict] | None = None,
) -> list[dict[str, Any]]:
    """Episode metrics for ``seeds`` (in that order), ``n_envs`` episodes stepped together.

    ``make_agent(env)`` builds the agent for the vector env; it sees a batch of ``n_envs``
    observations each step, with ``episode_start`` set for the slots that began a new episode.
    Slots left without a seed at the end keep running a spare episode whose result is dropped
    (the batch keeps its shape).  The schedule depends only on ``seeds`` and ``n_envs``.
    ``options``, one per seed, are each episode's reset options (``"state"`` and ``"driver"``).
    """
    seeds = [int(s) for s in seeds]
    hooks = hooks or RolloutHooks()
    n = max(1, min(n_envs, len(seeds)))
    env = MergeRampVectorEnv(n, config, autoreset_mode=AutoresetMode.DISABLED)
    agent = make_agent(env)
    owner = np.arange(n)  # index into seeds of each slot's episode (-1: spare)
    next_seed = n
    obs, _ = env.reset(seed=seeds[:n], options=_slot_options(options, owner))
    start = np.ones(n, bool)
    hooks.on_start(agent, np.arange(n), owner)
    results: list[dict[str, Any] | None] = [None] * len(seeds)
    with tqdm(total=len(seeds), disable=not progress, leave=False, desc="episodes") as bar:
        while any(r is None for r in results):
            actions, _ = agent.predict(obs, episode_start=start, deterministic=True)
            before = obs
            obs, _, terminated, truncated, info = env.step(actions)
            hooks.on_step(owner, before, info)
            done = terminated | truncated
            start = done.copy()
            if not done.any():
                continue
            reseed: list[int | None] = [None] * n
            for i in np.flatnonzero(done):
                if owner[i] >= 0:
                    results[owner[i]] = {k: np.asarray(info[k][i]).item() for k in info if f"_{k}" in info}
                    bar.update()
                owner[i], next_seed = (next_seed, next_seed + 1) if next_seed < len(seeds) else (-1, next_seed)
                reseed[i] = seeds[owner[i]] if owner[i] >= 0 else 0
            obs, _ = env.reset(seed=reseed, options={"reset_mask": done, **_slot_options(options, owner)})
            hooks.on_start(agent, np.flatnonzero(done), owner)
    return results  # type: ignore[return-value]


def _slot_options(options: Sequence[dict] | None, owner: np.ndarray) -> dict:
    """Batched reset options, one row per slot, from each slot's episode's own (spare slots
    replay the first episode's; rows of slots not being reset are ignored)."""
    if options is None:
        return {}
    chosen = [options[max(o, 0)] for o in owner]
    out: dict[str, Any] = {}
    if any("state" in o for o in chosen):
        out["state"] = np.array([o["state"] for o in chosen], float)
    if any("driver" in o for o in chosen):
        out["driver"] = {k: np.array([o["driver"][k] for o in chosen], float) for k in chosen[0]["driver"]}
    return out


def run_rounds(
    make_agent: Callable[[Any], Agent],
    seeds: Sequence[int],
    config: MergeRampConfig,
    env_id: str,
    n_envs: int = 256,
    progress: bool = True,
    hooks: RolloutHooks | None = None,
    options: Sequence[dict] | None = None,
) -> list[dict[str, Any]]:
    """Episode metrics for ``seeds`` (in that order) in the vector env of ``env_id``, whose
    sub-envs reset together (MergeRampSumo-v0's): rounds of up to ``n_envs`` consecutive seeds,
    each stepped until its last episode ends, the ended ones held meanwhile (``owner`` -1).
    ``options``, one per seed, are each episode's reset options (``"state"`` and ``"driver"``).
    """
    seeds = [int(s) for s in seeds]
    hooks = hooks or RolloutHooks()
    n = max(1, min(n_envs, len(seeds)))
    env = gym.make_vec(env_id, num_envs=n, config=config).unwrapped
    agent = make_agent(env)
    results: list[dict[str, Any]] = []
    with tqdm(total=len(seeds), disable=not progress, leave=False, desc="episodes") as bar:
        for first, count in _consecutive_runs(seeds, n):
            owner = np.arange(len(results), len(results) + n)
            owner[count:] = -1  # spare slots of a short round: their episodes are dropped
            chosen = None if options is None else [options[max(o, 0)] for o in owner]
            obs, _ = env.reset(seed=first, options=_round_options(chosen))
            hooks.on_start(agent, np.arange(n), owner)
            start, done, rows = np.ones(n, bool), owner < 0, [None] * count
            while not done.all():
                actions, _ = agent.predict(obs, episode_start=start, deterministic=True)
                before, start = obs, np.zeros(n, bool)
                obs, _, terminated, truncated, info = env.step(actions)
                hooks.on_step(np.where(done, -1, owner), before, info)
                for i in np.flatnonzero((terminated | truncated) & ~done):
                    rows[i] = {k: np.asarray(info[k][i]).item() for k in info if f"_{k}" in info}
                    bar.update()
                done |= terminated | truncated
            results += rows
    return results  # type: ignore[return-value]


def _consecutive_runs(seeds: list[int], n: int):
    """``(first seed, count)`` of each round: runs of consecutive seeds, at most ``n`` long."""
    k = 0
    while k < len(seeds):
        count = 1
        while count < n and k + count < len(seeds) and seeds[k + count] == seeds[k] + count:
            count += 1
        yield seeds[k], count
        k += count


def _round_options(chosen: list[dict] | None) -> dict:
    """One round's reset options, one row per slot, from each slot's episode's own."""
    if chosen is None:
        return {}
    out: dict[str, Any] = {}
    if any("state" in o for o in chosen):
        out["state"] = np.array([o["state"] for o in chosen], float)
    if any("driver" in o for o in chosen):
        out["driver"] = [o.get("driver") for o in chosen]
    return out


def run_sequential(
    make_agent: Callable[[gym.Env], Agent],
    seeds: Sequence[int],
    config: MergeRampConfig,
    progress: bool = True,
    env_id: str = "MergeRamp-v0",
    hooks: RolloutHooks | None = None,
) -> list[dict[str, Any]]:
    """Episode metrics for ``seeds``, one episode at a time in one env of ``env_id`` (an env with
    no vector env, such as MergeRampSumo-v0, or an agent that needs a single env).

    ``hooks`` see what :func:`run_vectorised` shows them, for a vector env of one slot: ``owner``
    is the episode's index into ``seeds`` and ``info`` the step's info with a batch axis.
    """
    hooks = hooks or RolloutHooks()
    env = gym.make(env_id, config=config)
    agent = make_agent(env)
    out = []
    for k, seed in enumerate(tqdm(seeds, disable=not progress, leave=False, desc="episodes")):
        owner = np.array([k])
        obs, _ = env.reset(seed=int(seed))
        hooks.on_start(agent, np.array([0]), owner)
        start = np.array([True])
        while True:
            action, _ = agent.predict(obs[None], episode_start=start, deterministic=True)
            next_obs, _, terminated, truncated, info = env.step(action[0])
            hooks.on_step(owner, obs[None], _batched(info))
            obs, start = next_obs, np.array([False])
            if terminated or truncated:
                break
        metrics = env.unwrapped.episode_metrics()
        out.append({k: np.asarray(v).item() for k, v in metrics.items()})
    return out


def _batched(info: dict) -> dict:
    """A single env's step info as a vector env of one slot gives it."""
    return {"state": info["state"][None], "driver": {k: np.array([v]) for k, v in info["driver"].items()}}
