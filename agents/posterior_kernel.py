"""The posterior's tempering, resampling and Metropolis moves compiled with numba, one episode at
a time, step for step the numpy methods of :class:`~agents.bayes.DriverPosterior` (which stay
the reference, ``DriverPosterior(..., compiled=False)``).

Each episode's particles ``x`` (K, 3) are updated in place from its history ``h`` (5, T: z, v,
z_other, v_other, u of each observation) with its own generator, drawing what the numpy method
draws in the same order and summing in the same order (numpy's pairwise order where the
reference sums with ``sum``), so that both give the same particles bit for bit.  The driver's
action is the project's own :func:`merge_env.driver.action`, compiled through
:mod:`merge_env.compiled`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import register_jitable

import merge_env.backend
import merge_env.cubic
import merge_env.dynamics
from merge_env import compiled, driver
from merge_env.compiled import DriverParams, numba_backend

compiled.drop_stale_cache(
    __file__, compiled.sources_of(merge_env.backend, merge_env.cubic, merge_env.dynamics, driver, compiled)
)

_JIT = dict(cache=True, error_model="numpy")
# Helpers that take the back-end are compiled into their callers (register_jitable), not cached
# on their own: numba cannot pickle a signature that holds function types.
_LOG10 = math.log(10.0)


@njit(**_JIT)
def _model(p):
    return DriverParams(p[0], p[1], p[2], p[3], p[4], p[5], p[6])


@register_jitable
def _particle_loglik(m, xp, x, h, count, beta, w3, sigma):
    """One particle's log-likelihood of the ``count`` observations, the newest weighted by ``beta``."""
    w1, w2, v_ref = 10.0 ** x[0], 10.0 ** x[1], x[2]
    total = 0.0
    for t in range(count):
        r = (h[4, t] - driver.action(m, h[0, t], h[1, t], h[2, t], h[3, t], w1, w2, w3, v_ref, xp)) / sigma
        term = -0.5 * r * r
        total += beta * term if t == count - 1 else term
    return total


@register_jitable
def _loglik(m, xp, x, h, count, beta, w3, sigma, out):
    """Each particle's log-likelihood (K,) of the ``count`` observations."""
    for k in range(x.shape[0]):
        out[k] = _particle_loglik(m, xp, x[k], h, count, beta, w3, sigma)


@njit(**_JIT)
def log_likelihoods(params, x, h, count, beta, w3, sigma):
    """Each particle's log-likelihood (K,) of one episode's ``count`` observations in ``h``, the
    newest weighted by ``beta``: what the moves target (for tests and benchmarks)."""
    out = np.empty(x.shape[0])
    _loglik(_model(params), numba_backend(), x, h, count, beta, w3, sigma, out)
    return out


@njit(**_JIT)
def _numpy_sum(a):
    """``a.sum()`` in numpy's own order (pairwise, eight accumulators in blocks of up to 128), so
    that the kernel rounds as the reference does."""
    n = len(a)
    if n < 8:
        total = 0.0
        for v in a:
            total += v
        return total
    if n > 128:
        half = n // 2
        half -= half % 8
        return _numpy_sum(a[:half]) + _numpy_sum(a[half:])
    r = a[:8].copy()
    i = 8
    while i < n - n % 8:
        r += a[i : i + 8]
        i += 8
    total = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    for v in a[i:]:
        total += v
    return total


@njit(**_JIT)
def _ess(logw):
    w = np.exp(logw - logw.max())
    return _numpy_sum(w) ** 2 / _numpy_sum(w * w)


@njit(**_JIT)
def _exponent_step(logw, loglik, remaining, target):
    """The largest exponent increment, at most ``remaining``, that keeps the ESS at ``target``."""
    if _ess(logw + remaining * loglik) >= target:
        return remaining
    lo, hi = 0.0, remaining
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if _ess(logw + mid * loglik) >= target:
            lo = mid
        else:
            hi = mid
    return max(lo, 1e-12 * remaining)


@njit(**_JIT)
def _systematic(logw, k, rng):
    """Systematic resampling: the indices of ``k`` draws by the log-weights ``logw`` (M,)."""
    w = np.exp(logw - logw.max())
    cdf = np.cumsum(w / _numpy_sum(w))
    u = rng.random()
    picked = np.empty(k, np.int64)
    for j in range(k):
        picked[j] = min(np.searchsorted(cdf, (u + j) / k), len(logw) - 1)
    return picked


@njit(**_JIT)
def resample(x, logw, pool, rng):
    """``x`` (K, 3) drawn from ``pool`` (M, 3) by the log-weights ``logw`` (M,), in place."""
    picked = _systematic(logw, x.shape[0], rng)
    for j in range(x.shape[0]):
        x[j] = pool[picked[j]]


@njit(**_JIT)
def _cholesky3(a):
    """The lower Cholesky factor of a 3 x 3 symmetric positive-definite matrix."""
    lo = np.zeros((3, 3))
    for i in range(3):
        for j in range(i + 1):
            s = a[i, j]
            for q in range(j):
                s -= lo[i, q] * lo[j, q]
            lo[i, j] = math.sqrt(s) if i == j else s / lo[j, j]
    return lo


