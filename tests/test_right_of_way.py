"""The right-of-way guard: the CAV never takes the right of way, whatever the HDV does within its
bounds, and does not wait for ever behind a vehicle standing at its stop line."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents import load_agent
from agents.right_of_way import GuardConfig, RightOfWayGuard
from merge_env.config import default_config, make_config
from train.rollouts import run_episode, run_vectorised


class Random:
    """An HDV that draws its acceleration anywhere in its bounds, every step."""

    def act(self, obs, rng):
        return rng.uniform(-5.0, 3.0, len(obs))


class FlatOut:
    """An HDV that accelerates as hard as it can, whatever the CAV does."""

    def act(self, obs, rng):
        return np.full(len(obs), 3.0)


class Standing:
    """An HDV standing ``gap`` m short of the conflict zone for good (2 m: the IDM's stop line;
    0.5 m: where SUMO's drivers wait)."""

    def __init__(self, gap: float = 2.0):
        self.gap = gap

    def start(self, rows, rng):
        return np.tile([60.0 - self.gap, 0.0], (len(rows), 1))

    def act(self, obs, rng):
        return np.zeros(len(obs))


def outcomes(agent: str, driver, episodes: int = 200, guard=True) -> list[dict]:
    config = make_config(driver=driver)
    return run_vectorised(
        lambda env: load_agent(agent, env=env, guard=guard), range(episodes), config, n_envs=100, progress=False
    )


@pytest.mark.parametrize("driver", [Random(), FlatOut(), "irl", "idm", "replay-reactive"])
def test_a_guarded_cav_is_never_responsible(driver):
    for agent in ("idm", "constant-speed"):
        records = outcomes(agent, driver)
        assert not any(r["cav_responsible"] for r in records), agent


def test_without_the_guard_the_same_cavs_are_responsible():
    # the yardstick of the test above: these drivers do catch unguarded CAVs out
    assert any(r["cav_responsible"] for r in outcomes("idm", "irl", guard=False))
    assert any(r["cav_responsible"] for r in outcomes("constant-speed", FlatOut(), guard=False))


def test_commitment_is_refused_while_the_ramp_vehicle_cannot_stop():
    guard = RightOfWayGuard(default_config())
    # the CAV 33 m before the zone at 14 m/s can still stop (it needs 32.68 m), and would not after
    # holding its speed; the HDV 20 m before the zone at 10 m/s needs 21.9 m under the rule
    state = np.array([[27.0, 14.0, 0.0, 40.0, 10.0, 0.0]])
    ok = guard.admissible(state, np.array([[2.0, 0.0, -3.0]]))
    assert ok.tolist() == [[False, False, True]]
    assert guard.filter(state, np.array([2.0]))[0] == -3.0
    # 23 m before the zone the same HDV can stop: the CAV may commit
    assert guard.admissible(state + [0, 0, 0, -3.0, 0, 0], np.array([[2.0]]))[0, 0]
    # standing still 0.2 m short of the zone it can stop too (it is waiting)
    standing = np.array([[27.0, 14.0, 0.0, 59.8, 0.0, 0.0]])
    assert guard.admissible(standing, np.array([[2.0]]))[0, 0]


@pytest.mark.parametrize("gap", [2.0, 0.5])
def test_an_hdv_standing_at_its_stop_line_does_not_keep_the_cav_waiting(gap):
    # (the idm CAV follows a ramp vehicle ahead as its virtual leader, guard or not: not asked)
    env = gym.make("MergeRamp-v0", driver=Standing(gap))
    for agent in ("mpc-cv", "impc-ais-safe", "impc-ais-robust"):
        record = run_episode(env, load_agent(agent, env=env, guard=True), seed=0)
        assert np.isfinite(record.metrics["travel_time"]) and not record.metrics["unsafe"], agent


def test_guard_options_are_checked():
    with pytest.raises(ValueError, match="grid"):
        GuardConfig(grid=1)
    with pytest.raises(ValueError, match="guard must be"):
        load_agent("idm", guard="yes")
