"""Training stable-baselines3 PPO and SAC on MergeRamp-v0, and loading them as merge-ramp agents.

The env is wrapped in ``RescaleAction`` to [-1, 1] and a ``Monitor``; observations are
normalised by ``VecNormalize`` (positions reach 100 m while accelerations stay within a few
m/s^2), whose statistics are saved beside the model and restored by :class:`SB3Agent`.  Vector
envs are ``DummyVecEnv``: one MergeRamp-v0 step costs microseconds, less than a message to a
subprocess, so subprocess workers do not pay here.

The training reward is the env's (DESIGN.md section 2.3) with heavier safety terms,
:data:`TRAINING_REWARD`: with the default collision penalty (-100) a collision ends an episode for
less than the speed costs of driving it through safely (measured on the 50 evaluation episodes: a
PPO policy that collides in 28 % of them scores -33, ``mpc-cv`` with no collision -139), so a
return-maximising agent learns to crash.

Hyperparameters (non-default ones, and why):

- both: ``gamma = 0.99`` spans the 50-step episode; networks 64x64 (the observation has 6 numbers).
- PPO: ``n_steps = 256`` per env with 8 envs (2048 a rollout, several episodes each), ``batch_size
  = 256``, ``ent_coef = 0.0`` (a Gaussian policy explores enough here), ``VecNormalize`` rewards
  too, since the collision penalty (-100) dwarfs the per-step costs.
- SAC: ``learning_starts = 2000`` (a few dozen episodes of random play first), ``buffer_size =
  200000``, ``batch_size = 256``, ``train_freq = 1``; rewards unnormalised (SAC's entropy tuning
  adapts to their scale).
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from agents.base import Agent, config_of

ALGOS = ("ppo", "sac")
HYPERPARAMETERS: dict[str, dict[str, Any]] = {
    "ppo": dict(n_steps=256, batch_size=256, gamma=0.99, gae_lambda=0.95, ent_coef=0.0, learning_rate=3e-4,
                policy_kwargs=dict(net_arch=[64, 64])),
    "sac": dict(learning_starts=2000, buffer_size=200_000, batch_size=256, gamma=0.99, tau=0.005, train_freq=1,
                learning_rate=3e-4, policy_kwargs=dict(net_arch=[64, 64])),
}
TRAINING_REWARD = {"collision_penalty": 2000.0, "unsafe_penalty": 20.0}
EVAL_SEEDS = range(900_000, 900_050)  # fixed evaluation episodes, apart from training and benchmark seeds


def _single_env() -> gym.Env:
    from gymnasium.wrappers import RescaleAction
    from stable_baselines3.common.monitor import Monitor

    import merge_env  # noqa: F401

    env = gym.make("MergeRamp-v0", reward=TRAINING_REWARD)
    unit = np.ones(1, np.float32)
    return Monitor(RescaleAction(env, -unit, unit), info_keywords=("unsafe", "collision"))


def make_training_env(n_envs: int, seed: int, norm_reward: bool):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    venv = DummyVecEnv([_single_env for _ in range(n_envs)])
    venv.seed(seed)
    return VecNormalize(venv, norm_obs=True, norm_reward=norm_reward, gamma=0.99)


def train_sb3(algo: str, timesteps: int, n_envs: int, seed: int, out: str | Path, progress: bool = True,
              tensorboard: bool = False, eval_every: int = 20_000) -> dict[str, Any]:
    """Train ``algo`` for ``timesteps`` env steps; writes ``model.zip``, ``vecnormalize.pkl``,
    ``curve.json``, ``curve.png`` and checkpoints under ``out``; returns the summary."""
    from stable_baselines3 import PPO, SAC

    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    venv = make_training_env(n_envs, seed, norm_reward=(algo == "ppo"))
    cls = PPO if algo == "ppo" else SAC
    model = cls("MlpPolicy", venv, seed=seed, verbose=0, tensorboard_log=str(out / "tb") if tensorboard else None,
                **HYPERPARAMETERS[algo])
    curve = _CurveCallback(venv, eval_every, out, progress, timesteps)
    start = time.perf_counter()
    model.learn(total_timesteps=timesteps, callback=curve)
    seconds = time.perf_counter() - start
    model.save(out / "model.zip")
    venv.save(str(out / "vecnormalize.pkl"))
    summary = {"algo": algo, "timesteps": timesteps, "n_envs": n_envs, "seed": seed, "train_seconds": seconds,
               "hyperparameters": {k: v for k, v in HYPERPARAMETERS[algo].items() if k != "policy_kwargs"},
               "curve": curve.points}
    from evaluate.io import write_json

    write_json(out / "curve.json", summary)
    _curve_figure(curve.points, out / "curve.png", algo)
    return summary


class _CurveCallback(BaseCallback):
    """Every ``every`` steps: evaluate the current policy on the fixed episodes (mean return,
    unsafe %), save a checkpoint, and advance the progress bar."""

    def __init__(self, venv, every: int, out: Path, progress: bool, total: int):
        super().__init__()
        from tqdm import tqdm

        self.venv, self.every, self.out = venv, every, out
        self.points: list[dict[str, float]] = []
        self._next = every
        self._bar = tqdm(total=total, disable=not progress, desc="train-sb3")

    def _on_step(self) -> bool:
        self._bar.n = self.num_timesteps
        self._bar.refresh()
        if self.num_timesteps >= self._next:
            self._next += self.every
            agent = SB3Agent(self.model, self.venv, config_of(None, None))
            self.points.append({"timesteps": self.num_timesteps, **evaluate_fixed(agent)})
            self._bar.set_postfix(ret=f"{self.points[-1]['mean_return']:.1f}", unsafe=f"{self.points[-1]['unsafe_pct']:.0f}%")
            self.model.save(self.out / f"checkpoint-{self.num_timesteps}.zip")
        return True

    def _on_training_end(self) -> None:
        self._bar.close()


def evaluate_fixed(agent: Agent, seeds=EVAL_SEEDS) -> dict[str, float]:
    """Mean return (training reward) and unsafe % of ``agent`` on the fixed evaluation episodes."""
    from evaluate.simulate import run_episode

    env = gym.make("MergeRamp-v0", reward=TRAINING_REWARD)
    records = [run_episode(env, agent, seed=s) for s in seeds]
    return {"mean_return": float(np.mean([r.rewards.sum() for r in records])),
            "unsafe_pct": 100.0 * float(np.mean([r.metrics["unsafe"] for r in records]))}


def _curve_figure(points, path: Path, algo: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from evaluate.plots import save_figure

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
    fig.suptitle(f"{algo.upper()} on MergeRamp-v0 ({len(EVAL_SEEDS)} fixed evaluation episodes)")
    fig.tight_layout()
    save_figure(fig, path)


class SB3Agent(Agent):
    """A trained SB3 policy behind merge-ramp's agent protocol: normalises observations with the
    saved ``VecNormalize`` statistics and maps actions from [-1, 1] back to m/s^2."""

    def __init__(self, model, vecnormalize, config):
        super().__init__(config)
        self.model, self.vecnormalize = model, vecnormalize

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        obs = self.vecnormalize.normalize_obs(observations.astype(np.float32))
        scaled, _ = self.model.predict(obs, deterministic=True)
        lo, hi = self.config.cav_accel
        return lo + (np.asarray(scaled, float).reshape(-1) + 1.0) * 0.5 * (hi - lo)


def load_sb3_agent(directory: str | Path, config=None) -> SB3Agent:
    """The agent saved by :func:`train_sb3` in ``directory`` (``model.zip``, ``vecnormalize.pkl``)."""
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    directory = Path(directory)
    algo = json.loads((directory / "curve.json").read_text())["algo"] if (directory / "curve.json").exists() else None
    cls = {"ppo": PPO, "sac": SAC}.get(algo)
    if cls is None:
        raise ValueError(f"{directory}: not a train-sb3 output (no curve.json naming ppo or sac)")
    model = cls.load(directory / "model.zip", device="cpu")
    stats = VecNormalize.load(str(directory / "vecnormalize.pkl"), DummyVecEnv([_single_env]))
    stats.training = False
    return SB3Agent(model, stats, config_of(None, config))
