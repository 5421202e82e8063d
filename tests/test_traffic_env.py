"""MergeRampTraffic-v0: one vehicle a road is MergeRamp-v0 bit for bit; streams arrive at their
flow; vehicles keep their order on a lane; the same seed gives the same episode."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from scipy import stats

import merge_env  # noqa: F401  (registers the envs)
from merge_env.config import ConfigError
from merge_env.driver import DriverModel, action, following_action
from merge_env.traffic import MergeRampTrafficEnv, TrafficConfig
from merge_env.traffic.arrivals import Arrivals
from merge_env.traffic.neighbours import NONE, leaders, partners
from merge_env.traffic.vehicles import MAIN, RAMP

METRICS = ("min_conflict_distance", "travel_time", "energy", "jerk_rms", "pet", "unsafe", "collision", "order")


def same(a, b) -> bool:
    return a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("seed", range(12))
def test_one_vehicle_a_road_is_merge_ramp_v0_bit_for_bit(seed):
    pair, traffic = gym.make("MergeRamp-v0").unwrapped, MergeRampTrafficEnv(q_main=0.0, q_ramp=0.0)
    _, info_pair = pair.reset(seed=seed)
    _, info_traffic = traffic.reset(seed=seed)
    assert np.array_equal(info_pair["state"], info_traffic["state"])
    rng = np.random.default_rng(seed)
    while True:
        action_ = rng.uniform(-3.0, 2.0, 1).astype(np.float32)
        _, r_pair, term_pair, trunc_pair, info_pair = pair.step(action_)
        _, r_traffic, term_traffic, trunc_traffic, info_traffic = traffic.step(action_)
        assert np.array_equal(info_pair["state"], info_traffic["state"])
        assert (r_pair, term_pair, trunc_pair) == (r_traffic, term_traffic, trunc_traffic)
        if term_pair or trunc_pair:
            break
    assert all(same(info_pair[k], info_traffic[k]) for k in METRICS)


def test_the_leader_feature_is_the_paper_driver_without_a_leader_and_keeps_distance_with_one():
    model = DriverModel.for_hdv(TrafficConfig().scenario)
    rng = np.random.default_rng(0)
    z, v, z_o, v_o = rng.uniform(0, 60, 50), rng.uniform(5, 14, 50), rng.uniform(0, 90, 50), rng.uniform(5, 14, 50)
    w1, w2, v_ref = 10 ** rng.uniform(-2, 2, 50), 10 ** rng.uniform(-2, 2, 50), rng.uniform(10, 16, 50)
    w3 = np.full(50, 1e3)
    plain = action(model, z, v, z_o, v_o, w1, w2, w3, v_ref)
    assert np.array_equal(following_action(model, z, v, z_o, v_o, w1, w2, w3, v_ref, np.full(50, np.inf), 1e4), plain)
    # a leader 3 m short of the desired gap: no driver accelerates harder than without it
    led = following_action(model, z, v, z_o, v_o, w1, w2, w3, v_ref, np.full(50, -3.0), 1e4)
    assert np.all(led <= plain + 1e-12) and np.any(led < plain - 0.1)
    # the minimiser: no acceleration on a fine grid costs less
    grid = np.linspace(-5.0, 3.0, 8001)[:, None]
    c = 0.5 * model.dt**2
    total = model.cost(grid, z, v, z_o, v_o, w1, w2, w3, v_ref) + 1e4 * np.maximum(c * grid + 3.0, 0.0) ** 2
    chosen = model.cost(led, z, v, z_o, v_o, w1, w2, w3, v_ref) + 1e4 * np.maximum(c * led + 3.0, 0.0) ** 2
    assert np.all(chosen <= total.min(axis=0) + 1e-9)


def test_leaders_and_partners():
    # main: 10, 40, 75 (past the point); ramp: 30, 65
    z = np.array([10.0, 40.0, 75.0, 30.0, 65.0])
    road = np.array([MAIN, MAIN, MAIN, RAMP, RAMP])
    alive = np.ones(5, bool)
    partner = partners(z, road, alive, 70.0)
    assert partner.tolist() == [4, 4, 4, 1, 1]  # the other road's next vehicle to the conflict point
    # the ramp vehicle at 65 follows the main one past the point; the one at 30 follows it
    assert leaders(z, road, alive, partner, 70.0).tolist() == [1, 2, NONE, 4, 2]
    # with nothing to come on the other road, the partner is the nearest past the point
    assert partners(z[[0, 4]], road[[0, 4]], alive[:2], 70.0).tolist() == [1, 0]
    assert partners(np.array([75.0, 80.0, 90.0]), np.array([MAIN, RAMP, RAMP]), np.ones(3, bool), 70.0)[0] == 1


def test_vehicles_never_pass_through_one_another_on_a_lane():
    env = MergeRampTrafficEnv(q_main=2400.0, q_ramp=1800.0)
    for seed in range(3):
        env.reset(seed=seed)
        for _ in range(200):
            _, _, term, trunc, _ = env.step(np.array([-3.0], np.float32))  # the ego blocks its road
            veh = env.sim.vehicles
            for road in (MAIN, RAMP):
                on = veh.alive & (veh.road == road) & (veh.z < env.config.scenario.conflict_point)
                zs = np.sort(veh.z[on])
                assert np.all(np.diff(zs) >= env.config.follow.vehicle_length - 1e-9), (seed, road, zs)
            if term or trunc:
                break


def test_headways_follow_the_shifted_exponential():
    arrivals, rng = Arrivals(1200.0, 1.0), np.random.default_rng(0)
    h = arrivals.headways(rng, 20000)
    assert h.min() >= 1.0 and abs(np.mean(h) - 3.0) < 0.05  # 1200 vehicles an hour: 3 s apart
    edges = 1.0 + np.quantile(stats.expon(scale=2.0).rvs(200000, random_state=1), np.linspace(0, 1, 11))
    edges[0], edges[-1] = 1.0, np.inf
    observed = np.histogram(h, edges)[0]
    expected = np.diff(stats.expon(loc=1.0, scale=2.0).cdf(edges)) * len(h)
    assert stats.chisquare(observed, expected).pvalue > 0.01


def test_arrivals_in_a_long_episode_carry_the_flow():
    env = MergeRampTrafficEnv(q_main=600.0, q_ramp=600.0, scenario={"max_episode_steps": 5000, "exit_distance": 3000.0})
    env.reset(seed=0)
    for _ in range(5000):
        _, _, term, trunc, _ = env.step(np.array([0.0], np.float32))
        if term or trunc:
            break
    arrived = env.sim.vehicles.count - 2  # the ego and the first HDV were there at the start
    expected = 2 * 600.0 * env.sim.time / 3600.0
    assert abs(arrived - expected) < 4.0 * math.sqrt(expected), (arrived, expected)


def test_the_same_seed_gives_the_same_episode():
    def episode(env, seed):
        obs, _ = env.reset(seed=seed)
        trace = [obs]
        for _ in range(80):
            obs, reward, term, trunc, _ = env.step(np.array([0.3], np.float32))
            trace.append(np.append(obs, reward))
            if term or trunc:
                break
        return np.concatenate(trace)

    env = MergeRampTrafficEnv()
    first = episode(env, 7)
    episode(env, 3)
    assert np.array_equal(first, episode(env, 7))
    assert not np.array_equal(first, episode(env, 8))


def test_gymnasium_checker_and_render():
    env = gym.make("MergeRampTraffic-v0", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ConfigError, match="q_ramp"):
        TrafficConfig(q_ramp=4000.0, min_headway=1.0)  # 0.9 s mean headway
    with pytest.raises(ConfigError, match="penetration"):
        TrafficConfig(penetration=1.5)
    with pytest.raises(ConfigError, match="unknown TrafficConfig"):
        MergeRampTrafficEnv(config={"flow": 100})
