"""The closed-form IRL driver against brute force, the back-ends against each other, the presets."""

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from merge_env.backend import SCALAR
from merge_env.config import default_config
from merge_env.driver import PRESETS, Driver, DriverDistribution, DriverModel, preset

MODEL = DriverModel.for_hdv(default_config())


def cost_derivative(u, z, v, zo, vo, w1, w2, w3, v_ref, m=MODEL):
    """dJ/du written directly from the cost (not through the cubic), as the oracle's refinement."""
    c = 0.5 * m.dt**2
    a = (zo + m.dt * vo - m.z_c) ** 2 + m.eps
    q = z + m.dt * v + c * u - m.z_c
    return 2 * w1 * u + 2 * w2 * m.dt * (v + m.dt * u - v_ref) - w3 * 2 * c * q / (a + q * q)


def brute_force(z, v, zo, vo, w1, w2, w3, v_ref, grid=4001, keep=3):
    """Dense grid over the feasible interval, then bisection on dJ/du around the best cells."""
    args = [np.asarray(x, float)[:, None] for x in (z, v, zo, vo, w1, w2, w3, v_ref)]
    lo, hi = MODEL.feasible_interval(args[1][:, 0])
    g = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, grid)[None, :]
    cost = MODEL.cost(g, *args)
    step = (hi - lo) / (grid - 1)
    best_u, best_j = None, None
    for k in np.argsort(cost, axis=1)[:, :keep].T:  # a few candidate basins, for near-ties
        centre = g[np.arange(len(g)), k]
        left = np.maximum(lo, centre - step)
        right = np.minimum(hi, centre + step)
        a, b = left.copy(), right.copy()
        for _ in range(80):
            mid = 0.5 * (a + b)
            pos = cost_derivative(mid, *(x[:, 0] for x in args)) > 0
            b = np.where(pos, mid, b)
            a = np.where(pos, a, mid)
        cands = np.stack([left, right, 0.5 * (a + b)], axis=1)
        jc = MODEL.cost(cands, *args)
        u = cands[np.arange(len(cands)), jc.argmin(1)]
        j = jc.min(1)
        if best_u is None:
            best_u, best_j = u, j
        else:
            better = j < best_j
            best_u, best_j = np.where(better, u, best_u), np.where(better, j, best_j)
    return best_u


