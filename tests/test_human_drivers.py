"""The human-driver interface: the default IRL driver unchanged, user objects, the idm and replay
families, and the right-of-way rule behind ``cav_responsible``."""

from __future__ import annotations

import csv
import hashlib

import gymnasium as gym
import numpy as np
import pytest

import merge_env
from merge_env.config import ConfigError
from merge_env.human import IDMDriver, ReplayDriver, idm_accel, read_logs
from merge_env.human.replay import SHIPPED_LOGS, handover
from merge_env.responsibility import RuleArgs, cav_committed, ramp_committed, rss_stopping_distance

gym.register_envs(merge_env)

# sha256 of the fixed-seed episodes below, computed with the code before the driver interface
SINGLE_HASH = "c3016245ef5ac21cfddca9e0f392d6be0ebd34497ec6b52e9f42be9a3c96bb08"
VECTOR_HASH = "232ccdd44d46b1c80a79aa45b821d3678e3ba8160ddf63d72f159bab3cd7bbdf"


def single_hash(**kwargs) -> str:
    h = hashlib.sha256()
    env = gym.make("MergeRamp-v0", **kwargs)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        _, info = env.reset(seed=seed)
        h.update(info["state"].tobytes())
        while True:
            _, r, te, tr, info = env.step(rng.uniform(-3, 2, 1))
            h.update(info["state"].tobytes())
            h.update(np.float64(r).tobytes())
            if te or tr:
                break
    return h.hexdigest()


def vector_hash(**kwargs) -> str:
    h = hashlib.sha256()
    venv = gym.make_vec("MergeRamp-v0", num_envs=16, **kwargs)
    venv.reset(seed=100)
    rng = np.random.default_rng(1)
    for _ in range(300):
        _, r, _, _, info = venv.step(rng.uniform(-3, 2, (16, 1)))
        h.update(info["state"].tobytes())
        h.update(r.tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("driver", [None, "irl"])
def test_default_driver_is_bit_identical_to_before(driver):
    kwargs = {} if driver is None else {"driver": driver}
    assert single_hash(**kwargs) == SINGLE_HASH
    assert vector_hash(**kwargs) == VECTOR_HASH


class Braking:
    """A user driver: brakes at ``u`` m/s^2, and counts its episodes."""

    def __init__(self, u: float = -1.0):
        self.u, self.starts = u, 0

    def act(self, obs, rng):
        return np.full(len(obs), self.u)

    def start(self, rows, rng):
        self.starts += len(rows)


def run(env, actions=0.0, options=None, seed=0):
    _, info = env.reset(seed=seed, options=options)
    states, infos = [info["state"]], []
    while True:
        _, _, te, tr, info = env.step(np.array([actions], np.float32))
        states.append(info["state"])
        infos.append(info)
        if te or tr:
            return np.array(states), infos


def test_user_driver_drives_single_env():
    env = gym.make("MergeRamp-v0", driver=Braking(-1.0))
    states, infos = run(env, 1.0)
    assert env.unwrapped.human.starts == 1
    assert np.all(np.diff(states[:, 4]) <= 1e-12)  # the HDV only slows down
    assert infos[0]["hdv_requested"] == -1.0 and infos[0]["driver"] == {"family": "Braking"}
    assert "cav_responsible" in infos[-1]
    with pytest.raises(AttributeError, match="no IRL weights"):
        _ = env.unwrapped.driver_parameters


def test_user_driver_drives_vector_env_and_is_clipped():
    venv = gym.make_vec("MergeRamp-v0", num_envs=4, driver=Braking(-50.0))
    venv.reset(seed=0)
    _, _, _, _, info = venv.step(np.zeros(4))
    assert np.all(info["hdv_requested"] == -50.0) and np.all(info["hdv_clipped"])
    assert np.all(info["state"][:, 5] >= -5.0)  # the HDV's bound


def test_user_driver_in_sb3_make_vec_env():
    from stable_baselines3.common.env_util import make_vec_env

    from agents import load_agent

    venv = make_vec_env("MergeRamp-v0", n_envs=2, seed=0, env_kwargs={"driver": Braking(-0.5)})
    agent = load_agent("mpc-cv", env=venv)
    obs = venv.reset()
    for _ in range(5):
        actions, _ = agent.predict(obs)
        obs, _, _, infos = venv.step(actions)
    assert all(i["hdv_requested"] == -0.5 for i in infos)


@pytest.mark.parametrize(
    ("result", "message"),
    [
        (lambda n: np.full(n, np.nan), "non-finite accelerations for sub-envs"),
        (lambda n: np.zeros((n, 2)), r"must return shape \(3,\)"),
        (lambda n: np.array(["a"] * n), "real accelerations"),
    ],
)
def test_bad_driver_output_is_one_line(result, message):
    class Bad:
        def act(self, obs, rng):
            return result(len(obs))

    venv = gym.make_vec("MergeRamp-v0", num_envs=3, driver=Bad())
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=message) as err:
        venv.step(np.zeros(3))
    assert "\n" not in str(err.value) and "driver Bad" in str(err.value)


