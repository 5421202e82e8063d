"""Agents in traffic: any registered agent drives MergeRampTraffic-v0's ego, and the flow-sweep
benchmark gives the same table whatever the workers and after a resume."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from agents import load_agent
from agents.registry import agent_spec, available_agents
from agents.traffic import TrafficAgent, load_traffic_agent
from agents.traffic_view import Neighbours
from evaluate.traffic_benchmark import traffic_benchmark
from merge_env.dynamics import bounded_step
from merge_env.responsibility import cav_committed, ramp_committed
from merge_env.traffic import MergeRampTrafficEnv
from train.rollouts import run_episode


def traffic_episode(env, agent, seed: int) -> tuple[list, dict]:
    """The ego's pair states along an episode, and its last info."""
    obs, info = env.reset(seed=seed)
    states, start = [info["state"]], True
    while True:
        action, _ = agent.predict(obs, None, np.array([start]))
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        states.append(info["state"])
        if terminated or truncated:
            return states, info


TRAFFIC_OWN = [name for name in available_agents(include_traffic=True) if agent_spec(name).traffic]


@pytest.mark.parametrize("name", ["idm", "idm-yielding", "mpc-cv", "impc-ais-safe", "impc-ais-robust", *TRAFFIC_OWN])
def test_every_kind_of_agent_runs_a_seeded_traffic_episode(name):
    env = MergeRampTrafficEnv()
    states, info = traffic_episode(env, load_traffic_agent(name, env=env), seed=3)
    assert len(states) > 2 and np.isfinite(info["min_conflict_distance"]) and "traffic" in info


def test_without_traffic_the_agent_is_the_pair_agent():
    env = MergeRampTrafficEnv(q_main=0.0, q_ramp=0.0)
    states, _ = traffic_episode(env, load_traffic_agent("impc-ais-safe", env=env), seed=5)
    pair_env = gym.make("MergeRamp-v0")
    pair = run_episode(pair_env, load_agent("impc-ais-safe", env=pair_env), seed=5)
    assert np.allclose(np.array(states), np.array(pair.states), atol=1e-4)  # float32 observations


def test_the_traffic_mpc_with_one_partner_is_the_pair_mpc_in_traffic():
    # the same MPC against the same partner; they differ in where an empty ramp's partner stands,
    # in the pair agent's float32 observation of its pair and in its fourth start (plan zeros)
    env = MergeRampTrafficEnv(q_main=1200.0, q_ramp=900.0)
    for seed in (4, 5):
        pair, _ = traffic_episode(env, load_traffic_agent("mpc-cv", env=env), seed=seed)
        agent = load_traffic_agent("mpc-cv-traffic", env=env, partners=1, leader=False)  # the pair's IDM cap
        one, _ = traffic_episode(env, agent, seed=seed)
        assert len(pair) == len(one) and np.allclose(pair, one, atol=5e-3)


def test_the_traffic_mpc_plans_behind_its_leader():
    # an ego at 11 m/s, 25 m behind a leader at 4 m/s and no ramp vehicle: with the leader in the
    # MPC the whole plan brakes for it; without it the MPC plans to speed up (the IDM cap alone
    # holds the ego back), and it never ends a step closer than a length behind the leader
    env = MergeRampTrafficEnv()
    rows = np.zeros((1, 7, 6))
    rows[0, 0, :4] = 1.0, 0.0, 10.0, 11.0
    rows[0, 1, :4] = 1.0, 0.0, 25.0, 4.0 - 11.0  # relative position and speed
    plans = {}
    for leader in (True, False):
        agent = load_traffic_agent("mpc-cv-traffic", env=env, leader=leader)
        u = agent.act(rows.reshape(1, -1), np.array([True]))
        plans[leader] = agent.last_info["plans"][0]
        z = bounded_step(10.0, 11.0, u[0], *env.config.scenario.cav_accel, *env.config.scenario.cav_speed, 0.2)[0]
        assert z <= 10.0 + 25.0 + 4.0 * 0.2 - env.config.follow.vehicle_length
    assert plans[True][:3].max() < 0.0 < plans[False][0]


def test_the_traffic_mpc_weighs_the_next_partners_as_predicted():
    env = MergeRampTrafficEnv(q_main=1200.0, q_ramp=1800.0)
    agent = load_traffic_agent("mpc-cv-traffic", env=env, partners=3)
    obs, _ = env.reset(seed=1)
    for _ in range(15):  # until the ramp holds several vehicles short of the conflict point
        obs, *_ = env.step(np.zeros(1, np.float32))
    rows = obs.reshape(1, -1, 6).astype(np.float64)
    _, z2, v2, present = agent.observe(rows, Neighbours(rows, env.config), np.array([True]))
    veh, z_c = env.sim.vehicles, env.config.scenario.conflict_point
    ramp = np.flatnonzero(veh.alive & (veh.road == 1) & (veh.z < z_c))
    soonest = ramp[np.argsort(z_c - veh.z[ramp], kind="stable")][:3]
    assert 2 <= present.sum() == len(soonest)
    np.testing.assert_allclose(z2[0, : len(soonest)], veh.z[soonest], atol=1e-3)
    np.testing.assert_allclose(v2[0, : len(soonest)], veh.v[soonest], atol=1e-3)
    assert (z2[0, len(soonest) :] <= -1e5).all()
    with pytest.raises(ValueError, match="more than the 6 vehicles"):
        load_traffic_agent("mpc-cv-traffic", env=env, partners=7)


