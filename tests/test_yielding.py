"""The robust agent's fallback, idm-yielding: it goes first or yields unmistakably, never waits for
ever, and against SUMO's drivers (which wait for the main road) every seeded episode is safe."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents import load_agent
from agents.yielding import YieldConfig, YieldingIDMAgent
from merge_env.config import default_config
from merge_env.responsibility import ramp_committed
from train.rollouts import run_episode

CONFIG = default_config()
START = np.array([True])
GOING = np.array([False])


class Standing:
    """An HDV standing ``gap`` m short of the conflict zone for good."""

    def __init__(self, gap: float):
        self.gap = gap

    def start(self, rows, rng):
        return np.tile([60.0 - self.gap, 0.0], (len(rows), 1))

    def act(self, obs, rng):
        return np.zeros(len(obs))


def test_a_yielding_hdv_ahead_is_given_a_wide_berth():
    # an HDV 10 m ahead braking to its line: the plain IDM closes up, the fallback drops back
    obs = np.array([[35.0, 8.0, 0.0, 45.0, 6.0, -2.0]])
    yielding = YieldingIDMAgent(CONFIG).act(obs, START)[0]
    plain = YieldingIDMAgent(CONFIG, yielding=YieldConfig(yield_gap=0.0)).act(obs, START)[0]
    assert yielding < plain - 1.0


def test_a_cav_level_with_a_braking_driver_presses_on():
    # a driver braking beside the CAV whom the rule still gives the way (it could not stop before
    # the zone): level with it the fallback goes on at full throttle, the guard holding it to
    # what it can stop from; from 6 m behind it yields as before
    obs = np.array([[35.0, 10.0, 0.0, 36.5, 10.6, -2.1]])
    rule = CONFIG.right_of_way_args
    assert ramp_committed(obs[:, 3], obs[:, 4], rule)[0]
    assert YieldingIDMAgent(CONFIG).act(obs, START)[0] == CONFIG.cav_accel[1]
    assert YieldingIDMAgent(CONFIG).act(obs - [6.0, 0, 0, 0, 0, 0], START)[0] < 0.0


def test_a_waiting_cav_stands_instead_of_creeping():
    # the HDV stands at its line, the CAV 10 m back at a walking pace, too slow to go first at
    # speed: it stops outright (from 40 m back it could, and goes)
    obs = np.array([[50.0, 0.5, 0.0, 59.5, 0.0, 0.0]])
    assert YieldingIDMAgent(CONFIG).act(obs, START)[0] == CONFIG.cav_accel[0]
    assert YieldingIDMAgent(CONFIG).act(obs - [30.0, 0, 0, 0, 0, 0], START)[0] == CONFIG.cav_accel[1]


def test_patience_runs_out_on_an_hdv_that_stands_for_good():
    agent = YieldingIDMAgent(CONFIG, yielding=YieldConfig(patience=1.0))
    both_stand = np.array([[50.0, 0.0, 0.0, 59.5, 0.0, 0.0]])
    steps = [agent.act(both_stand, START if k == 0 else GOING)[0] for k in range(6)]
    assert steps[0] < 0.0 and steps[-1] == CONFIG.cav_accel[1]  # waits 1 s (5 steps), then goes
    assert agent.act(both_stand, START)[0] < 0.0  # a new episode starts patient again


@pytest.mark.parametrize("gap", [2.0, 0.5])
def test_an_hdv_standing_at_its_line_does_not_keep_the_fallback_waiting(gap):
    env = gym.make("MergeRamp-v0", driver=Standing(gap))
    record = run_episode(env, load_agent("idm-yielding", env=env), seed=0)
    assert np.isfinite(record.metrics["travel_time"]) and not record.metrics["unsafe"]


@pytest.mark.slow
def test_every_seeded_episode_against_sumo_is_safe_and_arrives():
    pytest.importorskip("libsumo")
    env = gym.make("MergeRampSumo-v0")
    agent = load_agent("impc-ais-robust", env=env)
    for seed in range(30):
        m = run_episode(env, agent, seed=seed).metrics
        assert not (m["unsafe"] or m["collision"] or m["cav_responsible"]), seed
        assert np.isfinite(m["travel_time"]), seed  # SUMO's driver waiting for the CAV: no deadlock


def test_yield_options_are_checked():
    with pytest.raises(ValueError, match="yield_gap"):
        YieldConfig(yield_gap=-1.0)
    with pytest.raises(ValueError, match="patience"):
        YieldConfig(patience=float("nan"))
