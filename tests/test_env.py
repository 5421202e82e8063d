"""MergeRamp-v0: API checks, registration, determinism, replay, configuration and bad input."""

import multiprocessing as mp
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from merge_env import ConfigError, MergeRampConfig, MergeRampEnv

# The one warning both checkers give, by design: the action is the CAV's acceleration in m/s^2,
# Box(-3, 2) as the paper specifies, not a normalised [-1, 1] box (RL users add RescaleAction).
# Headless, gymnasium's checker also tries render_mode="human", which warns that no window shows.
EXPECTED = ("symmetric and normalized", "needs an interactive matplotlib backend")


def unexpected(caught):
    return [str(w.message) for w in caught if not any(e in str(w.message) for e in EXPECTED)]


def test_gymnasium_env_checker_passes():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make("MergeRamp-v0", render_mode="rgb_array").unwrapped, skip_render_check=False)
    assert unexpected(caught) == []


def test_sb3_env_checker_passes():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(gym.make("MergeRamp-v0"), warn=True)
        sb3_check_env(gym.wrappers.RescaleAction(gym.make("MergeRamp-v0"), np.float32(-1), np.float32(1)), warn=True)
    assert unexpected(caught) == []


def test_both_ids_make_the_env():
    for env_id in ("MergeRamp-v0", "merge_env:MergeRamp-v0"):
        env = gym.make(env_id)
        assert isinstance(env.unwrapped, MergeRampEnv)
        assert env.spec.max_episode_steps == 200


def _fresh(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()


def test_a_fresh_interpreter_gets_the_env_by_module_id_and_no_import_hook_runs():
    code = (
        "import gymnasium as gym; print('MergeRamp-v0' in gym.registry); "
        "e = gym.make('merge_env:MergeRamp-v0'); print(type(e.unwrapped).__name__)"
    )
    assert _fresh(code).split() == ["False", "MergeRampEnv"]


def test_importing_merge_env_registers_and_register_envs_accepts_it():
    code = (
        "import gymnasium as gym, merge_env; gym.register_envs(merge_env); "
        "print(type(gym.make('MergeRamp-v0').unwrapped).__name__, type(gym.make_vec('MergeRamp-v0', 2)).__name__)"
    )
    assert _fresh(code) == "MergeRampEnv MergeRampVectorEnv"


@pytest.mark.parametrize("method", ["spawn", "forkserver"])
def test_subproc_vec_env_workers(method):
    if method not in mp.get_all_start_methods():
        pytest.skip(f"{method} not available")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # Spawned workers import nothing of ours: the module-qualified id imports merge_env there.
    venv = make_vec_env(
        "merge_env:MergeRamp-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv, vec_env_kwargs={"start_method": method}
    )
    try:
        obs = venv.reset()
        assert obs.shape == (2, 6)
        obs, rewards, _dones, infos = venv.step(np.zeros((2, 1), np.float32))
        assert rewards.shape == (2,) and "state" in infos[0]
    finally:
        venv.close()


def trajectory(seed, options=None, steps=60):
    env = gym.make("MergeRamp-v0")
    obs, info = env.reset(seed=seed, options=options)
    out = [obs]
    rng = np.random.default_rng(123)
    for _ in range(steps):
        obs, _r, terminated, truncated, info = env.step(rng.uniform(-3, 2, 1).astype(np.float32))
        out.append(obs)
        if terminated or truncated:
            break
    return np.array(out), info


def test_same_seed_same_episode_and_different_seed_differs():
    a, ia = trajectory(7)
    b, ib = trajectory(7)
    c, _ = trajectory(8)
    np.testing.assert_array_equal(a, b)
    assert ia["driver"] == ib["driver"]
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_replay_through_options():
    _, info = trajectory(3, steps=0)
    state = info["state"][[0, 1, 3, 4]]
    replay = {"state": tuple(state), "driver": info["driver"]}
    a, _ = trajectory(3)
    b, ib = trajectory(99, options=replay)
    np.testing.assert_array_equal(a, b)
    assert ib["driver"] == info["driver"]


def test_reset_info_and_spaces():
    env = gym.make("MergeRamp-v0")
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (6,)
    assert info["state"].dtype == np.float64
    np.testing.assert_array_equal(obs, info["state"].astype(np.float32))
    assert obs[2] == 0.0 and obs[5] == 0.0
    assert set(info["driver"]) == {"w1", "w2", "w3", "v_ref"}
    assert env.action_space.low[0] == -3.0 and env.action_space.high[0] == 2.0
    z1, v1, _, z2, v2, _ = info["state"]
    assert 0 <= z1 <= 5 and 8 <= v1 <= 14 and 0 <= z2 <= 20 and 5 <= v2 <= 14


def test_time_limit_truncates_with_metrics():
    env = gym.make("MergeRamp-v0")
    env.reset(seed=0, options={"state": (0.0, 0.0, 0.0, 10.0)})
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, info = env.step(np.array([-3.0], np.float32))
        steps += 1
        assert not terminated and steps <= 200
    assert steps == 200
    assert np.isnan(info["travel_time"]) and "min_conflict_distance" in info
    short = gym.make("MergeRamp-v0", max_episode_steps=20, config={"max_episode_steps": 20})
    short.reset(seed=0, options={"state": (0.0, 0.0, 0.0, 10.0)})
    for _ in range(20):
        _, _, _, truncated, info = short.step(np.array([-3.0], np.float32))
    assert truncated and "min_conflict_distance" in info


def test_config_through_make_and_its_errors():
    env = gym.make(
        "MergeRamp-v0",
        driver="aggressive",
        r_safe=12.0,
        init_v1=(10.0, 11.0),
        driver_distribution={"v_ref": (11.0, 12.0)},
    )
    cfg = env.unwrapped.config
    assert cfg.r_safe == 12.0 and cfg.init_v1 == (10.0, 11.0) and cfg.driver_distribution.v_ref == (11.0, 12.0)
    _, info = env.reset(seed=0)
    assert info["driver"]["v_ref"] == 16.0
    with pytest.raises(ConfigError, match=r"r_safe must be a finite number in \[5.0"):
        gym.make("MergeRamp-v0", r_safe=3.0)
    with pytest.raises(ConfigError, match="init_v1"):
        gym.make("MergeRamp-v0", init_v1=(8.0, 20.0))
    with pytest.raises(ConfigError, match="unknown MergeRampConfig field"):
        gym.make("MergeRamp-v0", r_safty=3.0)
    with pytest.raises(ConfigError, match="driver must be"):
        gym.make("MergeRamp-v0", driver="reckless")
    with pytest.raises(ConfigError, match="dt"):
        MergeRampConfig(dt=-0.1)
    with pytest.raises(ConfigError, match=r"driver_distribution\.log10_w1"):
        MergeRampConfig(driver_distribution={"log10_w1": (2.0, -2.0)})


@pytest.mark.parametrize("bad", [np.array([np.nan], np.float32), np.array([np.inf], np.float32)])
def test_non_finite_action_raises(bad):
    env = gym.make("MergeRamp-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(bad)


@pytest.mark.parametrize("bad", [np.zeros(2), np.zeros((1, 1)), [1.0, 2.0]])
def test_wrong_shape_action_raises(bad):
    env = MergeRampEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(bad)


def test_out_of_box_action_is_clipped_and_reported():
    env = MergeRampEnv()
    env.reset(seed=0, options={"state": (0.0, 10.0, 0.0, 10.0)})
    _, _, _, _, info = env.step(np.array([5.0], np.float32))
    assert info["action_clipped"] and info["state"][2] == 2.0
    _, _, _, _, info = env.step(np.array([1.0], np.float32))
    assert not info["action_clipped"]


def test_bad_reset_options_raise():
    env = MergeRampEnv()
    with pytest.raises(ValueError, match="shape"):
        env.reset(options={"state": (1.0, 2.0)})
    with pytest.raises(ValueError, match="v1"):
        env.reset(options={"state": (0.0, 20.0, 0.0, 5.0)})
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(options={"sate": (0.0, 10.0, 0.0, 5.0)})
    with pytest.raises(ValueError, match="w2"):
        env.reset(options={"driver": {"w1": 1.0, "w2": 0.0, "v_ref": 12.0}})


def test_step_outside_an_episode_raises():
    env = MergeRampEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))