def test_each_partner_keeps_its_memory_as_its_rank_changes():
    env = MergeRampTrafficEnv(q_main=600.0, q_ramp=1800.0)
    agent = load_traffic_agent("impc-ais-traffic", env=env)
    obs, _ = env.reset(seed=2)
    idents, start, passed = {}, True, 0
    for _ in range(60):
        rows = obs.reshape(1, -1, 6).astype(np.float64)
        picked, present, was = agent.tracker.update(Neighbours(rows, env.config), np.array([start]))
        veh = env.sim.vehicles
        alive = np.flatnonzero(veh.alive)
        now = {}
        for slot in range(2):  # who each partner is, by the env's vehicle numbers
            if present[0, slot]:
                z = rows[0, 0, 2] + rows[0, 1 + picked[0, slot], 2]
                now[slot] = int(veh.ident[alive[np.argmin(np.abs(veh.z[alive] - z))]])
                if was[0, slot] >= 0:  # tracked: the same vehicle as in the slot it was in
                    assert idents[was[0, slot]] == now[slot]
                else:
                    assert now[slot] not in idents.values() or start
        passed += sum(1 for slot, who in now.items() if slot == 0 and idents.get(1) == who)
        idents, start = now, False
        obs, _, term, trunc, _ = env.step(np.zeros(1, np.float32))
        if term or trunc:
            break
    assert passed >= 1  # a second partner became the first, with its memory
    state = np.arange(6.0).reshape(3, 2)
    agent.predictor.state = state.copy()
    agent.predictor.reorder(np.array([2, 0, 0]))
    np.testing.assert_array_equal(agent.predictor.state, state[[2, 0, 0]])


def test_the_guard_holds_against_every_partner_weighed():
    env = MergeRampTrafficEnv()
    agent = load_traffic_agent("mpc-cv-traffic-guarded", env=env)
    c, rule = env.config.scenario, env.config.scenario.right_of_way_args
    v1 = 12.0  # an ego about to commit: at full throttle it could no longer stop before the zone
    after = lambda z, u: bounded_step(z, v1, u, *c.cav_accel, *c.cav_speed, c.dt)[:2]  # noqa: E731
    z1 = next(z for z in np.arange(0.0, rule.zone_lo, 0.05) if cav_committed(*after(z, c.cav_accel[1]), rule))
    assert not cav_committed(z1, v1, rule)
    rows = np.zeros((1, 7, 6))
    rows[0, 0, :4] = 1.0, 0.0, z1, v1
    slow, fast = (rule.zone_lo - 25.0, 1.0), (rule.zone_lo - 30.0, 16.0)  # slow can stop; fast can no longer
    assert not ramp_committed(*slow, rule) and ramp_committed(*fast, rule)
    u_max = np.array([c.cav_accel[1]])
    alone = agent.guarded(rows, np.array([[slow[0], -1e6]]), np.array([[slow[1], 0.0]]), u_max)
    both = agent.guarded(rows, np.array([[slow[0], fast[0]]]), np.array([[slow[1], fast[1]]]), u_max)
    assert alone[0] == u_max[0] and both[0] < u_max[0]  # a pair guard on the first partner alone lets it commit
    assert not cav_committed(*after(z1, both[0]), rule)
    with pytest.raises(ValueError, match="guard is in its name"):
        load_agent("mpc-cv-traffic", guard=True, env=env)


def test_the_guarded_traffic_mpc_never_takes_the_right_of_way():
    env = MergeRampTrafficEnv(q_main=1200.0, q_ramp=900.0)
    agent = load_traffic_agent("mpc-cv-traffic-guarded", env=env)
    outcomes = [traffic_episode(env, agent, seed)[1] for seed in range(40)]
    assert not any(info["cav_responsible"] for info in outcomes)
    assert sum(np.isfinite(info["travel_time"]) for info in outcomes) >= 38


def test_the_partner_and_leader_are_read_off_the_observation():
    env = MergeRampTrafficEnv(q_main=2400.0, q_ramp=1800.0)
    agent = load_traffic_agent("idm", env=env)
    assert isinstance(agent, TrafficAgent)
    obs, _ = env.reset(seed=2)
    length = env.config.follow.vehicle_length
    for _ in range(40):
        pair, gap, _ = agent.read(obs.reshape(1, -1, 6))
        partner, leader = env.sim._neighbours()  # what the env's own drivers see now
        veh = env.sim.vehicles
        if partner[0] >= 0:
            assert np.allclose(pair[0, 3:5], [veh.z[partner[0]], veh.v[partner[0]]], atol=1e-3)
        expected = veh.z[leader[0]] - veh.z[0] - length if leader[0] >= 0 else np.inf
        assert gap[0] == expected if np.isinf(expected) else np.isclose(gap[0], expected, atol=1e-3)
        obs, _, term, trunc, _ = env.step(np.array([0.0], np.float32))
        if term or trunc:
            break


def test_the_flow_sweep_is_the_same_whatever_the_workers_and_resumes(tmp_path):
    args = dict(agents=["idm", "mpc-cv"], rhos=[1.0], q_ramps=[300.0, 900.0], episodes=6, progress=False)
    one = traffic_benchmark(out=tmp_path / "a", workers=1, **args)
    two = traffic_benchmark(out=tmp_path / "b", workers=2, **args)
    assert json.dumps(one["rows"]) == json.dumps(two["rows"])
    again = traffic_benchmark(out=tmp_path / "a", workers=1, **args)  # every chunk read back
    assert json.dumps(again["rows"]) == json.dumps(one["rows"])
    assert (tmp_path / "a" / "throughput_vs_safety.png").stat().st_size > 0
    assert "| idm | 900 |" in (tmp_path / "a" / "table.md").read_text()
    with pytest.raises(ValueError, match="true driver"):
        traffic_benchmark(out=tmp_path / "c", agents=["mpc-oracle"], episodes=2, progress=False)
