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
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np
from numba import njit
from numba.extending import register_jitable

import merge_env.backend
import merge_env.cubic
import merge_env.dynamics
from merge_env import compiled, driver
from merge_env.compiled import DriverParams, numba_backend, numpy_sum

compiled.drop_stale_cache(
    __file__, compiled.sources_of(merge_env.backend, merge_env.cubic, merge_env.dynamics, driver, compiled)
)

_JIT = dict(cache=True, error_model="numpy", nogil=True)
_POOL: tuple[ThreadPoolExecutor, int] | None = None  # the threads, and how many


def threaded(fn, items: np.ndarray, at_least: int) -> list:
    """``[fn(chunk) for chunk in ...]`` over ``items`` cut into consecutive chunks of at least
    ``at_least``, one per numba thread (``numba.set_num_threads``), run on threads at once: the
    kernels release the GIL.  ``fn`` must touch only its own chunk's data."""
    global _POOL
    chunks = max(1, min(numba.get_num_threads(), len(items) // at_least))
    if chunks == 1:
        return [fn(items)]
    if _POOL is None or _POOL[1] < chunks:
        _POOL = ThreadPoolExecutor(max_workers=chunks, thread_name_prefix="posterior"), chunks
    return list(_POOL[0].map(fn, np.array_split(items, chunks)))


# Helpers that take the back-end are compiled into their callers (register_jitable), not cached
# on their own: numba cannot pickle a signature that holds function types.
_LOG10 = math.log(10.0)


@njit(**_JIT)
def _model(p):
    return DriverParams(p[0], p[1], p[2], p[3], p[4], p[5], p[6])


@register_jitable
def _term(m, xp, w1, w2, w3, v_ref, h, t, sigma):
    """Observation ``t``'s unweighted log-likelihood term, at most 0 (or NaN)."""
    r = (h[4, t] - driver.action(m, h[0, t], h[1, t], h[2, t], h[3, t], w1, w2, w3, v_ref, xp)) / sigma
    return -0.5 * r * r


@register_jitable
def _terms(m, xp, x0, x1, x2, h, count, beta, w3, sigma, log_u, current, jacobian):
    """One particle's log-likelihood (its style ``x0, x1, x2``) of the ``count`` observations,
    the newest weighted by ``beta``, with the sum of all but the newest term and that term
    unweighted: ``(total, prefix, last)``, ``total`` being ``prefix + beta * last``, ``prefix``
    summed in order.  Or, as soon as the Metropolis test ``log_u < total - current + jacobian``
    has failed for good, ``-inf`` (``log_u = -inf``: no test, the whole sums, NaN included, as the
    numpy reference has them).

    Every term is at most 0 and rounding is monotonic, so ``prefix``'s running sum only falls,
    and so does that sum plus the newest weighted term: once the test fails on it, it fails on
    the whole sum, and the proposal is rejected without the rest of its history.  The newest
    term is taken first, so that the test sees it from the start.  The decisions, and so the
    particles, are those of the full sums.
    """
    w1, w2, v_ref = 10.0**x0, 10.0**x1, x2
    testing = log_u > -np.inf
    term = _term(m, xp, w1, w2, w3, v_ref, h, count - 1, sigma)
    weighted = beta * term
    if testing and not log_u < (weighted - current) + jacobian:
        return -np.inf, -np.inf, -np.inf
    prefix = 0.0
    for t in range(count - 1):
        prefix += _term(m, xp, w1, w2, w3, v_ref, h, t, sigma)
        if testing and not log_u < ((prefix + weighted) - current) + jacobian:
            return -np.inf, -np.inf, -np.inf
    return prefix + weighted, prefix, term


@register_jitable
def _loglik(m, xp, x, h, count, beta, w3, sigma, out, prefix, last):
    """Each particle's log-likelihood (K,) of the ``count`` observations into ``out``, and the
    parts of :func:`_terms` into ``prefix`` and ``last``."""
    for k in range(x.shape[0]):
        x0, x1, x2 = x[k, 0], x[k, 1], x[k, 2]
        out[k], prefix[k], last[k] = _terms(m, xp, x0, x1, x2, h, count, beta, w3, sigma, -np.inf, 0.0, 0.0)


@njit(**_JIT)
def log_likelihoods(params, x, h, count, beta, w3, sigma):
    """Each particle's log-likelihood (K,) of one episode's ``count`` observations in ``h``, the
    newest weighted by ``beta``: what the moves target (for tests and benchmarks)."""
    out, prefix, last = np.empty(x.shape[0]), np.empty(x.shape[0]), np.empty(x.shape[0])
    _loglik(_model(params), numba_backend(), x, h, count, beta, w3, sigma, out, prefix, last)
    return out


@njit(**_JIT)
def _ess(logw):
    w = np.exp(logw - logw.max())
    return numpy_sum(w) ** 2 / numpy_sum(w * w)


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
    cdf = np.cumsum(w / numpy_sum(w))
    u = rng.random()
    picked = np.empty(k, np.int64)
    for j in range(k):
        picked[j] = min(np.searchsorted(cdf, (u + j) / k), len(logw) - 1)
    return picked


@njit(**_JIT)
def resample(x, logw, pool, rng):
    """``x`` (K, 3) drawn from ``pool`` (M, 3) by the log-weights ``logw`` (M,), in place; the
    indices drawn."""
    picked = _systematic(logw, x.shape[0], rng)
    for j in range(x.shape[0]):
        x[j] = pool[picked[j]]
    return picked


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


@register_jitable
def _to_lam(x0, x1, x2):
    """A style ``x`` as ``lam = (w1, w2, w2 v_ref)``, in which the driver's cubic is linear."""
    w2 = 10.0**x1
    return 10.0**x0, w2, w2 * x2


@register_jitable
def _from_lam(y0, y1, y2):
    """``lam`` back as a style ``x``: NaN where a weight is not positive."""
    w1 = y0 if y0 > 0 else np.nan
    w2 = y1 if y1 > 0 else np.nan
    return math.log10(w1), math.log10(w2), y2 / w2


@register_jitable
def _proposal_spread(y, lows, highs, in_lam):
    """The lower Cholesky factor of the particles' covariance ``y`` (K, 3), its diagonal floored
    (a millionth of the prior's width in ``x``, of the particles' mean size in ``lam``)."""
    k = y.shape[0]
    mean = np.zeros(3)
    for j in range(k):
        for a in range(3):
            mean[a] += y[j, a]
    mean /= k
    cov = np.zeros((3, 3))
    for j in range(k):
        for a in range(3):
            for b in range(3):
                cov[a, b] += (y[j, a] - mean[a]) * (y[j, b] - mean[b])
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
    return _cholesky3(cov)


@register_jitable
def _walk(m, xp, x, current, prefix, last, h, count, beta, lows, highs, w3, sigma, in_lam, scale, rng):
    """One random-walk Metropolis step of every particle, in ``x`` or in ``lam`` (with their
    :func:`_terms`, updated); returns the adapted ``scale``.  Scalars, not small arrays, within
    the particles' loop: an array there is an allocation a proposal."""
    k = x.shape[0]
    y = x.copy()
    if in_lam:
        for j in range(k):
            y[j, 0], y[j, 1], y[j, 2] = _to_lam(x[j, 0], x[j, 1], x[j, 2])
    chol = _proposal_spread(y, lows, highs, in_lam)
    noise = rng.standard_normal((k, 3))
    u = rng.random(k)
    accepted = 0
    for j in range(k):
        # by hand: numba's matrix products need scipy, not a dependency
        n0, n1, n2 = noise[j, 0], noise[j, 1], noise[j, 2]
        p0 = y[j, 0] + scale * (((0.0 + chol[0, 0] * n0) + chol[0, 1] * n1) + chol[0, 2] * n2)
        p1 = y[j, 1] + scale * (((0.0 + chol[1, 0] * n0) + chol[1, 1] * n1) + chol[1, 2] * n2)
        p2 = y[j, 2] + scale * (((0.0 + chol[2, 0] * n0) + chol[2, 1] * n1) + chol[2, 2] * n2)
        if in_lam:
            p0, p1, p2 = _from_lam(p0, p1, p2)
        # NaN (a weight <= 0) is outside
        if not (lows[0] <= p0 <= highs[0] and lows[1] <= p1 <= highs[1] and lows[2] <= p2 <= highs[2]):
            continue
        # the Hastings ratio in lam carries the Jacobian of the map back to x
        jacobian = _LOG10 * (x[j, 0] + 2.0 * x[j, 1]) - _LOG10 * (p0 + 2.0 * p1) if in_lam else 0.0
        log_u = math.log(u[j])
        proposed, head, tail = _terms(m, xp, p0, p1, p2, h, count, beta, w3, sigma, log_u, current[j], jacobian)
        if log_u < (proposed - current[j]) + jacobian:
            x[j, 0], x[j, 1], x[j, 2] = p0, p1, p2
            current[j], prefix[j], last[j] = proposed, head, tail
            accepted += 1
    rate = accepted / k
    return scale * (1.3 if rate > 0.35 else 0.6 if rate < 0.15 else 1.0)


@register_jitable
def _moves(m, xp, x, current, prefix, last, h, count, beta, lows, highs, w3, sigma, moves, rng):
    """``moves`` rounds of Metropolis moves of the particles ``x`` (K, 3) whose log-likelihoods
    are ``current`` (K,) (and their parts ``prefix``, ``last``), all updated in place."""
    scale_x = scale_lam = 2.38 / math.sqrt(3.0)
    for _ in range(moves):
        scale_x = _walk(m, xp, x, current, prefix, last, h, count, beta, lows, highs, w3, sigma, False, scale_x, rng)
        scale_lam = _walk(m, xp, x, current, prefix, last, h, count, beta, lows, highs, w3, sigma, True, scale_lam, rng)


@njit(**_JIT)
def metropolis(params, x, h, count, beta, lows, highs, w3, sigma, moves, rng):
    """``moves`` rounds of Metropolis moves of one episode's particles ``x`` (K, 3), in place,
    the target its ``count`` observations in ``h`` (the newest weighted by ``beta``)."""
    m, xp = _model(params), numba_backend()
    k = x.shape[0]
    current, prefix, last = np.empty(k), np.empty(k), np.empty(k)
    _loglik(m, xp, x, h, count, beta, w3, sigma, current, prefix, last)
    _moves(m, xp, x, current, prefix, last, h, count, beta, lows, highs, w3, sigma, moves, rng)


@njit(**_JIT)
def temper(params, x, h, count, sums, summed, lows, highs, w3, sigma, target, max_levels, moves, rng):
    """Bring one episode's newest observation in, its exponent from 0 to 1 (tempering levels
    that keep the ESS at ``target``, each resampled and, where informative, moved); returns the
    levels taken, and whether ``sums`` now holds each particle's log-likelihood of all
    ``count`` observations.

    ``sums`` (K,) is each particle's log-likelihood of the observations before the newest when
    ``summed`` (the previous call's answer, the particles unchanged since).  It is carried
    through resampling and moves, so that a level's log-likelihoods are that sum plus the newest
    term at the level's exponent, as :func:`_terms` adds them, rather than the whole history
    again; without it the first informative level sums the history."""
    m, xp = _model(params), numba_backend()
    k = x.shape[0]
    beta = 0.0
    logw = np.zeros(k)
    new = np.empty(k)
    last = h[:, count - 1 : count]
    current, newest, unused = np.empty(k), np.empty(k), np.empty(k)
    prefix = sums.copy()
    known = summed  # whether ``prefix`` holds the particles' sums
    levels = max_levels
    for level in range(max_levels):
        _loglik(m, xp, x, last, 1, 1.0, w3, sigma, new, unused, unused)
        remaining = 1.0 - beta
        step = remaining if level == max_levels - 1 else _exponent_step(logw, new, remaining, target)
        beta = 1.0 if step >= remaining else beta + step
        logw += step * new
        # An observation that every particle fits equally tells nothing new: no moves needed.
        informative = _ess(logw) < 0.99 * k
        picked = resample(x, logw, x.copy(), rng)
        logw[:] = 0.0
        if known:
            prefix = prefix[picked]
            for j in range(k):
                newest[j] = new[picked[j]]
                current[j] = prefix[j] + beta * newest[j]
        if informative:
            if not known:
                _loglik(m, xp, x, h, count, beta, w3, sigma, current, prefix, newest)
                known = True
            _moves(m, xp, x, current, prefix, newest, h, count, beta, lows, highs, w3, sigma, moves, rng)
        if beta >= 1.0:
            levels = level + 1
            break
    if known:
        for j in range(k):
            sums[j] = prefix[j] + newest[j]  # as the next call's history sums it, the newest now older
    return levels, known
