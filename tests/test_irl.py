"""Maximum-entropy IRL: the exact partition function, recovery of synthetic drivers, online updates."""

import numpy as np
import pytest
from scipy.integrate import quad

from agents.predictors import IRLPredictor
from merge_env.config import default_config
from train.irl import MaxEntIRL, Transitions, driver_to_lam
from train.irl_recovery import observe_drivers

IRL = MaxEntIRL.for_hdv(default_config())


def _random_steps(n: int, seed: int) -> Transitions:
    rng = np.random.default_rng(seed)
    z, v = rng.uniform(30, 75, n), rng.uniform(0.5, 15, n)
    z1, v1 = rng.uniform(40, 75, n), rng.uniform(5, 14, n)
    return Transitions(*(x[:, None] for x in (z, v, z1, v1, np.zeros(n))), valid=np.ones((n, 1), bool))


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")  # quad's own round-off notes
def test_partition_function_matches_brute_force_integration():
    t = _random_steps(40, seed=0)
    rng = np.random.default_rng(1)
    lam = driver_to_lam(
        10 ** rng.uniform(-2, 2, 40),
        10 ** rng.uniform(-2, 2, 40),
        rng.uniform(10, 16, 40),
        10 ** rng.uniform(-1, 3, 40),
    )
    log_z = IRL.log_partition(lam, t, moments=False)[0][:, 0]
    lo, hi = IRL.model.feasible_interval(t.v[:, 0])
    for i in range(40):
        ti = Transitions(*(x[i, 0] for x in t[:5]), valid=True)

        def cost(u, ti=ti, lam_i=lam[i]):
            return IRL.features(np.asarray(u, float), ti).T @ lam_i

        grid = np.linspace(lo[i], hi[i], 200_001)
        mode = grid[np.argmin(cost(grid))]
        ref = cost(mode)
        # adaptive quadrature, told where the peak is
        mass = quad(
            lambda u, cost=cost, ref=ref: np.exp(-(cost(u) - ref)),
            lo[i],
            hi[i],
            points=[mode],
            epsabs=0,
            epsrel=1e-10,
            limit=1000,
        )[0]
        assert log_z[i] == pytest.approx(np.log(mass) - ref, abs=1e-6), i


def test_gradient_is_observed_minus_expected_features():
    t = _random_steps(5, seed=2)
    t = t._replace(u=np.full((5, 1), 0.3))
    lam = driver_to_lam(np.full(5, 0.5), np.full(5, 2.0), np.full(5, 12.0), np.full(5, 3.0))
    _, grad, _ = IRL.negative_log_likelihood(lam, t)
    h = 1e-6
    for j in range(4):
        e = np.zeros(4)
        e[j] = h * max(1.0, abs(lam[0, j]))
        numeric = (
            IRL.negative_log_likelihood(lam + e, t, False)[0] - IRL.negative_log_likelihood(lam - e, t, False)[0]
        ) / (2 * e[j])
        np.testing.assert_allclose(grad[:, j], numeric, rtol=1e-4, atol=1e-6)


def test_offline_irl_recovers_identifiable_drivers():
    states, valid, truth, _ = observe_drivers(20, seed=7)
    est = IRL.fit(Transitions.from_states(states, valid))
    errors = np.abs(
        np.stack(
            [np.log10(est.w1) - np.log10(truth[0]), np.log10(est.w2) - np.log10(truth[1]), est.v_ref - truth[3]], axis=1
        )
    )
    assert est.identifiable.mean() >= 0.7
    for k, tolerance in enumerate((0.3, 0.3, 1.0)):  # log10 units, log10 units, m/s
        ok = est.identifiable[:, k]
        assert np.median(errors[ok, k]) <= 0.05
        assert np.mean(errors[ok, k] <= tolerance) >= 0.9


def test_the_online_estimate_improves_on_the_prior():
    states, _valid, truth, scenario = observe_drivers(8, seed=3, steps=60)
    online = IRLPredictor(scenario)
    online.reset(states[:, 0], np.ones(8, bool))
    prior = _point(online)
    for t in range(40):
        online.reset(states[:, t], np.zeros(8, bool))
        online.update(states[:, t])
    s = states[:, 40:60]
    args = (s[..., 3], s[..., 4], s[..., 0], s[..., 1])
    true = scenario.hdv.action(*args, *(x[:, None] for x in truth))

    def rms(d):  # per driver; a driver whose actions sat at a bound stays unidentified, so the median
        return np.sqrt(np.mean((scenario.hdv.action(*args, *(x[:, None] for x in d)) - true) ** 2, axis=1))

    assert np.median(rms(_point(online))) < 0.1 * np.median(rms(prior))


def _point(predictor):
    style = predictor.posterior.x.mean(axis=1, keepdims=True)
    return np.stack([d[:, 0] for d in predictor.posterior.drivers_of(style)])
