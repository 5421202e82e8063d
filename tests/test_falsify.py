"""The falsifier: it finds a planted unsafe corner, resumes, and repeats itself for a seed."""

import json

import numpy as np
import pytest

from agents import Agent, register_agent, unregister_agent
from agents.env_view import config_of
from evaluate.falsify import falsify


class PlantedCorner(Agent):
    """Brakes to a stop short of the conflict (safe), except for episodes that start with the HDV
    close to the start of its ramp and fast, where it drives at the conflict: the more so the
    deeper the start lies in that corner, so that the corner is small but can be climbed into."""

    def act(self, observations, episode_start):
        if not hasattr(self, "_first") or len(self._first) != len(observations):
            self._first = observations.copy()
        self._first[episode_start] = observations[episode_start]
        z2, v2 = self._first[:, 3], self._first[:, 4]
        boldness = 1.0 / (1.0 + np.exp(-3.0 * (v2 - 12.5))) / (1.0 + np.exp(2.0 * (z2 - 3.0)))
        return -3.0 + 5.0 * boldness


def _planted(env=None, config=None):
    return PlantedCorner(config_of(env, config))


@pytest.fixture
def planted():
    register_agent("planted-corner", _planted, in_benchmark=False)
    yield "planted-corner"
    unregister_agent("planted-corner")


@pytest.mark.slow
def test_the_falsifier_finds_the_planted_corner_and_random_sampling_does_worse(tmp_path, planted):
    s = falsify(planted, budget=480, seed=3, out=tmp_path / "a", population=24, progress=False)
    _, _, z2, v2 = s["worst"][0]["options"]["state"]
    assert s["worst"][0]["metrics"]["unsafe"] and z2 < 5.0 and v2 > 11.5
    assert s["cma"]["unsafe_found"] > 3 * max(s["random"]["unsafe_found"], 1)
    assert (tmp_path / "a" / "progress.png").stat().st_size > 10_000
    assert (tmp_path / "a" / "worst_episode.png").stat().st_size > 10_000


def test_a_fixed_seed_gives_the_same_worst_case_twice_and_a_rerun_resumes(tmp_path):
    first = falsify("idm", budget=96, seed=5, out=tmp_path / "a", progress=False)
    second = falsify("idm", budget=96, seed=5, out=tmp_path / "b", progress=False)
    assert first["worst"] == second["worst"]
    cache = json.loads((tmp_path / "a" / "evaluations.json").read_text())
    assert len(cache["batches"]) == 2 * 96 // 32
    again = falsify("idm", budget=96, seed=5, out=tmp_path / "a", progress=False)  # replays the cache
    assert again["worst"] == first["worst"]


def test_random_budget_zero_runs_cma_es_alone(tmp_path):
    s = falsify("idm", budget=64, seed=5, out=tmp_path, progress=False, random_budget=0)
    assert s["cma"]["episodes"] == 64 and s["random"]["episodes"] == 0
    assert s["random"]["best_distance"] is None and s["random"]["unsafe_found"] == 0
    cache = json.loads((tmp_path / "evaluations.json").read_text())
    assert sorted(cache["batches"]) == ["cma-0", "cma-1"]
    with pytest.raises(ValueError, match="random_budget"):
        falsify("idm", budget=64, out=tmp_path / "x", progress=False, random_budget=5)


def test_another_search_in_the_same_directory_is_refused_not_replaced(tmp_path):
    falsify("idm", budget=32, seed=5, out=tmp_path, progress=False, random_budget=0)
    saved = (tmp_path / "evaluations.json").read_bytes()
    with pytest.raises(ValueError, match="holds a search with another agent, options, seed or population"):
        falsify("constant-speed", budget=32, seed=5, out=tmp_path, progress=False, random_budget=0)
    assert (tmp_path / "evaluations.json").read_bytes() == saved