def test_unknown_driver_is_refused():
    with pytest.raises(ConfigError, match="driver must be a family"):
        gym.make("MergeRamp-v0", driver="gipps")
    with pytest.raises(ConfigError, match="act"):
        gym.make("MergeRamp-v0", driver=42)


def test_driver_options_for_a_user_object_are_refused():
    env = gym.make("MergeRamp-v0", driver=Braking())
    with pytest.raises(ValueError, match="sets its own"):
        env.reset(seed=0, options={"driver": {"x": 1.0}})


# -- idm ---------------------------------------------------------------------------------------
def test_idm_equation_free_road_and_standstill():
    assert idm_accel(0.0, np.inf, 0.0, 15.0, 1.0, 2.0, 1.0, 1.5) == pytest.approx(1.0)
    assert idm_accel(15.0, np.inf, 0.0, 15.0, 1.0, 2.0, 1.0, 1.5) == pytest.approx(0.0)
    # standing 2 m (s0) behind a standing leader: the interaction term cancels the free term
    assert idm_accel(0.0, 2.0, 0.0, 15.0, 1.0, 2.0, 1.0, 1.5) == pytest.approx(0.0)


IDM_DRIVER = {
    "desired_speed": 13.0,
    "time_headway": 1.2,
    "min_gap": 2.0,
    "max_accel": 1.0,
    "comfortable_decel": 1.5,
    "critical_gap": 1.0,
}


def test_idm_driver_waits_for_a_cav_that_arrives_well_first():
    env = gym.make("MergeRamp-v0", driver="idm")
    states, infos = run(env, 2.0, {"state": (40.0, 14.0, 30.0, 10.0), "driver": IDM_DRIVER})
    assert infos[-1]["order"] == "cav_first" and not infos[-1]["unsafe"]
    z_c, stop = 70.0, 60.0
    cav_at_point = np.argmax(states[:, 0] >= z_c)
    assert states[cav_at_point, 3] < stop  # still before its stop line when the CAV passes
    assert states[:cav_at_point, 4].min() < 10.0 - 2.0  # it braked for the line


def test_idm_driver_goes_when_the_cav_is_far_behind():
    env = gym.make("MergeRamp-v0", driver="idm")
    states, infos = run(env, 0.0, {"state": (0.0, 8.0, 20.0, 12.0), "driver": IDM_DRIVER})
    hdv_at_point = np.argmax(states[:, 3] >= 70.0)
    assert hdv_at_point > 0 and states[hdv_at_point, 0] < 60.0  # the CAV still outside the zone
    assert np.all(states[1 : hdv_at_point + 1, 5] > -0.5)  # no braking for the merge
    assert infos[-1]["order"] == "hdv_first"


def test_idm_parameters_are_drawn_per_episode_and_fixed_by_options():
    env = gym.make("MergeRamp-v0", driver="idm")
    _, a = env.reset(seed=1)
    _, b = env.reset(seed=2)
    assert a["driver"] != b["driver"]
    ranges = IDMDriver().ranges()
    assert all(ranges[k][0] <= v <= ranges[k][1] for k, v in a["driver"].items())
    _, c = env.reset(seed=1, options={"driver": {"critical_gap": 1.9}})
    assert c["driver"]["critical_gap"] == 1.9
    assert {k: v for k, v in c["driver"].items() if k != "critical_gap"} == {
        k: v for k, v in a["driver"].items() if k != "critical_gap"
    }
    with pytest.raises(ValueError, match="unknown idm driver parameter"):
        env.reset(seed=0, options={"driver": {"w1": 1.0}})
    with pytest.raises(ValueError, match="must be > 0"):
        env.reset(seed=0, options={"driver": {"time_headway": -1.0}})


