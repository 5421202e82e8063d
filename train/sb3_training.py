"""Training stable-baselines3 PPO and SAC on MergeRamp-v0 (or on MergeRampTraffic-v0's ego).

The env is wrapped in ``RescaleAction`` to [-1, 1] and a ``Monitor``; observations are
normalised by ``VecNormalize`` (positions reach 100 m while accelerations stay within a few
m/s^2), whose statistics are saved beside the policy and restored by
:class:`agents.sb3_policy.SB3Agent`.  Vector
envs are ``DummyVecEnv``: one MergeRamp-v0 step costs microseconds, less than a message to a
subprocess, so subprocess workers do not pay here.

The training reward is the env's with heavier safety terms, :data:`TRAINING_REWARD`: with the
default collision penalty (-100) a collision ends an episode for less than the speed costs of
driving it through safely, so a return-maximising agent learns to crash (docs/agents.md).

What a run writes is a pickle-free policy directory (:mod:`agents.sb3_policy`): the policy's
tensors as safetensors and the observation normalisation as JSON.  The periodic checkpoints under
``OUT/checkpoints`` are SB3's own archives, for resuming training in SB3; they are pickles.

Hyperparameters (non-default ones, and why):

- both: ``gamma = 0.99`` spans the 50-step episode; networks 64x64 (the observation has 6 numbers,
  42 in traffic).
- PPO: ``n_steps = 256`` per env with 8 envs (2048 a rollout, several episodes each), ``batch_size
  = 256``, ``ent_coef = 0.0`` (a Gaussian policy explores enough here), ``VecNormalize`` rewards
  too, since the collision penalty (-100) dwarfs the per-step costs.
- SAC: ``learning_starts = 2000`` (a few dozen episodes of random play first), ``buffer_size =
  200000``, ``batch_size = 256``, ``train_freq = 1``; rewards unnormalised (SAC's entropy tuning
  adapts to their scale).
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import RescaleAction
from safetensors.torch import save
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from tqdm import tqdm

from agents.base import Agent
from agents.sb3_policy import METADATA, WEIGHTS, SB3Agent, policy_metadata
from merge_env.config import default_config
from train.jobs.files import save_figure, write_bytes, write_json
from train.jobs.outputs import OutputDir

ALGOS = ("ppo", "sac")
HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    "ppo": dict(
        n_steps=256,
        batch_size=256,
        gamma=0.99,
        gae_lambda=0.95,
        ent_coef=0.0,
        learning_rate=3e-4,
        policy_kwargs=dict(net_arch=[64, 64]),
    ),
    "sac": dict(
        learning_starts=2000,
        buffer_size=200_000,
        batch_size=256,
        gamma=0.99,
        tau=0.005,
        train_freq=1,
        learning_rate=3e-4,
        policy_kwargs=dict(net_arch=[64, 64]),
    ),
}
TRAINING_REWARD = {"collision_penalty": 2000.0, "unsafe_penalty": 20.0}
EVAL_SEEDS = range(900_000, 900_050)  # fixed evaluation episodes, apart from training and benchmark seeds
ENVS = ("MergeRamp-v0", "MergeRampTraffic-v0")
"""The envs a policy can be trained in: the pair, or the traffic's ego (its default flows)."""


def training_reward_env(env_id: str) -> gym.Env:
    """``env_id`` with :data:`TRAINING_REWARD` (the traffic's scenario carries the pair's reward)."""
    if env_id not in ENVS:
        raise ValueError(f"env must be one of {ENVS}, got {env_id!r}")
    if env_id == ENVS[0]:
        return gym.make("merge_env:MergeRamp-v0", reward=TRAINING_REWARD)
    return gym.make("merge_env:MergeRampTraffic-v0", scenario={"reward": TRAINING_REWARD})


def _single_env(env_id: str) -> gym.Env:
    unit = np.ones(1, np.float32)
    return Monitor(RescaleAction(training_reward_env(env_id), -unit, unit), info_keywords=("unsafe", "collision"))


def make_training_env(n_envs: int, seed: int, norm_reward: bool, env_id: str = ENVS[0]):
    venv = DummyVecEnv([lambda: _single_env(env_id) for _ in range(n_envs)])
    venv.seed(seed)
    return VecNormalize(venv, norm_obs=True, norm_reward=norm_reward, gamma=0.99)