@njit(**_JIT)
def _to_lam(x):
    w2 = 10.0 ** x[1]
    return np.array([10.0 ** x[0], w2, w2 * x[2]])


@njit(**_JIT)
def _from_lam(y):
    w1 = y[0] if y[0] > 0 else np.nan
    w2 = y[1] if y[1] > 0 else np.nan
    return np.array([math.log10(w1), math.log10(w2), y[2] / w2])


@register_jitable
def _walk(m, xp, x, current, h, count, beta, lows, highs, w3, sigma, in_lam, scale, rng):
    """One random-walk Metropolis step of every particle, in ``x`` or in ``lam``; returns the
    adapted ``scale``."""
    k = x.shape[0]
    y = np.empty((k, 3))
    for j in range(k):
        y[j] = _to_lam(x[j]) if in_lam else x[j]
    mean = np.zeros(3)
    for j in range(k):
        mean += y[j]
    mean /= k
    cov = np.zeros((3, 3))
    for j in range(k):
        d = y[j] - mean
        for a in range(3):
            for b in range(3):
                cov[a, b] += d[a] * d[b]
    cov /= k
    for a in range(3):
        if in_lam:
            spread = 0.0
            for j in range(k):
                spread += abs(y[j, a])
            floor = (1e-6 * (spread / k)) ** 2 + 1e-300
        else:
            floor = (1e-6 * (highs[a] - lows[a])) ** 2 + 1e-300
        cov[a, a] += floor
    chol = _cholesky3(cov)
    noise = rng.standard_normal((k, 3))
    u = rng.random(k)
    accepted = 0
    for j in range(k):
        y_new = np.empty(3)
        for a in range(3):  # by hand: numba's matrix products need scipy, not a dependency
            s = 0.0
            for b in range(3):
                s += chol[a, b] * noise[j, b]
            y_new[a] = y[j, a] + scale * s
        x_new = _from_lam(y_new) if in_lam else y_new
        inside = True
        for a in range(3):
            inside &= lows[a] <= x_new[a] <= highs[a]  # NaN (a weight <= 0) is outside
        if not inside:
            continue
        proposed = _particle_loglik(m, xp, x_new, h, count, beta, w3, sigma)
        log_ratio = proposed - current[j]
        if in_lam:  # the Hastings ratio carries the Jacobian of the map back to x
            log_ratio += _LOG10 * (x[j, 0] + 2.0 * x[j, 1]) - _LOG10 * (x_new[0] + 2.0 * x_new[1])
        if math.log(u[j]) < log_ratio:
            x[j], current[j] = x_new, proposed
            accepted += 1
    rate = accepted / k
    return scale * (1.3 if rate > 0.35 else 0.6 if rate < 0.15 else 1.0)


@register_jitable
def _moves(m, xp, x, current, h, count, beta, lows, highs, w3, sigma, moves, rng):
    """``moves`` rounds of Metropolis moves of the particles ``x`` (K, 3) whose log-likelihoods
    are ``current`` (K,), both updated in place."""
    scale_x = scale_lam = 2.38 / math.sqrt(3.0)
    for _ in range(moves):
        scale_x = _walk(m, xp, x, current, h, count, beta, lows, highs, w3, sigma, False, scale_x, rng)
        scale_lam = _walk(m, xp, x, current, h, count, beta, lows, highs, w3, sigma, True, scale_lam, rng)


@njit(**_JIT)
def metropolis(params, x, h, count, beta, lows, highs, w3, sigma, moves, rng):
    """``moves`` rounds of Metropolis moves of one episode's particles ``x`` (K, 3), in place,
    the target its ``count`` observations in ``h`` (the newest weighted by ``beta``)."""
    m, xp = _model(params), numba_backend()
    current = np.empty(x.shape[0])
    _loglik(m, xp, x, h, count, beta, w3, sigma, current)
    _moves(m, xp, x, current, h, count, beta, lows, highs, w3, sigma, moves, rng)


@njit(**_JIT)
def temper(params, x, h, count, lows, highs, w3, sigma, target, max_levels, moves, rng):
    """Bring one episode's newest observation in, its exponent from 0 to 1 (tempering levels
    that keep the ESS at ``target``, each resampled and, where informative, moved); returns the
    levels taken."""
    m, xp = _model(params), numba_backend()
    k = x.shape[0]
    beta = 0.0
    logw = np.zeros(k)
    new = np.empty(k)
    last = h[:, count - 1 : count]
    current = np.empty(k)
    for level in range(max_levels):
        _loglik(m, xp, x, last, 1, 1.0, w3, sigma, new)
        remaining = 1.0 - beta
        step = remaining if level == max_levels - 1 else _exponent_step(logw, new, remaining, target)
        beta = 1.0 if step >= remaining else beta + step
        logw += step * new
        # An observation that every particle fits equally tells nothing new: no moves needed.
        informative = _ess(logw) < 0.99 * k
        resample(x, logw, x.copy(), rng)
        logw[:] = 0.0
        if informative:
            _loglik(m, xp, x, h, count, beta, w3, sigma, current)
            _moves(m, xp, x, current, h, count, beta, lows, highs, w3, sigma, moves, rng)
        if beta >= 1.0:
            return level + 1
    return max_levels
