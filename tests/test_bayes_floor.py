"""The posterior over a driver's style, and the Bayes floor built on it."""

import numpy as np
import pytest

from agents.ais_model import make_config
from agents.bayes import DriverPosterior, PosteriorConfig
from evaluate.bayes_floor import bayes_floor
from merge_env.config import default_config
from merge_env.driver import DriverDistribution, DriverModel
from train.ais_training import episode_batch, split_indices
from train.dataset import load_dataset
from train.generate import GenerationSpec, generate

CONFIG = default_config()
MODEL = DriverModel.for_hdv(CONFIG)


@pytest.fixture(scope="module")
def exploratory(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "exploratory"
    generate(GenerationSpec("exploratory", 300, seed=12), out, progress=False)
    return load_dataset(out)


def _floor_errors(data, episodes, **kwargs):
    f = bayes_floor(data, episodes, 10, progress=False, **kwargs)
    batch = episode_batch(data, episodes, make_config("paper"))
    targets, mask = batch.targets.double().numpy(), batch.mask.numpy() > 0
    t = mask.shape[1]
    assert np.array_equal(f.mask[:, :t], mask)
    return f.mean[:, :t] - targets, f.variance[:, :t], mask


def test_a_prior_on_one_driver_gives_a_floor_of_zero(exploratory):
    episodes = split_indices(exploratory, "test")[:20]
    for e in episodes:  # every episode's own driver is the whole prior
        w1, w2, _, v_ref = exploratory.episode(int(e))["driver"]
        point = DriverDistribution(log10_w1=(np.log10(w1),) * 2, log10_w2=(np.log10(w2),) * 2, v_ref=(v_ref,) * 2)
        error, variance, mask = _floor_errors(
            exploratory, np.array([e]), prior=point, config=PosteriorConfig(particles=8)
        )
        assert np.sqrt(np.mean(error[mask] ** 2)) < 1e-4  # float32 observations, nothing more
        assert np.max(variance[mask]) < 1e-12


def _grid_posterior_mean(transitions, sigma, n=41):
    """The posterior mean of the style on a grid, the same likelihood, for comparison."""
    d = CONFIG.driver_distribution
    axes = [np.linspace(lo, hi, n) for lo, hi in zip(d.lows, d.highs)]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    loglik = np.zeros(len(x))
    for z, v, zo, vo, u in transitions:
        a = MODEL.action(z, v, zo, vo, 10 ** x[:, 0], 10 ** x[:, 1], d.w3, x[:, 2])
        loglik += -0.5 * ((u - a) / sigma) ** 2
    w = np.exp(loglik - loglik.max())
    return (w[:, None] * x).sum(0) / w.sum()


def test_the_posterior_matches_a_brute_force_grid():
    d = CONFIG.driver_distribution
    rng = np.random.default_rng(3)
    transitions = []
    z, v, zo, vo = 20.0, 10.0, 25.0, 11.0
    true = (0.3, 8.0, 1e3, 13.0)
    for _ in range(3):
        u = float(MODEL.action(z, v, zo, vo, *true))
        transitions.append((z, v, zo, vo, u))
        z, v = z + 0.2 * v + 0.02 * u, v + 0.2 * u
        zo, vo = zo + 0.2 * vo, vo + rng.uniform(-0.2, 0.2)
    sigma = 0.05  # wide enough for the grid to resolve the posterior
    post = DriverPosterior(MODEL, d, 1, PosteriorConfig(particles=2000, action_noise=sigma, moves=5))
    post.reset(np.ones(1, bool), [7])
    for tr in transitions:
        post.observe(*(np.array([x]) for x in tr), np.ones(1, bool))
    grid = _grid_posterior_mean(transitions, sigma)
    smc = post.x[0].mean(0)
    spread = post.x[0].std(0)
    assert np.all(np.abs(smc - grid) < 0.15 * spread + 0.02 * (np.array(d.highs) - np.array(d.lows))), (smc, grid)


@pytest.mark.slow
def test_the_posterior_is_calibrated(exploratory):
    episodes = split_indices(exploratory, "all")  # 300 episodes, 3000 predictions at t = 0 alone
    error, variance, mask = _floor_errors(exploratory, episodes, config=PosteriorConfig(particles=96))
    later = mask.copy()
    later[:, 0] = False
    for m in (mask, later):
        mse, var = np.mean(error[m] ** 2), np.mean(variance[m])
        assert abs(mse / var - 1.0) < 0.1, (mse, var)


def test_the_posterior_does_not_depend_on_its_batch(exploratory):
    episodes = split_indices(exploratory, "test")[:6]
    together = bayes_floor(exploratory, episodes, 10, PosteriorConfig(particles=32), progress=False, block=6)
    apart = bayes_floor(exploratory, episodes, 10, PosteriorConfig(particles=32), progress=False, block=2)
    np.testing.assert_array_equal(together.mean, apart.mean)