def test_idm_vector_env_takes_batched_driver_options():
    venv = gym.make_vec("MergeRamp-v0", num_envs=3, driver="idm")
    _, info = venv.reset(seed=0, options={"driver": {"critical_gap": np.array([0.5, 1.0, 1.5])}})
    assert info["driver"]["critical_gap"].tolist() == [0.5, 1.0, 1.5]


# -- replay ------------------------------------------------------------------------------------
def recorded(path, vehicle):
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["vehicle"] == vehicle]
    return np.array([float(r["z"]) for r in rows]), np.array([float(r["v"]) for r in rows])


def test_replay_reproduces_the_recorded_positions():
    env = gym.make("MergeRamp-v0", driver="replay")
    logs = read_logs(SHIPPED_LOGS, 0.2)
    for log in (0, 5, 11):
        states, _ = run(env, 0.0, {"driver": {"log": log, "offset": 0.4}})
        z, v = recorded(SHIPPED_LOGS, logs.names[log])
        n = min(len(states), len(z) - 2)
        np.testing.assert_allclose(states[:n, 3], z[2 : 2 + n], rtol=0, atol=1e-9)
        np.testing.assert_allclose(states[:n, 4], v[2 : 2 + n], rtol=0, atol=1e-9)


def test_replay_of_a_user_csv(tmp_path):
    t = np.arange(0, 6.01, 0.2)
    u = np.sin(t)
    v = 8.0 + np.concatenate([[0.0], np.cumsum(u[:-1]) * 0.2])
    z = np.concatenate([[5.0], 5.0 + np.cumsum(0.2 * v[:-1] + 0.02 * u[:-1])])
    path = tmp_path / "log.csv"
    rows = "".join(f"a,{float(a)!r},{float(b)!r},{float(c)!r}\n" for a, b, c in zip(t, z, v))
    path.write_text("vehicle,t,z,v\n" + rows)
    env = gym.make("MergeRamp-v0", driver=ReplayDriver(path))
    states, _ = run(env, 0.0, {"driver": {"log": 0, "offset": 0.0}})
    n = min(len(states), len(z))
    np.testing.assert_allclose(states[:n, 3], z[:n], rtol=0, atol=1e-9)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a,b,c\n1,2,3\n", "header vehicle,t,z,v"),
        ("vehicle,t,z,v\na,0,1,x\n", "line 2"),
        ("vehicle,t,z,v\na,0,1,-2\n", "v >= 0"),
        ("vehicle,t,z,v\na,0,1,2\n", "at least two rows"),
    ],
)
def test_bad_replay_log_names_the_file(tmp_path, text, message):
    path = tmp_path / "log.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message) as err:
        read_logs(path, 0.2)
    assert str(path) in str(err.value)


def test_replay_offset_out_of_its_log_is_refused():
    env = gym.make("MergeRamp-v0", driver="replay")
    with pytest.raises(ValueError, match="offset must be in"):
        env.reset(seed=0, options={"driver": {"log": 0, "offset": 1e4}})
    with pytest.raises(ValueError, match="log must be an integer"):
        env.reset(seed=0, options={"driver": {"log": 99}})


def test_reactive_replay_hands_over_exactly_when_its_rule_says():
    env = gym.make("MergeRamp-v0", driver="replay-reactive")
    human = env.unwrapped.human
    logs = human.logs
    seen_handover = 0
    for seed in range(40):
        env.reset(seed=seed)
        k = int(human.step_index[0])
        on = False
        while True:
            state = env.unwrapped.state
            u_log = logs.accel[k] if k < human.end_index[0] else 0.0
            rule = human._rule()
            expected = on or bool(handover(state[0], state[1], state[3], state[4], u_log, rule[0], *rule[1:]))
            _, _, te, tr, info = env.step(np.array([1.0], np.float32))
            assert bool(human.handed_over[0]) == expected
            if not expected:  # still on the log: its acceleration, exactly
                assert info["hdv_requested"] == u_log
            on, k = expected, k + 1
            if te or tr:
                break
        seen_handover += on
    assert 0 < seen_handover < 40  # the rule both fires and stays quiet on these episodes


