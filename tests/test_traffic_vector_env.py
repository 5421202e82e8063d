"""MergeRampTrafficVectorEnv against its reference, the single MergeRampTrafficEnv, bit for bit."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import merge_env
from merge_env.traffic.env import MergeRampTrafficEnv
from merge_env.traffic.vector_env import MergeRampTrafficVectorEnv

gym.register_envs(merge_env)

BUSY = dict(q_main=1800.0, q_ramp=1200.0, penetration=0.25)
METRICS = ("min_conflict_distance", "travel_time", "collision", "unsafe", "cav_responsible", "energy")


def _same(a, b) -> bool:
    return bool(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True))


def _compare(n: int, steps: int, seed: int, **config) -> int:
    """Step a vector env of ``n`` and ``n`` single envs seeded ``seed + i`` with the same random
    actions (NEXT_STEP autoreset); every output must be equal. How many episodes ended."""
    venv = MergeRampTrafficVectorEnv(n, **config)
    envs = [MergeRampTrafficEnv(**config) for _ in range(n)]
    obs, info = venv.reset(seed=seed)
    for i, env in enumerate(envs):
        single_obs, single_info = env.reset(seed=seed + i)
        assert _same(obs[i], single_obs) and _same(info["state"][i], single_info["state"])
    rng = np.random.default_rng(seed)
    ending, ended = np.zeros(n, bool), 0
    for _ in range(steps):
        actions = rng.uniform(-4.0, 3.0, n).astype(np.float32)
        obs, reward, terminated, truncated, info = venv.step(actions)
        for i, env in enumerate(envs):
            if ending[i]:  # NEXT_STEP: this step reset the sub-env
                single_obs, single_info = env.reset()
                assert _same(obs[i], single_obs) and reward[i] == 0.0 and not (terminated[i] or truncated[i])
                assert _same(info["state"][i], single_info["state"]) and info["vehicles"][i] == 2
                ending[i] = False
                continue
            single_obs, r, te, tr, single_info = env.step(actions[i : i + 1])
            assert _same(obs[i], single_obs) and reward[i] == r and (terminated[i], truncated[i]) == (te, tr)
            assert _same(info["state"][i], single_info["state"]) and info["vehicles"][i] == single_info["vehicles"]
            assert {k: v[i] for k, v in info["reward_terms"].items()} == single_info["reward_terms"]
            if te or tr:
                ending[i], ended = True, ended + 1
                assert all(_same(info[k][i], single_info[k]) for k in METRICS)
                assert all(_same(info["traffic"][k][i], v) for k, v in single_info["traffic"].items())
    return ended


def test_sub_envs_are_single_envs_bit_for_bit_across_resets():
    assert _compare(5, 300, seed=3, **BUSY) >= 10


def test_full_roads_and_no_gap_between_vehicles_let_vehicles_in_as_the_single_env():
    # every slot taken (the arrivals wait), one slot left for two arrivals (the single env draws
    # again for the one left out), and vehicles of no length, which may arrive together
    assert _compare(3, 150, seed=7, max_vehicles=4, **BUSY) >= 3
    assert _compare(3, 150, seed=1, max_vehicles=3, **BUSY) >= 3
    assert _compare(3, 150, seed=8, follow={"vehicle_length": 0.0, "min_gap": 0.0}, **BUSY) >= 3


def test_make_vec_builds_it_with_the_registered_time_limit():
    venv = gym.make_vec("MergeRampTraffic-v0", num_envs=3, q_ramp=900.0)
    assert isinstance(venv, MergeRampTrafficVectorEnv) and venv.max_episode_steps == 200
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (3, 42) and obs.dtype == np.float32 and venv.observation_space.contains(obs)
    short = MergeRampTrafficVectorEnv(2, max_episode_steps=5)
    short.reset(seed=0)
    for _ in range(4):
        assert not short.step(np.zeros(2))[3].any()
    assert short.step(np.zeros(2))[3].all()


def test_same_step_and_disabled_autoreset():
    venv = MergeRampTrafficVectorEnv(2, autoreset_mode="SameStep", max_episode_steps=3)
    single = MergeRampTrafficEnv()
    venv.reset(seed=4)
    single.reset(seed=4)
    for _ in range(3):
        obs, _, _, truncated, info = venv.step(np.ones(2))
        last, *_ = single.step(np.ones(1, np.float32))
    assert truncated.all() and _same(info["final_obs"][0], last) and info["_final_obs"].all()
    assert _same(obs[0], single.reset()[0])  # reset in the same step, from the sub-env's generator
    disabled = MergeRampTrafficVectorEnv(2, autoreset_mode="Disabled", max_episode_steps=1)
    disabled.reset(seed=0)
    disabled.step(np.zeros(2))
    with pytest.raises(RuntimeError, match="have ended"):
        disabled.step(np.zeros(2))
    disabled.reset(options={"reset_mask": np.array([True, True])})
    disabled.step(np.zeros(2))


@pytest.mark.parametrize(
    "actions, message",
    [(np.full(2, np.nan), "finite"), (np.zeros(3), "shape"), (np.array(["a", "b"]), "real numbers")],
)
def test_bad_actions_are_refused_with_what_is_wrong(actions, message):
    venv = MergeRampTrafficVectorEnv(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        venv.step(actions)


def test_bad_arguments_are_refused():
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="num_envs"):
            MergeRampTrafficVectorEnv(bad)
    with pytest.raises(ValueError, match="max_episode_steps"):
        MergeRampTrafficVectorEnv(2, max_episode_steps=0)
    with pytest.raises(ValueError, match="reset_mask"):
        MergeRampTrafficVectorEnv(2).reset(options={"reset_mask": np.ones(3, bool)})
    with pytest.raises(RuntimeError, match="reset"):
        MergeRampTrafficVectorEnv(2).step(np.zeros(2))
