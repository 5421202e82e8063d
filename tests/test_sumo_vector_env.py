"""The SUMO vector env: N pairs in one SUMO simulation, each sub-env a single env's twin."""

import gymnasium as gym
import numpy as np
import pytest

import merge_env  # noqa: F401  (registers the envs)

pytest.importorskip("libsumo")

from merge_env.sumo.drivers import SumoDriverDistribution
from merge_env.sumo.env import MergeRampSumoEnv
from merge_env.sumo.vector_env import MergeRampSumoVectorEnv

# Imperfect drivers of every model, so that the lanes' random numbers matter.
NOISY = SumoDriverDistribution(sigma=(0.3, 0.9))


def _policy(obs):
    return np.clip(0.3 * (8.0 - obs[..., 1]), -3.0, 2.0)


def _round(vec, seed):
    """One round of the vector env: observations (T, N, 6) and each sub-env's episode length."""
    obs, _ = vec.reset(seed=seed)
    rows, lengths = [obs], np.zeros(vec.num_envs, int)
    for t in range(1, vec.config.max_episode_steps + 1):
        obs, reward, terminated, truncated, _ = vec.step(_policy(obs))
        rows.append(obs)
        assert np.all(reward[lengths > 0] == 0) and not np.any((terminated | truncated) & (lengths > 0))
        lengths[(terminated | truncated) & (lengths == 0)] = t
        if lengths.all():
            return np.array(rows), lengths
    raise AssertionError("a round outlasted max_episode_steps")


def _single(env, seed):
    obs, _ = env.reset(seed=seed)
    rows = [obs]
    while True:
        obs, _, terminated, truncated, _ = env.step(_policy(obs)[None])
        rows.append(obs)
        if terminated or truncated:
            return np.array(rows)


def test_sub_env_i_drives_as_a_single_env_seeded_s_plus_i_and_goes_on_as_it():
    n, seed = 6, 40
    vec = MergeRampSumoVectorEnv(n, drivers=NOISY)
    first, first_len = _round(vec, seed)
    second, second_len = _round(vec, None)  # unseeded: every sub-env goes on from its last episode
    env = MergeRampSumoEnv(drivers=NOISY)
    for i in range(n):
        a, b = _single(env, seed + i), _single(env, None)
        assert len(a) == first_len[i] + 1 and np.array_equal(first[: len(a), i], a)
        assert len(b) == second_len[i] + 1 and np.array_equal(second[: len(b), i], b)


def test_make_vec_and_what_it_refuses():
    vec = gym.make_vec("MergeRampSumo-v0", num_envs=3, vectorization_mode="vector_entry_point")
    obs, info = vec.reset(seed=[5, 6, 7])
    assert obs.shape == (3, 6) and info["driver"]["model"].shape == (3,)
    with pytest.raises(ValueError, match="consecutive"):
        vec.reset(seed=[5, 7, 9])
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.array([True, False, True])})
    with pytest.raises(ValueError, match="autoreset_mode must be DISABLED"):
        MergeRampSumoVectorEnv(2, autoreset_mode="NextStep")
    with pytest.raises(ValueError, match="one driver or a list of 3"):
        vec.reset(options={"driver": [{"model": "IDM"}] * 2})
    with pytest.raises(ValueError, match=r"options\['state'\]"):
        vec.reset(options={"state": np.zeros((2, 4))})


def test_rounds_give_each_seed_the_episode_of_a_single_env():
    from agents import load_agent
    from merge_env.config import default_config
    from train.rollouts import run_rounds, run_sequential

    def make(env):
        return load_agent("idm", env=env)

    seeds = [3, 4, 5, 6, 7, 9]  # two full rounds of 3 would need consecutive seeds: 3-5, 6-7, 9
    rounds = run_rounds(make, seeds, default_config(), "MergeRampSumo-v0", n_envs=3, progress=False)
    single = run_sequential(make, seeds, default_config(), progress=False, env_id="MergeRampSumo-v0")
    assert repr(rounds) == repr(single)  # (NaN travel times are equal this way)


def test_falsify_searches_the_sumo_drivers_and_its_worst_episode_replays(tmp_path):
    from agents import load_agent
    from evaluate.falsify import falsify
    from train.rollouts import run_episode

    first = falsify("idm", budget=16, seed=2, out=tmp_path / "a", population=8, progress=False, env="MergeRampSumo-v0")
    again = falsify("idm", budget=16, seed=2, out=tmp_path / "b", population=8, progress=False, env="MergeRampSumo-v0")
    assert first["worst"] == again["worst"] and first["dimensions"][4:6] == ["model", "timegap_minor"]
    worst = first["worst"][0]
    env = gym.make("MergeRampSumo-v0")
    record = run_episode(env, load_agent("idm", env=env), seed=worst["seed"], options=worst["options"])
    assert record.metrics["min_conflict_distance"] == worst["metrics"]["min_conflict_distance"]
    with pytest.raises(ValueError, match="read the IRL driver"):
        falsify("mpc-oracle", budget=8, out=tmp_path / "c", population=8, env="MergeRampSumo-v0")
