"""The batched vector env against N single envs, step by step, across autoresets."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from merge_env import MergeRampVectorEnv

METRICS = ("min_conflict_distance", "unsafe", "collision", "travel_time", "energy", "jerk_rms", "pet", "order")


def random_actions(steps, n, seed=0):
    # Includes actions outside the box, to exercise the clipping path.
    return np.random.default_rng(seed).uniform(-4.0, 3.0, (steps, n, 1)).astype(np.float32)


def assert_same(a, b):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def same_metric(a, b):
    return (a == b) or (isinstance(a, float) and np.isnan(a) and np.isnan(b))


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_single_envs(mode):
    n, steps, seed = 6, 160, 11
    venv = gym.make_vec("MergeRamp-v0", num_envs=n, autoreset_mode=mode)
    assert isinstance(venv.unwrapped, MergeRampVectorEnv)
    envs = [gym.make("MergeRamp-v0") for _ in range(n)]
    vobs, _ = venv.reset(seed=seed)
    sobs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    assert_same(vobs, sobs)
    pending_reset = [False] * n
    finished = 0
    for actions in random_actions(steps, n):
        vobs, vrew, vterm, vtrunc, vinfo = venv.step(actions)
        for i, env in enumerate(envs):
            if pending_reset[i]:  # NEXT_STEP: this step only resets sub-env i
                obs, _ = env.reset()
                assert_same(vobs[i], obs)
                assert vrew[i] == 0.0 and not vterm[i] and not vtrunc[i]
                pending_reset[i] = False
                continue
            obs, rew, term, trunc, info = env.step(actions[i])
            assert vrew[i] == rew and vterm[i] == term and vtrunc[i] == trunc
            assert vinfo["action_clipped"][i] == info["action_clipped"]
            if term or trunc:
                finished += 1
                assert vinfo["_min_conflict_distance"][i]
                for name in METRICS:
                    assert same_metric(vinfo[name][i].item() if name != "order" else vinfo[name][i], info[name]), name
                if mode is AutoresetMode.SAME_STEP:
                    assert_same(vinfo["final_obs"][i], obs)
                    obs, _ = env.reset()
                else:
                    pending_reset[i] = True
            assert_same(vobs[i], obs)
    assert finished >= n  # every sub-env went through at least one autoreset


def test_reset_options_broadcast_and_per_env():
    venv = MergeRampVectorEnv(3)
    obs, info = venv.reset(seed=0, options={"state": (1.0, 10.0, 2.0, 9.0), "driver": {"w1": 1, "w2": 2, "v_ref": 12}})
    assert_same(obs[:, [0, 1, 3, 4]], np.tile([1.0, 10.0, 2.0, 9.0], (3, 1)).astype(np.float32))
    assert_same(info["driver"]["w2"], [2.0, 2.0, 2.0])
    states = np.array([[0, 8, 0, 5], [1, 9, 1, 6], [2, 10, 2, 7]], float)
    obs, _ = venv.reset(seed=0, options={"state": states, "driver": {"w1": [1, 2, 3], "w2": 1, "v_ref": 12}})
    assert_same(obs[:, 1], [8, 9, 10])


def test_reset_mask_resets_only_those_envs():
    venv = MergeRampVectorEnv(3, autoreset_mode=AutoresetMode.DISABLED)
    _obs0, _ = venv.reset(seed=0)
    obs1, *_ = venv.step(np.zeros((3, 1)))
    obs2, _ = venv.reset(options={"reset_mask": np.array([True, False, False])})
    assert not np.array_equal(obs2[0], obs1[0]) and np.array_equal(obs2[1:], obs1[1:])


def test_disabled_autoreset_refuses_to_step_finished_envs():
    venv = MergeRampVectorEnv(2, autoreset_mode="Disabled")
    venv.reset(seed=0, options={"state": (66.0, 10.0, 66.0, 10.0), "driver": {"w1": 1, "w2": 100, "v_ref": 10}})
    _, _, terminated, _, _ = venv.step(np.zeros((2, 1)))
    assert terminated.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(np.zeros((2, 1)))


def test_vector_bad_actions_raise():
    venv = MergeRampVectorEnv(4)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 1)))
    with pytest.raises(ValueError, match=r"sub-envs \[2\]"):
        venv.step(np.array([[0.0], [0.0], [np.nan], [0.0]]))
    with pytest.raises(ValueError, match="num_envs"):
        MergeRampVectorEnv(0)


@pytest.mark.parametrize("driver", ["irl", "idm", "replay-reactive"])
def test_compiled_vector_env_equals_its_numpy_reference(driver):
    envs = [MergeRampVectorEnv(64, driver=driver, compiled=c) for c in (True, False)]
    outs = [env.reset(seed=11) for env in envs]
    rng = np.random.default_rng(0)
    for _ in range(120):  # past the episodes' ends: autoresets included
        action = rng.uniform(-3.5, 2.5, (64, 1))  # some outside the box, clipped
        outs = [env.step(action) for env in envs]
        (obs, reward, term, trunc, info), (obs_ref, reward_ref, term_ref, trunc_ref, info_ref) = outs
        for mine, ref in ((obs, obs_ref), (reward, reward_ref), (term, term_ref), (trunc, trunc_ref)):
            np.testing.assert_array_equal(mine, ref)
        assert info.keys() == info_ref.keys()
        for key in info:
            if isinstance(info[key], np.ndarray):
                np.testing.assert_array_equal(info[key], info_ref[key], err_msg=key)
    stats = [np.stack(env._stats) for env in envs]
    np.testing.assert_array_equal(stats[0], stats[1])


@pytest.mark.parametrize("compiled", [True, False])
def test_returned_arrays_are_not_changed_by_later_steps(compiled):
    # The compiled step writes the env's state and statistics in place: nothing it hands out
    # may alias them.
    venv = MergeRampVectorEnv(8, compiled=compiled, autoreset_mode=AutoresetMode.SAME_STEP)
    obs, info = venv.reset(seed=3)
    kept = [(obs, obs.copy()), (info["state"], info["state"].copy())]
    for actions in random_actions(80, 8, seed=4):
        obs, _, _, _, info = venv.step(actions)
        kept += [(obs, obs.copy()), (info["state"], info["state"].copy()), (venv.state, venv.state.copy())]
        if "final_obs" in info:
            kept.append((info["final_obs"], info["final_obs"].copy()))
    for returned, snapshot in kept:
        assert_same(returned, snapshot)