# -- responsibility ----------------------------------------------------------------------------
def test_rss_stopping_distance():
    # 10 m/s, 1 s at +3 m/s^2 (11.5 m, then 13 m/s), braking at 4 m/s^2 (21.125 m)
    assert rss_stopping_distance(10.0, 1.0, 3.0, 4.0) == pytest.approx(32.625)
    # standing, the default rule: 0.5 s at +3 m/s^2 (0.375 m, then 1.5 m/s), braking (0.28125 m)
    assert rss_stopping_distance(0.0, 0.5, 3.0, 4.0) == pytest.approx(0.65625)
    rule = RuleArgs(60.0, 80.0, 1.0, 3.0, 4.0, -3.0, 0.2)
    assert ramp_committed(30.0, 10.0, rule)
    assert not ramp_committed(25.0, 10.0, rule)
    assert not ramp_committed(81.0, 10.0, rule)  # past the zone
    assert not ramp_committed(59.5, 0.0, rule)  # standing short of the zone: waiting
    assert ramp_committed(59.5, 0.1, rule)
    assert cav_committed(27.4, 14.0, rule) and not cav_committed(27.3, 14.0, rule)  # 32.68 m to stop


class Steady:
    def __init__(self, u=0.0):
        self.u = u

    def act(self, obs, rng):
        return np.full(len(obs), self.u)


def test_cav_cutting_in_front_of_a_committed_ramp_vehicle_is_responsible():
    # the CAV starts committed (2 m before the zone at 10 m/s); the HDV 10 m before it at 10 m/s
    # cannot stop
    env = gym.make("MergeRamp-v0", driver=Steady(0.0))
    _, infos = run(env, 0.0, {"state": (58.0, 10.0, 50.0, 10.0)})
    assert infos[-1]["unsafe"] and infos[-1]["cav_responsible"]


def test_ramp_vehicle_that_ignores_a_cav_with_the_right_of_way_is_responsible():
    # the CAV starts committed while the HDV could still stop; the HDV accelerates into it
    env = gym.make("MergeRamp-v0", driver=Steady(3.0))
    _, infos = run(env, 0.0, {"state": (59.0, 3.0, 0.0, 6.0)})
    assert infos[-1]["unsafe"] and not infos[-1]["cav_responsible"]


def test_responsibility_is_judged_when_the_cav_commits_not_when_it_enters():
    # at 14 m/s the CAV commits from its state 0.4 s in, the HDV 26 m short of the zone at 9.2 m/s and able
    # to stop; accelerating on, it is in the zone when the CAV gets there 2 s later
    env = gym.make("MergeRamp-v0", driver=Steady(3.0))
    _, infos = run(env, 0.0, {"state": (20.0, 14.0, 30.0, 8.0)})
    assert infos[-1]["unsafe"] and not infos[-1]["cav_responsible"]
    # the same HDV 8 m further on could not stop when the CAV committed
    _, infos = run(env, 0.0, {"state": (20.0, 14.0, 38.0, 8.0)})
    assert infos[-1]["unsafe"] and infos[-1]["cav_responsible"]


def test_safe_episodes_are_never_responsible():
    venv = gym.make_vec("MergeRamp-v0", num_envs=64, driver="idm")
    venv.reset(seed=0)
    seen = 0
    for _ in range(200):
        info = venv.step(np.full(64, 0.5))[4]
        if "_cav_responsible" in info:
            done = info["_cav_responsible"]
            assert not np.any(info["cav_responsible"][done] & ~info["unsafe"][done])
            seen += int(done.sum())
    assert seen > 64


@pytest.mark.slow
@pytest.mark.parametrize("driver", ["idm", "replay-reactive"])
def test_every_registered_agent_drives_against_a_family(driver):
    from agents import agent_spec, available_agents, load_agent

    for name in available_agents():
        venv = gym.make_vec("MergeRamp-v0", num_envs=2, driver=driver)
        if agent_spec(name).privileged:
            with pytest.raises(ValueError, match="IRL driver weights"):
                load_agent(name, env=venv)
            continue
        agent = load_agent(name, env=venv)
        obs, _ = venv.reset(seed=0)
        start = np.ones(2, bool)
        for _ in range(3):
            actions, _ = agent.predict(obs, episode_start=start)
            obs, _, _, _, info = venv.step(actions)
            start[:] = False
        assert np.all(np.isfinite(info["state"])), name


def test_the_sumo_env_refuses_another_driver():
    pytest.importorskip("libsumo")
    with pytest.raises(ValueError, match="HDV is SUMO's"):
        gym.make("MergeRampSumo-v0", driver="idm")
    with pytest.raises(ValueError, match="HDV is SUMO's"):
        gym.make_vec("MergeRampSumo-v0", num_envs=2, driver=Braking())
