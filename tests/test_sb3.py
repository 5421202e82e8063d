"""Stable-baselines3 baselines: training end to end, saving with normalisation, shipped models."""

import gymnasium as gym
import numpy as np
import pytest

from agents import load_agent
from agents.sb3_policy import load_sb3_agent
from agents.shipped import sb3_policy_dir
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


def test_a_policy_trained_in_traffic_acts_there_and_nowhere_else(tmp_path):
    from agents.sb3_policy import PolicyFileError
    from agents.traffic import load_traffic_agent
    from merge_env.traffic import MergeRampTrafficEnv

    summary = train_sb3("ppo", 600, 2, 0, tmp_path, progress=False, eval_every=300, env_id="MergeRampTraffic-v0")
    assert summary["env"] == "MergeRampTraffic-v0" and len(summary["curve"]) >= 2
    env = MergeRampTrafficEnv()
    agent = load_traffic_agent("ppo-traffic", env=env, path=tmp_path)
    obs, _ = env.reset(seed=1)
    action, _ = agent.predict(obs)
    assert action.shape == (1,) and -3.0 <= action[0] <= 2.0
    trained_in_traffic = r"a policy of 42 observations \(trained in MergeRampTraffic-v0\), given 6"
    with pytest.raises(PolicyFileError, match=trained_in_traffic):
        load_sb3_agent(tmp_path, default_config())
    with pytest.raises(ValueError, match="observation must have shape \\(42,\\)"):
        agent.predict(np.zeros(6))
    with pytest.raises(ValueError, match="ppo-traffic drives MergeRampTraffic-v0's ego"):
        load_agent("ppo-traffic", env=gym.make("MergeRamp-v0"))
    with pytest.raises(PolicyFileError, match="a policy of 6 observations"):  # the pair's PPO
        load_traffic_agent("ppo-traffic", env=env, path=sb3_policy_dir("ppo"))