def random_states(rng, n):
    z1 = rng.uniform(0, 110, n)
    v1 = rng.uniform(0, 14, n)
    z2 = rng.uniform(0, 110, n)
    v2 = rng.uniform(0, 20, n)
    v2[: n // 4] = rng.uniform(0, 1.0, n // 4)  # feasible interval cut by v2 + dt u >= 0
    w1 = 10 ** rng.uniform(-2, 2, n)
    w2 = 10 ** rng.uniform(-2, 2, n)
    v_ref = rng.uniform(10, 16, n)
    return z2, v2, z1, v1, w1, w2, np.full(n, 1e3), v_ref


def assert_matches_brute_force(args):
    u = MODEL.action(*args)
    ref = brute_force(*args)
    j_u, j_ref = MODEL.cost(u, *args), MODEL.cost(ref, *args)
    # Exact ties between the two local minima have two valid answers; none occur at these seeds
    # in practice, but a tie is told apart from an error by the cost.
    tie = np.abs(j_u - j_ref) <= 1e-12 * np.abs(j_ref)
    assert np.all((np.abs(u - ref) <= 1e-6) | tie), np.max(np.abs(u - ref))
    lo, hi = MODEL.feasible_interval(args[1])
    assert np.all((u >= lo) & (u <= hi))


def test_closed_form_equals_brute_force_on_thousands_of_states():
    assert_matches_brute_force(random_states(np.random.default_rng(0), 5000))


def test_closed_form_near_conflict_point():
    rng = np.random.default_rng(1)
    n = 2000
    args = list(random_states(rng, n))
    args[0] = 70 + rng.normal(0, 3, n)  # HDV near the conflict point
    args[2] = 70 + rng.normal(0, 3, n)  # CAV near it too
    assert_matches_brute_force(tuple(args))


finite = dict(allow_nan=False, allow_infinity=False)


@settings(max_examples=300, deadline=None)
@given(
    z2=st.floats(0, 120, **finite),
    v2=st.one_of(st.floats(0, 1, **finite), st.floats(0, 25, **finite)),
    z1=st.floats(0, 110, **finite),
    v1=st.floats(0, 14, **finite),
    log_w1=st.floats(-2, 2, **finite),
    log_w2=st.floats(-2, 2, **finite),
    v_ref=st.floats(0, 20, **finite),
)
def test_closed_form_property(z2, v2, z1, v1, log_w1, log_w2, v_ref):
    args = tuple(np.array([x]) for x in (z2, v2, z1, v1, 10**log_w1, 10**log_w2, 1e3, v_ref))
    assert_matches_brute_force(args)


def test_scalar_and_numpy_backends_agree_bit_for_bit():
    args = random_states(np.random.default_rng(2), 3000)
    batched = MODEL.action(*args)
    scalar = [MODEL.action(*(float(a[i]) for a in args), xp=SCALAR) for i in range(len(batched))]
    np.testing.assert_array_equal(np.array(scalar), batched)


def test_features_and_cost_are_consistent():
    args = [x[:10] for x in random_states(np.random.default_rng(3), 10)]
    z, v, zo, vo, w1, w2, w3, v_ref = args
    u = np.linspace(-2, 2, 10)
    phi = MODEL.features(u, z, v, zo, vo, v_ref)
    np.testing.assert_allclose(w1 * phi[0] + w2 * phi[1] + w3 * phi[2], MODEL.cost(u, *args))
    np.testing.assert_allclose(phi[0], u**2)
    np.testing.assert_allclose(phi[1], (v + 0.2 * u - v_ref) ** 2)


def cross_against_constant_speed(driver_name):
    env = gym.make("MergeRamp-v0")
    env.reset(seed=0, options={"state": (0.0, 12.0, 0.0, 12.0), "driver": preset(driver_name).to_dict()})
    while True:
        _, _, terminated, truncated, info = env.step(np.array([0.0], np.float32))
        if terminated or truncated:
            return info


def test_aggressive_preset_crosses_first():
    info = cross_against_constant_speed("aggressive")
    assert info["order"] == "hdv_first"
    assert not info["collision"]


def test_conservative_preset_yields_and_keeps_distance():
    info = cross_against_constant_speed("conservative")
    assert info["order"] == "cav_first"
    assert np.isfinite(info["pet"])  # it does cross, second, within the episode
    assert info["min_conflict_distance"] >= 10.0


def test_presets_and_validation():
    assert set(PRESETS) >= {"aggressive", "neutral", "conservative"}
    with pytest.raises(ValueError, match="unknown driver preset"):
        preset("reckless")
    with pytest.raises(ValueError, match="w1"):
        Driver(w1=-1.0, w2=1.0, v_ref=12.0)
    with pytest.raises(ValueError, match="missing"):
        Driver.from_dict({"w1": 1.0})
    d = Driver.from_dict({"w1": 1, "w2": 2, "w3": 1e3, "v_ref": 12})
    assert Driver.from_dict(d.to_dict()) == d


def test_distribution_samples_within_ranges():
    dist = DriverDistribution()
    rng = np.random.default_rng(0)
    drivers = [dist.sample(rng) for _ in range(500)]
    lw1 = np.log10([d.w1 for d in drivers])
    vr = np.array([d.v_ref for d in drivers])
    assert lw1.min() >= -2 and lw1.max() <= 2 and lw1.min() < -1.5 and lw1.max() > 1.5
    assert vr.min() >= 10 and vr.max() <= 16
    assert all(d.w3 == 1e3 for d in drivers)


def test_extreme_real_roots_against_numpy_roots():
    from merge_env.cubic import extreme_real_roots

    rng = np.random.default_rng(4)
    # Cubics from chosen real roots (three real) and from random coefficients (often one).
    r = np.sort(rng.uniform(-50, 50, (500, 3)), axis=1)
    a3 = rng.uniform(1e-4, 2.0, 500)
    three = (a3, -a3 * r.sum(1), a3 * (r[:, 0] * r[:, 1] + r[:, 0] * r[:, 2] + r[:, 1] * r[:, 2]), -a3 * r.prod(1))
    lo, hi = extreme_real_roots(*three)
    np.testing.assert_allclose(lo, r[:, 0], atol=1e-7)
    np.testing.assert_allclose(hi, r[:, 2], atol=1e-7)
    coeffs = rng.normal(0, 1, (500, 4))
    coeffs[:, 0] = np.abs(coeffs[:, 0]) + 0.1
    lo, hi = extreme_real_roots(*coeffs.T)
    for k in range(500):
        roots = np.roots(coeffs[k])
        real = roots[np.abs(roots.imag) < 1e-9].real
        assert lo[k] == pytest.approx(real.min(), abs=1e-8) and hi[k] == pytest.approx(real.max(), abs=1e-8)
