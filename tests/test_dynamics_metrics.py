"""Dynamics, bounds, every metric and the reward against hand-computed cases."""

import math

import gymnasium as gym
import numpy as np
import pytest

from merge_env.backend import SCALAR
from merge_env.dynamics import bounded_step, feasible_interval, integrate
from merge_env.metrics import EpisodeStats, conflict_distance, crossing_time, episode_metrics

CONST_DRIVER = {"w1": 1.0, "w2": 100.0, "w3": 1e3, "v_ref": 10.0}


def test_double_integrator_by_hand():
    z, v = integrate(1.0, 2.0, 3.0, 0.2)
    assert z == pytest.approx(1.0 + 0.4 + 0.06)
    assert v == pytest.approx(2.6)


def test_bounds_clip_the_applied_acceleration():
    # 13.9 m/s with +2 m/s^2 would exceed 14 m/s: only 0.5 m/s^2 can be applied.
    z, v, u = bounded_step(0.0, 13.9, 2.0, -3.0, 2.0, 0.0, 14.0, 0.2, SCALAR)
    assert u == pytest.approx(0.5) and v == pytest.approx(14.0)
    # 0.3 m/s with -3 m/s^2 would go negative: -1.5 m/s^2 stops it exactly.
    z, v, u = bounded_step(0.0, 0.3, -3.0, -3.0, 2.0, 0.0, 14.0, 0.2, SCALAR)
    assert u == pytest.approx(-1.5) and v == 0.0
    assert z == pytest.approx(0.3 * 0.2 - 0.5 * 0.04 * 1.5)
    lo, hi = feasible_interval(np.array([0.0, 7.0]), -5.0, 3.0, 0.0, math.inf, 0.2)
    np.testing.assert_allclose(lo, [0.0, -5.0])
    np.testing.assert_allclose(hi, [3.0, 3.0])


def test_crossing_time_by_hand():
    assert crossing_time(69.0, 10.0, 0.0, 70.0, 0.2, SCALAR) == pytest.approx(0.1)
    # 0.5*2 t^2 + 10 t - 1 = 0
    assert crossing_time(69.0, 10.0, 2.0, 70.0, 0.2, SCALAR) == pytest.approx((-10 + math.sqrt(104)) / 2)
    # decelerating: 0.5*(-4) t^2 + 10 t - 1 = 0, smaller root
    assert crossing_time(69.0, 10.0, -4.0, 70.0, 0.2, SCALAR) == pytest.approx((10 - math.sqrt(92)) / 4)


def test_conflict_distance():
    assert conflict_distance(67.0, 74.0, 70.0, SCALAR) == pytest.approx(5.0)


def test_episode_metrics_from_crafted_statistics():
    stats = EpisodeStats(
        steps=4.0,
        min_distance=7.5,
        energy=1.25,
        jerk_sq_sum=16.0,
        t_cav_cross=5.3,
        t_hdv_cross=6.1,
        t_cav_exit=8.0,
        cav_committed=1.0,
        cav_violation=0.0,
    )
    m = episode_metrics(stats, r_safe=10.0, r_collision=5.0, xp=SCALAR)
    assert m["unsafe"] and not m["collision"] and not m["cav_responsible"]
    assert episode_metrics(stats._replace(cav_violation=1.0), 10.0, 5.0, SCALAR)["cav_responsible"]
    assert m["pet"] == pytest.approx(0.8)
    assert m["order"] == "cav_first"
    assert m["jerk_rms"] == pytest.approx(2.0)
    assert m["travel_time"] == 8.0 and m["energy"] == 1.25
    hdv_first = episode_metrics(stats._replace(t_cav_cross=7.0), 10.0, 5.0, SCALAR)
    assert hdv_first["order"] == "hdv_first" and hdv_first["pet"] == pytest.approx(0.9)
    hdv_never = episode_metrics(stats._replace(t_hdv_cross=math.nan), 10.0, 5.0, SCALAR)
    assert hdv_never["order"] == "cav_first" and math.isnan(hdv_never["pet"])
    neither = episode_metrics(stats._replace(t_cav_cross=math.nan, t_hdv_cross=math.nan), 10.0, 5.0, SCALAR)
    assert neither["order"] == "none"


