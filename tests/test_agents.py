"""Baseline agents follow stable-baselines3's predict protocol."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.evaluation import evaluate_policy

from agents import available_agents, load_agent


def test_registry_names_and_errors():
    mpc = {"mpc-cv", "mpc-oracle", "mpc-irl", "mpc-bayes", "impc-ais-safe", "impc-ais-exploratory"}
    mpc |= {"impc-ais-mixed", "impc-ais-sumo"}
    others = {"constant-speed", "idm", "irl-driver", "ppo", "sac", "idm-guarded", "impc-ais-guarded", "impc-ais-robust"}
    others |= {"idm-yielding", "impc-ais-robust-paced"}
    assert set(available_agents()) == mpc | others | {f"{name}-shielded" for name in mpc}
    assert set(available_agents(include_traffic=True)) - set(available_agents()) == {
        "ppo-traffic",
        "mpc-cv-traffic",
        "mpc-cv-traffic-guarded",
        "impc-ais-traffic",
        "impc-ais-traffic-guarded",
        "mpc-bayes-traffic",
        "mpc-bayes-traffic-guarded",
    }
    with pytest.raises(ValueError, match="unknown agent"):
        load_agent("teleport")
    with pytest.raises(ValueError, match="model= is for the AIS agents"):
        load_agent("mpc-cv", model="safe")


@pytest.mark.parametrize("name", ["idm", "constant-speed"])
def test_predict_single_and_batch(name):
    env = gym.make("MergeRamp-v0")
    agent = load_agent(name, env=env)
    obs, _ = env.reset(seed=0)
    action, state = agent.predict(obs)
    assert action.shape == (1,) and env.action_space.contains(action) and state is None
    batch, _ = agent.predict(np.stack([obs, obs, obs]), episode_start=np.ones(3, bool))
    assert batch.shape == (3, 1) and np.all(batch == action)
    with pytest.raises(ValueError, match="shape"):
        agent.predict(np.zeros(5))


def test_evaluate_policy_runs_single_and_vectorised():
    from stable_baselines3.common.monitor import Monitor

    env = Monitor(gym.make("MergeRamp-v0"))
    mean, _std = evaluate_policy(load_agent("idm", env=env), env, n_eval_episodes=3)
    assert np.isfinite(mean)
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("MergeRamp-v0", n_envs=2, seed=0)
    mean, _ = evaluate_policy(load_agent("idm", config=env.unwrapped.config), venv, n_eval_episodes=4)
    assert np.isfinite(mean)


def test_idm_slows_behind_a_virtual_leader_and_is_free_otherwise():
    agent = load_agent("idm")
    leader_close = np.array([30.0, 12.0, 0.0, 35.0, 8.0, 0.0])
    no_leader = np.array([30.0, 12.0, 0.0, 20.0, 8.0, 0.0])
    a_close, _ = agent.predict(leader_close)
    a_free, _ = agent.predict(no_leader)
    assert a_close[0] == -3.0  # clipped hard braking
    assert a_free[0] > 0.0


def test_irl_driver_draws_weights_per_episode_and_accepts_given_ones():
    agent = load_agent("irl-driver", seed=0)
    obs = np.array([[10.0, 12.0, 0.0, 5.0, 9.0, 0.0]] * 3)
    agent.predict(obs, episode_start=np.ones(3, bool))
    first = agent.drivers.copy()
    assert len({tuple(c) for c in first.T}) == 3  # each episode its own style
    agent.predict(obs, episode_start=np.zeros(3, bool))
    np.testing.assert_array_equal(agent.drivers, first)
    given = np.array([[1.0], [1.0], [1e3], [12.0]])
    agent.set_drivers(given, np.array([False, True, False]))
    actions, _ = agent.predict(obs, episode_start=np.array([False, True, False]))
    np.testing.assert_array_equal(agent.drivers[:, 1], given[:, 0])
    assert np.all((actions >= -3.0) & (actions <= 2.0))


def test_mpc_irl_runs_an_episode():
    from train.rollouts import run_episode

    env = gym.make("MergeRamp-v0")
    agent = load_agent("mpc-irl", env=env)
    record = run_episode(env, agent, seed=4)
    assert np.all((record.actions >= -3.0) & (record.actions <= 2.0)) and agent.fallbacks == 0
    assert agent.predictor.posterior.x.shape == (1, 64, 3)
