"""The safety shield (agents/shield.py): its check, its guarantee, and the near misses it removes."""

import gymnasium as gym
import numpy as np
import pytest

import merge_env  # noqa: F401  (registers the env)
from agents import load_agent
from agents.shield import SafetyShield, ShieldConfig
from merge_env.config import MergeRampConfig
from merge_env.scenario import Scenario
from train.rollouts import RolloutHooks, run_vectorised

# A yielding HDV (it barely cares for its speed) that stops 8 m short of the conflict point while
# the paper's MPC, knowing it exactly, crosses: 8.06 m at the closest approach.
HDV_STOPS = {"state": (2.0, 10.0, 10.0, 14.0), "driver": {"w1": 0.1, "w2": 0.01, "w3": 1e3, "v_ref": 12.0}}


def _episode(agent_name: str, seed=None, options=None, rho=1.0) -> tuple[dict, list[dict]]:
    env = gym.make("merge_env:MergeRamp-v0").unwrapped
    agent = load_agent(agent_name, env=env, rho=rho)
    obs, _ = env.reset(seed=seed, options=options)
    infos, start = [], True
    while True:
        action, _ = agent.predict(obs, episode_start=np.array([start]))
        start = False
        obs, _, terminated, truncated, info = env.step(action)
        infos.append(dict(agent.last_info))
        if terminated or truncated:
            return info, infos


@pytest.mark.parametrize("agent", ["mpc-oracle", "mpc-cv", "impc-ais-safe"])
def test_hand_built_hdv_stopped_case_is_safe(agent):
    plain, _ = _episode("mpc-oracle", options=HDV_STOPS)
    assert plain["unsafe"] and plain["min_conflict_distance"] < 8.1  # the case is what it claims to be
    shielded, _ = _episode(agent + "-shielded", options=HDV_STOPS)
    assert not shielded["unsafe"] and np.isfinite(shielded["travel_time"])


def test_seed_951_near_miss_is_safe_at_h10():
    plain, _ = _episode("mpc-oracle", seed=951)
    shielded, infos = _episode("mpc-oracle-shielded", seed=951)
    assert plain["unsafe"] and plain["min_conflict_distance"] > 9.99
    assert not shielded["unsafe"] and np.isfinite(shielded["travel_time"])
    # the oracle's hypothesis is the true driver: a verified plan exists at every step
    assert all(i["shield_verified"][0] for i in infos)


@pytest.mark.slow
def test_oracle_shield_keeps_a_verified_plan_at_every_step():
    """The guarantee's induction: verified at the first step, verified at every step, never unsafe."""
    verified_always = []

    class Hooks(RolloutHooks):
        def on_start(self, agent, slots, owner):
            self.agent = agent

        def on_step(self, owner, observations, info):
            verified_always.append(self.agent.last_info["shield_verified"][owner >= 0].all())

    hooks = Hooks()
    results = run_vectorised(
        lambda env: load_agent("mpc-oracle-shielded", env=env, rho=0.6),
        range(400, 700),
        MergeRampConfig(),
        n_envs=100,
        progress=False,
        hooks=hooks,
    )
    assert all(verified_always)
    assert not any(r["unsafe"] for r in results)
    assert all(np.isfinite(r["travel_time"]) for r in results)


def test_check_accepts_waiting_short_of_the_band_and_refuses_crossing_a_stopped_hdv():
    scenario = Scenario(MergeRampConfig())
    shield = SafetyShield(scenario, hypotheses=None, config=ShieldConfig(window=30))
    # HDV standing at 63 m (inside the band), CAV at 40 m: braking now stops short of 60 m, but
    # then the CAV waits for ever; crossing at full speed comes within 7 m.
    stopped = np.array([[40.0, 8.0, 0.0, 63.0, 0.0, 0.0]])
    impatient = np.array([0.01, 100.0, 1e3, 16.0]).reshape(4, 1, 1)  # the aggressive preset
    brake, full = np.full((1, 1, 30), -3.0), np.full((1, 1, 30), 2.0)
    worst, live, safe = shield.check(stopped, impatient, np.concatenate([brake, full], axis=1))
    assert worst[0, 1] < 10.0  # crossing past an HDV 7 m from the conflict point
    # an HDV content to stand (v_ref = 0): waiting is safe, but not live
    standing = np.array([0.01, 100.0, 1e3, 0.0]).reshape(4, 1, 1)
    worst, live, safe = shield.check(stopped, standing, brake)
    assert safe[0, 0] and not live[0, 0] and worst[0, 0] >= 10.0
    # a moving HDV leaves the band, and the CAV waits for it: verified
    moving = np.array([[30.0, 8.0, 0.0, 50.0, 12.0, 0.0]])
    worst, live, safe = shield.check(moving, impatient, brake)
    assert live[0, 0] and safe[0, 0] and worst[0, 0] >= 10.0


