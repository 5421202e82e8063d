"""The Python API refuses what it cannot simulate, and every agent runs in SB3's vector envs."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from agents import available_agents, load_agent
from agents.base import OBSERVATION_LIMIT
from merge_env import ConfigError, MergeRampVectorEnv, make_config
from train.jobs.outputs import OutputDir, OutputError

OBS = np.array([[10.0, 12.0, 0.0, 5.0, 9.0, 0.0], [40.0, 8.0, -1.0, 60.0, 11.0, 2.0]])


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"driver": {"w1": 1.0, "w2": 1.0, "v_ref": 1e100}}, "v_ref must be in [0, 100] m/s"),
        ({"driver": {"w1": 1.0, "w2": 1.0, "w3": 1e154, "v_ref": 12.0}}, "w3 must be in [1e-12, 1e+12]"),
        ({"conflict_point": 1e300}, "conflict_point must be a finite number in (0.0, 10000.0]"),
        ({"cav_speed": (0.0, 1e308)}, "cav_speed[1] must be a finite number in [0.0, 100.0]"),
        ({"driver_distribution": {"w3": 1e200}}, "driver_distribution.w3"),
        ({"hdv_accel": (-1e200, 3.0)}, "hdv_accel[0]"),
    ],
)
def test_values_the_simulation_cannot_represent_are_a_config_error(overrides, field):
    with pytest.raises(ConfigError) as err:
        make_config(**overrides)
    assert field in str(err.value)


def test_the_vector_env_refuses_malformed_reset_options():
    venv = MergeRampVectorEnv(3, autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(seed=0)
    for mask in (np.ones(4, bool), np.array(["yes", "no", "no"]), np.ones(3, int)):
        with pytest.raises(ValueError, match="reset_mask"):
            venv.reset(options={"reset_mask": mask})
    with pytest.raises(ValueError, match=r"options\['state'\] must be numbers of shape \(4,\) or \(3, 4\)"):
        venv.reset(options={"state": np.zeros((5, 4))})
    with pytest.raises(ValueError, match=r"options\['driver'\]\['v_ref'\]"):
        venv.reset(options={"driver": {"w1": 1.0, "w2": 1.0, "v_ref": np.full(4, 12.0)}})
    obs, info = venv.reset(options={"reset_mask": np.zeros(3, bool)})  # resets nothing, is no error
    assert obs.shape == (3, 6) and set(info["driver"]) == {"w1", "w2", "w3", "v_ref"}


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda: make_config(max_episode_steps=True), "max_episode_steps must be an integer"),
        (lambda: gym.make("MergeRamp-v0").reset(seed=True), "seed must be None or an integer >= 0, got True"),
        (lambda: MergeRampVectorEnv(num_envs=True), "num_envs must be an integer >= 1, got True"),
        (lambda: MergeRampVectorEnv(3).reset(seed=[0, True, 2]), r"seed\[1\] must be None or an integer"),
        (lambda: make_config(driver={"w1": True, "w2": 1.0, "v_ref": 12.0}), "driver w1 must be a number, got True"),
        (
            lambda: gym.make("MergeRamp-v0").reset(options={"driver": {"w1": 1.0, "w2": False, "v_ref": 12.0}}),
            "driver w2 must be a number, got False",
        ),
    ],
)
def test_booleans_are_not_numbers(make, expected):
    with pytest.raises(ValueError, match=expected):
        make()


@pytest.mark.parametrize("dtype", [complex, object, bool, str])
def test_actions_of_non_real_dtypes_are_refused(dtype):
    venv = MergeRampVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="actions must be real numbers"):
        venv.step(np.zeros((2, 1)).astype(dtype))
    env = gym.make("MergeRamp-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must be a real number"):
        env.step(np.zeros(1).astype(dtype))


def _agent(name, env=None):
    if env is None:
        env = MergeRampVectorEnv(2)
        env.reset(seed=0)
    return load_agent(name, env=env)


@pytest.mark.parametrize("name", available_agents())
def test_every_agent_refuses_non_finite_observations_and_a_wrong_episode_start(name):
    agent = _agent(name)
    bad = OBS.copy()
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match=r"observation must be finite; rows \[1\]"):
        agent.predict(bad, episode_start=np.ones(2, bool))
    with pytest.raises(ValueError, match="episode_start must have one entry per observation"):
        agent.predict(OBS, episode_start=np.ones(3, bool))
    actions, _ = agent.predict(OBS, episode_start=np.ones(2, bool))
    assert actions.shape == (2, 1) and np.all(np.isfinite(actions))


def test_a_nan_does_not_poison_the_ais_agents_memory():
    agent = _agent("impc-ais-safe")
    agent.predict(OBS, episode_start=np.ones(2, bool))
    with pytest.raises(ValueError):
        agent.predict(np.full((2, 6), np.nan), episode_start=np.zeros(2, bool))
    actions, _ = agent.predict(OBS, episode_start=np.zeros(2, bool))
    assert np.all(np.isfinite(actions)) and agent.fallbacks == 0
    assert np.all(np.isfinite(agent.predictor.state))


@pytest.mark.slow
@pytest.mark.parametrize("name", available_agents())
def test_evaluate_policy_runs_every_agent_on_sb3_vec_envs(name):
    venv = make_vec_env("merge_env:MergeRamp-v0", n_envs=2, seed=3)
    mean, _ = evaluate_policy(load_agent(name, env=venv), venv, n_eval_episodes=2)
    assert np.isfinite(mean)
    dummy = DummyVecEnv([lambda: Monitor(gym.make("MergeRamp-v0"))])
    assert np.isfinite(evaluate_policy(load_agent(name, env=dummy), dummy, n_eval_episodes=1)[0])


@pytest.mark.slow
def test_the_oracle_reads_subprocess_workers():
    venv = make_vec_env("merge_env:MergeRamp-v0", n_envs=2, seed=5, vec_env_cls=SubprocVecEnv)
    try:
        agent = load_agent("mpc-oracle", env=venv)
        mean, _ = evaluate_policy(agent, venv, n_eval_episodes=2)
        assert np.isfinite(mean) and agent.fallbacks == 0
    finally:
        venv.close()


def test_an_unwritable_output_directory_is_refused(tmp_path, monkeypatch):
    import train.jobs.outputs as outputs

    monkeypatch.setattr(outputs.os, "access", lambda path, mode: False)
    with pytest.raises(OutputError, match="is not writable"):
        OutputDir(tmp_path, "benchmark")


# -- property-based: random valid and invalid inputs ---------------------------------------------
any_float = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hnp.arrays(np.float64, st.tuples(st.just(4), st.just(1)), elements=st.floats(-50, 50)), st.integers(0, 2**31))
def test_vector_env_steps_stay_finite_on_any_finite_action(actions, seed):
    venv = MergeRampVectorEnv(4)
    venv.reset(seed=seed)
    for _ in range(5):
        obs, reward, *_ = venv.step(actions)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))


@settings(max_examples=40, deadline=None)
@given(hnp.arrays(np.float64, st.tuples(st.integers(1, 5), st.just(1)), elements=any_float))
def test_vector_env_steps_or_refuses_on_any_action(actions):
    venv = MergeRampVectorEnv(len(actions))
    venv.reset(seed=0)
    if np.all(np.isfinite(actions)):
        obs, *_ = venv.step(actions)
        assert np.all(np.isfinite(obs))
    else:
        with pytest.raises(ValueError, match="actions must be finite"):
            venv.step(actions)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.sampled_from(available_agents()),
    hnp.arrays(np.float64, st.tuples(st.integers(1, 4), st.just(6)), elements=any_float | st.floats(-2e6, 2e6)),
)
def test_every_agent_acts_within_bounds_or_refuses(name, observations):
    env = MergeRampVectorEnv(len(observations))  # the oracle reads it; the others plan with its config
    env.reset(seed=0)
    agent = load_agent(name, env=env)
    if not np.all(np.isfinite(observations)):
        with pytest.raises(ValueError, match="observation must be finite"):
            agent.predict(observations)
    elif np.any(np.abs(observations) > OBSERVATION_LIMIT):
        with pytest.raises(ValueError, match="observation entries must be within"):
            agent.predict(observations)
    else:
        actions, _ = agent.predict(observations)
        assert actions.shape == (len(observations), 1)
        assert np.all((actions >= -3.0) & (actions <= 2.0))