def rollout(actions, state, driver=CONST_DRIVER, **config):
    env = gym.make("MergeRamp-v0", **config)
    _, info = env.reset(seed=0, options={"state": state, "driver": driver})
    states, infos, rewards = [info["state"]], [], []
    for k in range(10_000):
        a = actions(k) if callable(actions) else actions
        _obs, r, terminated, truncated, info = env.step(np.array([a], np.float32))
        states.append(info["state"])
        infos.append(info)
        rewards.append(r)
        if terminated or truncated:
            return np.array(states), infos, np.array(rewards), terminated, truncated


def test_constant_speed_cav_travel_time_and_crossing_by_hand():
    # CAV at 10 m/s from 0 m: reaches z_c = 70 m at 7 s and z_end = 100 m at exactly 10 s; an
    # HDV keeping about 8 m/s reaches z_c at about 8.75 s.
    slow = {"w1": 1.0, "w2": 100.0, "w3": 1e3, "v_ref": 8.0}
    states, infos, _, terminated, _ = rollout(0.0, (0.0, 10.0, 0.0, 8.0), driver=slow)
    final = infos[-1]
    assert terminated and len(infos) == 50
    assert final["travel_time"] == pytest.approx(10.0)
    assert final["energy"] == 0.0 and final["jerk_rms"] == 0.0
    assert final["min_conflict_distance"] == pytest.approx(np.min(np.hypot(states[:, 0] - 70, states[:, 3] - 70)))
    # PET from the recorded trajectory, with an independent root finder for the HDV's crossing.
    k = int(np.argmax(states[:, 3] >= 70.0))
    z, v, u = states[k - 1, 3], states[k - 1, 4], states[k, 5]
    roots = np.roots([0.5 * u, v, z - 70.0]) if u != 0 else np.array([(70.0 - z) / v])
    tau = min(r.real for r in np.atleast_1d(roots) if abs(r.imag) < 1e-12 and 0 <= r.real <= 0.2 + 1e-12)
    t_hdv = (k - 1) * 0.2 + tau
    assert final["pet"] == pytest.approx(abs(t_hdv - 7.0), abs=1e-9)
    assert final["order"] == ("hdv_first" if t_hdv < 7.0 else "cav_first")


def test_energy_and_jerk_from_applied_accelerations():
    def plan(k):
        return 1.5 if k % 3 else -2.0

    states, infos, _, _, _ = rollout(plan, (2.0, 9.0, 0.0, 6.0))
    u = states[1:, 2]  # applied accelerations, speed limit included
    assert infos[-1]["energy"] == pytest.approx(np.sum(0.5 * u**2 * 0.2))
    jerk = np.diff(np.concatenate([[0.0], u])) / 0.2
    assert infos[-1]["jerk_rms"] == pytest.approx(np.sqrt(np.mean(jerk**2)))


def test_reward_terms_by_hand():
    _states, infos, rewards, _, _ = rollout(1.0, (0.0, 10.0, 0.0, 5.0))
    first = infos[0]["reward_terms"]
    v1 = 10.0 + 0.2 * 1.0
    assert first["control"] == pytest.approx(-1.0 / 100)
    assert first["speed"] == pytest.approx(-10.0 * (v1 - 14.0) ** 2 / 100)
    for info, r in zip(infos, rewards):
        assert r == pytest.approx(sum(info["reward_terms"].values()))
        d = math.hypot(info["state"][0] - 70, info["state"][3] - 70)
        assert info["reward_terms"]["unsafe"] == (-1.0 if d < 10.0 else 0.0)


def test_collision_terminates_with_penalty():
    _states, infos, _rewards, terminated, _ = rollout(
        0.0, (66.0, 10.0, 66.0, 10.0), driver={"w1": 1, "w2": 100, "v_ref": 10}
    )
    final = infos[-1]
    assert terminated and len(infos) == 1
    assert final["collision"] and final["unsafe"] and final["min_conflict_distance"] < 5.0
    assert final["reward_terms"]["collision"] == -100.0


def test_speed_limit_is_reported():
    _, infos, _, _, _ = rollout(2.0, (0.0, 13.9, 0.0, 5.0))
    assert infos[0]["speed_limited"] and not infos[0]["action_clipped"]
    assert infos[0]["state"][1] == 14.0 and infos[0]["state"][2] == pytest.approx(0.5)
