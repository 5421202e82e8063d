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
    worst, terminal = shield.check(stopped, impatient, np.concatenate([brake, full], axis=1))
    assert worst[0, 1] < 10.0  # crossing past an HDV 7 m from the conflict point
    # a moving HDV leaves the band, and the CAV waits for it: verified
    moving = np.array([[30.0, 8.0, 0.0, 50.0, 12.0, 0.0]])
    worst, terminal = shield.check(moving, impatient, brake)
    assert terminal[0, 0] and worst[0, 0] >= 10.0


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
