"""The compiled posterior (agents/posterior_kernel.py) against its numpy reference, and the
freshness of numba's disk cache."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from agents import posterior_kernel
from agents.bayes import DriverPosterior, PosteriorConfig
from merge_env import MergeRampVectorEnv
from merge_env.compiled import driver_params, drop_stale_cache
from merge_env.config import default_config
from merge_env.scenario import Scenario

CONFIG = default_config()
SCENARIO = Scenario(CONFIG)
SHIELD_LIKE = PosteriorConfig(particles=16, moves=1)


def _posteriors(n: int, steps: int, seed: int):
    """A numpy and a compiled posterior fed the same ``steps`` observations of ``n`` IRL drivers
    (the CAV's actions random), with the largest particle difference after each step."""
    env = MergeRampVectorEnv(n)
    obs, _ = env.reset(seed=seed)
    posts = [
        DriverPosterior(SCENARIO.hdv, CONFIG.driver_distribution, n, dataclasses.replace(SHIELD_LIKE, compiled=c))
        for c in (False, True)
    ]
    for p in posts:
        p.reset(np.ones(n, bool), [(seed, i) for i in range(n)])
    rng = np.random.default_rng(seed)
    gaps = []
    for _ in range(steps):
        new, *_ = env.step(rng.uniform(-1.0, 1.0, n))
        for p in posts:
            p.observe(obs[:, 3], obs[:, 4], obs[:, 0], obs[:, 1], new[:, 5], np.ones(n, bool))
        gaps.append(np.abs(posts[0].x - posts[1].x).max())
        obs = new
    return posts, gaps


def test_compiled_likelihoods_equal_the_numpy_reference():
    (reference, _), _ = _posteriors(12, 15, seed=5)
    rng = np.random.default_rng(0)
    x = reference.lows + (reference.highs - reference.lows) * rng.random((12, 64, 3))
    reference._beta[:] = rng.random(12)  # the newest observation part-way tempered in
    expected = reference._log_likelihoods(np.arange(12), x)
    params = np.array(driver_params(reference.model))
    for i in range(12):
        h = reference._history[:, i, : reference._count[i]].copy()
        mine = posterior_kernel.log_likelihoods(
            params, x[i], h, reference._count[i], reference._beta[i], reference.prior.w3, SHIELD_LIKE.action_noise
        )
        np.testing.assert_array_equal(mine, expected[i])  # the same sums in the same order


def test_compiled_posterior_gives_its_numpy_reference_bit_for_bit():
    # Both draw the same numbers in the same order and round alike (sums in the same order), so
    # the sampler's accept and resample decisions, which would magnify any rounding, agree.
    (reference, compiled), gaps = _posteriors(16, 30, seed=3)
    assert max(gaps) == 0.0, gaps
    assert reference.levels == compiled.levels
    assert all(a.random() == b.random() for a, b in zip(reference._rngs, compiled._rngs))


@pytest.mark.parametrize("source_changes", [False, True])
def test_a_kernel_cache_is_dropped_when_a_source_it_compiles_from_changes(tmp_path, source_changes):
    kernel, source = tmp_path / "kernel.py", tmp_path / "equations.py"
    kernel.write_text("# kernel\n")
    source.write_text("# equations\n")
    cache = tmp_path / "__pycache__"
    drop_stale_cache(str(kernel), [str(source)])  # first sight: stamps the sources
    cached = cache / "kernel.solve-10.py311.nbi"
    cached.write_text("index")
    other = cache / "equations.f-3.py311.nbi"  # another module's cache: never touched
    other.write_text("index")
    if source_changes:
        source.write_text("# equations, edited\n")
    drop_stale_cache(str(kernel), [str(source)])
    assert cached.exists() is not source_changes
    assert other.exists()


def test_compiled_posterior_loads_from_the_disk_cache_in_a_fresh_process():
    _posteriors(2, 3, seed=0)  # compiled or cached now
    probe = (
        "import sys; sys.path.insert(0, 'tests'); import test_posterior_kernel as t; t._posteriors(2, 3, 0);"
        "s = t.posterior_kernel.temper.stats; print(sum(s.cache_hits.values()), sum(s.cache_misses.values()))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.split()[-2:] == ["1", "0"]


def test_a_nan_log_likelihood_stays_nan_as_in_the_reference():
    # The kernel's early rejection ends sums only for Metropolis proposals: a whole sum keeps a NaN.
    (reference, _), _ = _posteriors(2, 4, seed=7)
    h = reference._history[:, 0, : reference._count[0]].copy()
    h[4, 1] = np.nan  # an observed action the likelihood cannot weigh
    params = np.array(driver_params(reference.model))
    sums = posterior_kernel.log_likelihoods(
        params, reference.x[0], h, len(h[0]), 1.0, reference.prior.w3, SHIELD_LIKE.action_noise
    )
    assert np.isnan(sums).all()


def test_a_reordered_posterior_goes_on_as_its_episodes_would_have():
    # the traffic MPC moves each partner's posterior with it as partners change rank
    n, seed = 4, 9
    env = MergeRampVectorEnv(n)
    obs, _ = env.reset(seed=seed)
    posts = [DriverPosterior(SCENARIO.hdv, CONFIG.driver_distribution, n, SHIELD_LIKE) for _ in range(2)]
    for p in posts:
        p.reset(np.ones(n, bool), [(seed, i) for i in range(n)])
    rng, order = np.random.default_rng(seed), np.array([2, 0, 3, 1])
    for step in range(12):
        new, *_ = env.step(rng.uniform(-1.0, 1.0, n))
        if step == 6:
            posts[1].reorder(order)
        rows = order if step >= 6 else np.arange(n)
        posts[0].observe(obs[:, 3], obs[:, 4], obs[:, 0], obs[:, 1], new[:, 5], np.ones(n, bool))
        o, u = obs[rows], new[rows, 5]
        posts[1].observe(o[:, 3], o[:, 4], o[:, 0], o[:, 1], u, np.ones(n, bool))
        obs = new
    np.testing.assert_array_equal(posts[1].x, posts[0].x[order])
    np.testing.assert_array_equal(posts[1].mismatch, posts[0].mismatch[order])
