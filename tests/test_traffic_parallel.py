"""Several CAVs as agents: the PettingZoo ParallelEnv of the traffic (the traffic extra)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

pettingzoo = pytest.importorskip("pettingzoo")
from pettingzoo.test import parallel_api_test  # noqa: E402

from merge_env.traffic import parallel_env  # noqa: E402


def test_the_pettingzoo_api_test_passes():
    with warnings.catch_warnings():
        # possible_agents names every CAV an episode could hold; most never arrive
        warnings.filterwarnings("ignore", message="No agents present but not all possible_agents")
        parallel_api_test(parallel_env(penetration=0.3, q_main=1800.0, q_ramp=900.0), num_cycles=300)


def test_arriving_cavs_become_agents_and_each_is_rewarded_as_the_ego():
    env = parallel_env(penetration=0.5, q_main=1800.0, q_ramp=900.0)
    obs, _ = env.reset(seed=1)
    assert env.agents == ["cav_0"] and obs["cav_0"].shape == env.observation_space("cav_0").shape
    seen, finished = {"cav_0"}, {}
    while env.agents:
        obs, rewards, terminated, truncated, infos = env.step({a: np.array([0.5], np.float32) for a in env.agents})
        seen |= set(obs)
        assert all(np.isfinite(r) for r in rewards.values())
        finished |= {a: infos[a] for a in obs if terminated[a] or truncated[a]}
    assert len(seen) > 2  # CAVs arrived and were agents
    assert set(finished) == seen and all("min_conflict_distance" in i for i in finished.values())


def test_the_same_seed_gives_the_same_episode():
    def run(seed):
        env = parallel_env(penetration=0.3)
        env.reset(seed=seed)
        out = []
        while env.agents:
            _, rewards, *_ = env.step({a: np.array([0.2], np.float32) for a in env.agents})
            out.append(sorted((a, float(r)) for a, r in rewards.items()))
        return out

    assert run(4) == run(4) != run(5)


def test_a_missing_action_is_refused_by_name():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="cav_0"):
        env.step({})
