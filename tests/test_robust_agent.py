"""The recommended agent, impc-ais-robust: the posterior shield while the driver fits it, the
guarded fallback once its mismatch test fires, and never the CAV's fault against any family."""

from __future__ import annotations

import numpy as np
import pytest

from agents import load_agent
from agents.robust import RobustAgent
from evaluate.benchmark import driver_setting
from evaluate.mismatch import measure
from train.rollouts import run_vectorised


def outcomes(driver, episodes: int = 60, agent: str = "impc-ais-robust") -> list[dict]:
    config = driver_setting(driver)[1]
    return run_vectorised(lambda env: load_agent(agent, env=env), range(episodes), config, progress=False)


@pytest.mark.slow
@pytest.mark.parametrize(
    "driver, agent",
    [(d, "impc-ais-robust") for d in ("irl", "idm", "replay", "replay-reactive")]
    + [(d, "impc-ais-robust-paced") for d in ("irl", "idm")],
)
def test_seeded_episodes_are_safe_against_each_family(driver, agent):
    records = outcomes(driver, agent=agent)
    assert not any(r["collision"] or r["cav_responsible"] for r in records)
    assert np.mean([r["unsafe"] for r in records]) <= 0.01
    assert all(np.isfinite(r["travel_time"]) for r in records)  # nobody waits for ever


@pytest.mark.slow
def test_mismatch_fires_on_idm_drivers_and_stays_quiet_on_irl_ones():
    # 1000 episodes each (docs/results/robust/mismatch.json): 65.4 % of IDM drivers flagged, nine
    # in ten of them within 24 steps; 1 IRL driver in 1000
    idm, irl = measure("idm", 60), measure("irl", 60)
    assert idm["flagged_pct"] >= 40 and idm["step"]["p90"] <= 30
    assert irl["flagged"] <= 1


def test_the_fallback_is_guarded_and_the_shield_is_required():
    agent = load_agent("impc-ais-robust")
    assert isinstance(agent, RobustAgent) and not agent.pace and load_agent("impc-ais-robust-paced").pace
    with pytest.raises(ValueError, match="shielded by the posterior"):
        RobustAgent(load_agent("impc-ais-safe"), agent.fallback, agent.guard)
    with pytest.raises(ValueError, match="mismatch_steps"):
        load_agent("impc-ais-robust", mismatch_steps=-1)


@pytest.mark.slow
def test_a_commitment_the_posterior_allows_is_refused_while_the_ramp_vehicle_cannot_stop():
    # SUMO drivers that cruise as an IRL driver would, then yield late: the shield's particles let
    # the CAV commit while the ramp vehicle could not stop, before the mismatch test fired (the
    # paper-size run at rho = 0.6 found these); the guard on every action refuses it
    pytest.importorskip("libsumo")
    import gymnasium as gym

    from train.rollouts import run_episode

    env = gym.make("MergeRampSumo-v0")
    seeds = (107, 1398, 2579)
    shielded = load_agent("impc-ais-safe-shielded", env=env, rho=0.6, model="families")
    assert any(run_episode(env, shielded, seed=s).metrics["cav_responsible"] for s in seeds)  # the yardstick
    for name in ("impc-ais-robust", "impc-ais-robust-paced"):
        robust = load_agent(name, env=env, rho=0.6)
        for seed in seeds:
            m = run_episode(env, robust, seed=seed).metrics
            assert not (m["cav_responsible"] or m["unsafe"]), (name, seed)