def train_sb3(
    algo: str,
    timesteps: int,
    n_envs: int,
    seed: int,
    out: str | Path,
    progress: bool = True,
    tensorboard: bool = False,
    eval_every: int = 20_000,
    env_id: str = ENVS[0],
) -> dict[str, Any]:
    """Train ``algo`` for ``timesteps`` env steps of ``env_id`` (one of :data:`ENVS`); writes the
    policy (``policy.json``, ``policy.safetensors``), ``curve.json``, ``curve.png`` and SB3
    checkpoints under ``out``; returns the summary."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if env_id not in ENVS:
        raise ValueError(f"env must be one of {ENVS}, got {env_id!r}")
    with OutputDir(out, "train-sb3") as out:
        return _train(cls_of(algo), algo, timesteps, n_envs, seed, out, progress, tensorboard, eval_every, env_id)


def cls_of(algo: str):
    """The SB3 algorithm class of ``algo``."""
    return PPO if algo == "ppo" else SAC


def _train(cls, algo, timesteps, n_envs, seed, out: Path, progress, tensorboard, eval_every, env_id) -> dict[str, Any]:
    venv = make_training_env(n_envs, seed, norm_reward=(algo == "ppo"), env_id=env_id)
    model = cls(
        "MlpPolicy",
        venv,
        seed=seed,
        verbose=0,
        tensorboard_log=str(out / "tb") if tensorboard else None,
        **HYPERPARAMETERS[algo],
    )
    (out / "checkpoints").mkdir(exist_ok=True)
    curve = _CurveCallback(venv, eval_every, out, progress, timesteps, env_id)
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=curve)
    seconds = time.perf_counter() - start
    export_policy(model, venv, algo, out, env_id)
    summary = {
        "algo": algo,
        "env": env_id,
        "timesteps": timesteps,
        "n_envs": n_envs,
        "seed": seed,
        "train_seconds": seconds,
        "hyperparameters": {k: v for k, v in HYPERPARAMETERS[algo].items() if k != "policy_kwargs"},
        "curve": curve.points,
    }
    write_json(out / "curve.json", summary)
    _curve_figure(curve.points, out / "curve.png", algo, env_id)
    return summary


class _CurveCallback(BaseCallback):
    """Every ``every`` steps: evaluate the current policy on the fixed episodes (mean return,
    unsafe %), save a checkpoint, and advance the progress bar."""

    def __init__(self, venv, every: int, out: Path, progress: bool, total: int, env_id: str):
        super().__init__()
        self.venv, self.every, self.out, self.env_id = venv, every, out, env_id
        self.points: list[dict[str, float]] = []
        self._next = every
        self._bar = tqdm(total=total, disable=not progress, desc="train-sb3")

    def _on_step(self) -> bool:
        self._bar.n = self.num_timesteps
        self._bar.refresh()
        if self.num_timesteps >= self._next:
            self._next += self.every
            self.points.append(
                {
                    "timesteps": self.num_timesteps,
                    **evaluate_fixed(training_agent(self.model, self.venv), env_id=self.env_id),
                }
            )
            point = self.points[-1]
            self._bar.set_postfix(ret=f"{point['mean_return']:.1f}", unsafe=f"{point['unsafe_pct']:.0f}%")
            self.model.save(self.out / "checkpoints" / f"checkpoint-{self.num_timesteps}.zip")
        return True

    def _on_training_end(self) -> None:
        self._bar.close()


def training_agent(model, venv) -> SB3Agent:
    """The agent of an SB3 model and its ``VecNormalize`` as they stand."""
    rms = venv.obs_rms
    return SB3Agent(model.policy, rms.mean, rms.var, venv.clip_obs, venv.epsilon, default_config())


def export_policy(model, venv, algo: str, out: Path, env_id: str = ENVS[0]) -> None:
    """Write the pickle-free policy directory of :mod:`agents.sb3_policy` into ``out``."""
    state = {k: v.detach().cpu().contiguous() for k, v in model.policy.state_dict().items()}
    data = save(state)
    net_arch = HYPERPARAMETERS[algo]["policy_kwargs"]["net_arch"]
    meta = policy_metadata(
        algo,
        net_arch,
        venv.observation_space,
        venv.obs_rms,
        venv.clip_obs,
        venv.epsilon,
        hashlib.sha256(data).hexdigest(),
        extra={"env": env_id},
    )
    write_bytes(out / WEIGHTS, data)
    write_json(out / METADATA, meta)


def evaluate_fixed(agent: Agent, seeds=EVAL_SEEDS, env_id: str = ENVS[0]) -> dict[str, float]:
    """Mean return (training reward) and unsafe % of ``agent`` on the fixed evaluation episodes."""
    env = training_reward_env(env_id)
    returns, unsafe = zip(*(_return_and_unsafe(env, agent, s) for s in seeds))
    return {"mean_return": float(np.mean(returns)), "unsafe_pct": 100.0 * float(np.mean(unsafe))}


def _return_and_unsafe(env: gym.Env, agent: Agent, seed: int) -> tuple[float, bool]:
    """The return of one seeded episode of ``agent`` in ``env`` and whether it was unsafe."""
    obs, _ = env.reset(seed=seed)
    rewards, start = [], True
    while True:
        action, _ = agent.predict(obs, episode_start=np.array([start]))
        obs, reward, terminated, truncated, _ = env.step(action)
        rewards.append(reward)
        start = False
        if terminated or truncated:
            return float(np.array(rewards).sum()), bool(env.unwrapped.episode_metrics()["unsafe"])


def _curve_figure(points, path: Path, algo: str, env_id: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.2))
    FigureCanvasAgg(fig)
    a, b = fig.subplots(1, 2)
    steps = [p["timesteps"] for p in points]
    a.plot(steps, [p["mean_return"] for p in points], marker="o")
    a.set_xlabel("timesteps")
    a.set_ylabel("mean episode return")
    b.plot(steps, [p["unsafe_pct"] for p in points], marker="o", color="C3")
    b.set_xlabel("timesteps")
    b.set_ylabel("unsafe episodes (%)")
    fig.suptitle(f"{algo.upper()} on {env_id} ({len(EVAL_SEEDS)} fixed evaluation episodes)")
    fig.tight_layout()
    save_figure(fig, path)
