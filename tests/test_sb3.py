"""Stable-baselines3 baselines: training end to end, saving with normalisation, shipped models."""

import gymnasium as gym
import numpy as np
import pytest

from agents import load_agent
from agents.sb3_policy import load_sb3_agent
from merge_env.config import default_config
from train.sb3_training import evaluate_fixed, train_sb3


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_training_smoke_save_and_reload_give_the_same_actions(algo, tmp_path):
    summary = train_sb3(algo, 600, 2, 0, tmp_path, progress=False, eval_every=300)
    assert (tmp_path / "policy.safetensors").exists() and (tmp_path / "policy.json").exists()
    assert (tmp_path / "curve.png").stat().st_size > 5_000 and len(summary["curve"]) >= 2
    agent = load_sb3_agent(tmp_path, default_config())
    env = gym.make("MergeRamp-v0")
    obs = np.stack([env.reset(seed=s)[0] for s in range(8)])
    first, _ = agent.predict(obs)
    again, _ = load_sb3_agent(tmp_path, default_config()).predict(obs)
    np.testing.assert_array_equal(first, again)
    assert np.all((first >= -3.0) & (first <= 2.0))
    # the saved statistics are really used: raw observations give other actions
    raw, _ = agent.policy.predict(obs, deterministic=True)
    assert not np.allclose(-3.0 + (raw.reshape(-1) + 1) * 2.5, first.reshape(-1))


@pytest.mark.parametrize("name", ["ppo", "sac"])
def test_shipped_models_load_and_act(name):
    agent = load_agent(name)
    result = evaluate_fixed(agent, seeds=range(3))
    assert np.isfinite(result["mean_return"])