def test_rgb_array_render_is_a_frame():
    env = gym.make("MergeRamp-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # not a blank canvas
    env.close()


def test_human_render_works_headless():
    env = gym.make("MergeRamp-v0", render_mode="human")
    with pytest.warns(UserWarning, match="interactive"):
        env.reset(seed=0)
    env.step(np.zeros(1, np.float32))
    env.close()


@pytest.mark.parametrize("driver", ["irl", "idm", "replay-reactive"])
def test_compiled_env_equals_its_python_reference(driver):
    envs = [gym.make("MergeRamp-v0", driver=driver, compiled=c) for c in (True, False)]
    rng = np.random.default_rng(4)
    for seed in range(6):
        outs = [env.reset(seed=seed) for env in envs]
        np.testing.assert_array_equal(outs[0][0], outs[1][0])
        done = False
        while not done:
            action = rng.uniform(-3.5, 2.5, 1)  # some outside the box, clipped
            (obs, reward, term, trunc, info), ref = (env.step(action) for env in envs)
            np.testing.assert_array_equal(obs, ref[0])
            assert (reward, term, trunc) == ref[1:4]
            assert info.keys() == ref[4].keys()
            for key, value in info.items():
                np.testing.assert_equal(value, ref[4][key], err_msg=key)
            done = term or trunc


@pytest.mark.parametrize("value", ["no", 0, None])
def test_compiled_must_be_a_bool(value):
    from agents.bayes import PosteriorConfig
    from merge_env import MergeRampVectorEnv

    for make in (lambda: MergeRampEnv(compiled=value), lambda: MergeRampVectorEnv(2, compiled=value)):
        with pytest.raises(ValueError, match="compiled must be True or False"):
            make()
    with pytest.raises(ValueError, match="compiled must be True or False"):
        PosteriorConfig(compiled=value)