class _Fixed:
    """Hypotheses that are one known state and driver."""

    def __init__(self, state, driver):
        self.state, self.driver = np.array([state], float), np.reshape(driver, (4, 1, 1)).astype(float)

    def reset(self, observations, mask):
        pass

    def update(self, observations):
        pass

    def states(self, observations):
        return self.state

    def drivers(self):
        return self.driver


def test_shifted_plan_is_the_fallback_when_nothing_is_live():
    """An HDV content to stand in the band: no candidate is live, waiting is safe: the shield brakes."""
    hypotheses = _Fixed([40.0, 8.0, 0.0, 63.0, 0.0, 0.0], [0.01, 100.0, 1e3, 0.0])
    shield = SafetyShield(Scenario(MergeRampConfig()), hypotheses)
    shield.observe(hypotheses.state, np.array([True]))  # the plan kept so far: braking
    action = shield.filter(hypotheses.state, np.full((1, 10), 2.0))  # the MPC would cross
    assert action[0] == -3.0
    assert shield.last_info["shield_fallback"][0] and shield.last_info["shield_verified"][0]
    assert shield.last_info["shield_worst_distance"][0] >= 10.0


def test_stopping_distance_is_invariant_along_braking():
    from merge_env.dynamics import bounded_step, stopping_distance

    z, v = np.zeros(141), np.linspace(0.0, 14.0, 141)
    line = z + stopping_distance(v, -3.0, 0.2)
    for _ in range(30):
        z, v, _ = bounded_step(z, v, -3.0, -3.0, 2.0, 0.0, 14.0, 0.2)
        np.testing.assert_allclose(z + stopping_distance(v, -3.0, 0.2), line, atol=1e-9)
    assert np.all(v == 0) and np.all(line >= v**2 / 6)


def test_config_and_option_errors():
    with pytest.raises(ValueError, match="window"):
        ShieldConfig(window=0)
    with pytest.raises(ValueError, match="margin"):
        ShieldConfig(margin=float("nan"))
    with pytest.raises(ValueError, match="shorter than the MPC's horizon"):
        load_agent("mpc-cv", config=MergeRampConfig(), shield=ShieldConfig(window=5)).predict(
            np.array([1.0, 10.0, 0.0, 5.0, 10.0, 0.0], np.float32)
        )
    with pytest.raises(ValueError, match="shield must be"):
        load_agent("mpc-cv", config=MergeRampConfig(), shield="yes")


def test_prefer_takes_an_action_it_can_brake_from_and_refuses_one_it_cannot():
    scenario = Scenario(MergeRampConfig())
    # far from the zone, an HDV driving on: the CAV may speed up, since it can still brake after
    far = _Fixed([10.0, 10.0, 0.0, 30.0, 12.0, 0.0], [1.0, 1.0, 1e3, 14.0])
    shield = SafetyShield(scenario, far)
    shield.observe(far.state, np.array([True]))
    assert shield.filter(far.state, np.full((1, 10), -3.0))[0] == -3.0
    assert shield.prefer(far.state, np.array([2.0]), np.array([0])).tolist() == [True]
    assert shield._plan[0, 0] == 2.0 and np.all(shield._plan[0, 1:] == -3.0)  # the next step's fallback: braking
    assert shield.last_info["shield_preferred"][0] and shield.last_info["shield_verified"][0]
    # close to the zone beside an HDV that presses on: speeding up leaves no stop short of it
    close = _Fixed([50.0, 12.0, 0.0, 52.0, 12.0, 0.0], [0.01, 100.0, 1e3, 16.0])
    shield = SafetyShield(scenario, close)
    shield.observe(close.state, np.array([True]))
    braking = shield.filter(close.state, np.full((1, 10), -3.0))
    assert shield.prefer(close.state, np.array([2.0]), np.array([0])).tolist() == [False]
    assert not shield.last_info["shield_preferred"][0] and shield._plan[0, 0] == braking[0]
