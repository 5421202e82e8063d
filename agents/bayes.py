"""The posterior over a human driver's style, given what the driver has done so far.

The driver class is known (docs/specification.md, section 2) and so is the prior over its styles
(the distribution ``x = (log10 w1, log10 w2, v_ref)`` is drawn from, ``w3`` fixed).  What a
driver does is deterministic, so an observed action says that ``x`` is one whose model action
equals it.  The likelihood of an observed action ``u`` is therefore taken as a narrow Gaussian
around the model's action, ``exp(-(u - a(x))^2 / (2 sigma^2))`` with ``sigma`` well below what
separates styles and well above float32 rounding of the observations: it is the exact posterior
softened just enough to sample.  The HDV's actions at an acceleration bound fit every style that
would push past it, so they leave a region, not a point, of styles.

:class:`DriverPosterior` samples it by sequential Monte Carlo for many episodes at once: ``K``
particles each, drawn from the prior; each new observed action tempers its likelihood in (the
exponent raised in steps that keep the effective sample size at half the particles), with
systematic resampling and random-walk Metropolis moves (proposals from the particles' own
covariance, the target every observation so far) after each step.  Each episode draws from its
own generator, keyed by the caller, so its posterior does not depend on which other episodes it
was processed with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from merge_env.driver import DriverDistribution, DriverModel
from merge_env.env import checked_compiled

EPISODES_A_THREAD = 8
"""The compiled posterior splits its episodes over numba's threads, at least this many a thread."""
SURFACE_NOISE = 1e-3
"""Largest ``action_noise`` (m/s^2) for which a first interior action's slab is drawn as its surface."""


@dataclass(frozen=True)
class PosteriorConfig:
    """How the posterior is sampled.

    Attributes:
        particles: K, particles per episode.
        action_noise: sigma of the action likelihood, m/s^2.
        ess_fraction: the effective sample size each tempering level keeps, as a fraction of K.
        moves: Metropolis moves after each resampling.
        max_levels: tempering levels per observation at most (then the rest is taken at once).
        block: episodes updated together (memory grows with it; the answers do not depend on it).
        mismatch_accel: an observed action further than this (m/s^2) from every particle's
            prediction once the posterior has been conditioned on it is one the model class does
            not explain;
        mismatch_steps: after this many such informative steps in a row, the episode's driver is
            taken to be outside the model class (``mismatch``) and no longer conditioned on; 0
            (the default) turns the test off. It is off because it also fires on IRL drivers:
            on the 8 of the online-estimation test (tests/test_irl.py), whose CAV holds its
            speed past the conflict point, it flags 6.
        compiled: temper, resample and move with the numba kernels of
            :mod:`agents.posterior_kernel`; the numpy methods (``False``) are their reference.
            Both draw the same random numbers and round alike (sums in the same order), so their
            particles are the same bit for bit (tests/test_posterior_kernel.py).
    """

    particles: int = 256
    action_noise: float = 1e-4
    ess_fraction: float = 0.5
    moves: int = 3
    max_levels: int = 100
    block: int = 128
    mismatch_accel: float = 0.05
    mismatch_steps: int = 0
    compiled: bool = True

    def __post_init__(self) -> None:
        if not (isinstance(self.particles, int) and self.particles >= 2):
            raise ValueError(f"particles must be an integer >= 2, got {self.particles!r}")
        if not self.action_noise > 0:
            raise ValueError(f"action_noise must be > 0 m/s^2, got {self.action_noise!r}")
        if not 0 < self.ess_fraction < 1:
            raise ValueError(f"ess_fraction must be in (0, 1), got {self.ess_fraction!r}")
        if not self.mismatch_accel > 0:
            raise ValueError(f"mismatch_accel must be > 0 m/s^2, got {self.mismatch_accel!r}")
        checked_compiled(self.compiled)
        if not (isinstance(self.mismatch_steps, int) and self.mismatch_steps >= 0):
            raise ValueError(f"mismatch_steps must be an integer >= 0 (0: off), got {self.mismatch_steps!r}")


class DriverPosterior:
    """Particles over the styles ``x = (log10 w1, log10 w2, v_ref)`` of ``n`` episodes' drivers.

    Args:
        model: the observed driver's model (its vehicle's bounds).
        prior: the style distribution (uniform over its box; ``w3`` fixed).
        n: episodes tracked together.
        config: sampling settings.
        capacity: observed steps an episode may have (its history grows to this).
    """

    def __init__(
        self,
        model: DriverModel,
        prior: DriverDistribution,
        n: int,
        config: PosteriorConfig | None = None,
        capacity: int = 256,
    ):
        self.model, self.prior, self.n = model, prior, n
        self.config = config or PosteriorConfig()
        self.compiled = self.config.compiled
        if self.compiled:
            from agents import posterior_kernel  # numba compiles or loads it on first use
            from merge_env.compiled import driver_params

            self._kernel = posterior_kernel
            self._params = np.array(driver_params(model), float)
        k = self.config.particles
        self.lows, self.highs = np.array(prior.lows, float), np.array(prior.highs, float)
        self.x = np.zeros((n, k, 3))
        self._history = np.zeros((5, n, capacity))  # z, v, z_other, v_other, u of each observation
        self._count = np.zeros(n, int)
        self._beta = np.ones(n)  # the exponent of each episode's newest observation
        self._interior_seen = np.zeros(n, bool)  # whether an interior action has been observed
        self._misses = np.zeros(n, int)  # informative steps in a row the particles did not explain
        self.mismatch = np.zeros(n, bool)  # the driver is outside the model class: not conditioned on
        self._rngs: list[np.random.Generator] = [np.random.default_rng(0) for _ in range(n)]
        # each particle's log-likelihood of its episode's history, where _summed: kept by the
        # compiled tempering from one observation to the next, dropped by any other change
        self._sums = np.zeros((n, k))
        self._summed = np.zeros(n, bool)
        self.levels = 0  # tempering levels taken, over the posterior's life

    # -- episodes ------------------------------------------------------------------------------
    def reset(self, mask: np.ndarray, keys) -> None:
        """Return the episodes in ``mask`` (n,) to the prior; ``keys`` (one per True entry, each
        an int or a sequence of ints) seed their generators."""
        idx = np.flatnonzero(mask)
        for i, key in zip(idx, keys):
            self._rngs[i] = np.random.default_rng(key)
            self.x[i] = self.lows + (self.highs - self.lows) * self._rngs[i].random((self.config.particles, 3))
        self._count[idx] = 0
        self._summed[idx] = False
        self._interior_seen[idx] = False
        self._misses[idx] = 0
        self.mismatch[idx] = False

    def reorder(self, rows: np.ndarray) -> None:
        """Give episode ``k`` the posterior of episode ``rows[k]`` (its particles, history and
        generator; the traffic MPC's partners change rank from step to step). An episode taken
        twice shares its generator until one of the two is reset."""
        rows = np.asarray(rows, int)
        self.x, self._history = self.x[rows], self._history[:, rows]
        self._sums, self._summed = self._sums[rows], self._summed[rows]
        for name in ("_count", "_beta", "_interior_seen", "_misses", "mismatch"):
            setattr(self, name, getattr(self, name)[rows])
        self._rngs = [self._rngs[i] for i in rows]

    def drivers(self, idx=slice(None)) -> tuple[np.ndarray, ...]:
        """``(w1, w2, w3, v_ref)`` of every particle, each (n, K) (or of the episodes ``idx``)."""
        return self.drivers_of(self.x[idx])

    def drivers_of(self, x: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(w1, w2, w3, v_ref)`` of styles ``x`` (..., 3)."""
        return 10.0 ** x[..., 0], 10.0 ** x[..., 1], np.full(x.shape[:-1], self.prior.w3), x[..., 2]

    # -- observations --------------------------------------------------------------------------
    def observe(self, z, v, z_other, v_other, u, valid) -> None:
        """Condition on one more observed step of each episode where ``valid``: the driver at
        ``(z, v)`` (m, m/s), the other vehicle at ``(z_other, v_other)``, and the acceleration
        ``u`` it applied (m/s^2); all (n,).  Steps where the driver had no choice carry nothing."""
        lo, hi = self.model.feasible_interval(np.asarray(v, float))
        idx = np.flatnonzero(np.asarray(valid, bool) & (hi - lo > 1e-9) & ~self.mismatch)
        if not len(idx):
            return
        if self._count[idx].max() >= self._history.shape[2]:
            self._history = np.concatenate([self._history, np.zeros_like(self._history)], axis=2)
        slot = self._count[idx]
        for row, value in enumerate((z, v, z_other, v_other, u)):
            self._history[row, idx, slot] = np.asarray(value, float)[idx]
        self._count[idx] += 1
        interior = (np.asarray(u, float)[idx] > lo[idx] + 1e-9) & (np.asarray(u, float)[idx] < hi[idx] - 1e-9)
        # A slab as thin as 1e-3 m/s^2 is the surface itself, to the precision that matters.
        thin = self.config.action_noise <= SURFACE_NOISE
        first = idx[interior & ~self._interior_seen[idx] & thin]
        self._interior_seen[idx[interior]] = True
        rest = np.setdiff1d(idx, first)
        # In blocks: the temporaries grow with episodes x particles x history, and the episodes
        # are independent, so a block's answer does not depend on the others.
        for part, update in ((first, self._onto_surface), (rest, self._temper)):
            for start in range(0, len(part), self.config.block):
                update(part[start : start + self.config.block])
        self._test_mismatch(idx, z, v, z_other, v_other, u)

    def _test_mismatch(self, idx, z, v, z_other, v_other, u) -> None:
        """Update the mismatch test with the observations of the episodes ``idx`` just conditioned
        on: an action of a driver of the class is one its posterior, once it has taken it in,
        explains; one of another driver stays unexplained."""
        seen = idx if self.config.mismatch_steps else idx[:0]
        if len(seen):
            w1, w2, w3, v_ref = (p[seen] for p in self.drivers())
            state = (np.asarray(x, float)[seen][:, None] for x in (z, v, z_other, v_other))
            miss = np.abs(np.asarray(u, float)[seen][:, None] - self.model.action(*state, w1, w2, w3, v_ref))
            far = miss.min(axis=1) > self.config.mismatch_accel
            self._misses[seen] = np.where(far, self._misses[seen] + 1, 0)
            self.mismatch[seen] = self._misses[seen] >= self.config.mismatch_steps

    def _log_likelihoods(self, idx: np.ndarray, x: np.ndarray, last_only: bool = False) -> np.ndarray:
        """Per particle (len(idx), K): the log-likelihood of each episode's newest observation
        (``last_only``), or of all of them, the newest weighted by its current exponent."""
        counts = self._count[idx]
        if last_only:
            h = self._history[:, idx, counts - 1][..., None]  # (5, m, 1)
            present = np.ones((len(idx), 1), bool)
        else:
            t = counts.max()
            h = self._history[:, idx, :t]
            present = np.arange(t)[None, :] < counts[:, None]
        w1, w2, w3, v_ref = (p[..., None] for p in self.drivers_of(x))
        a = self.model.action(*(c[:, None, :] for c in h[:4]), w1, w2, w3, v_ref)
        r = (h[4][:, None, :] - a) / self.config.action_noise
        terms = np.where(present[:, None, :], -0.5 * r * r, 0.0)
        if last_only:
            return terms[..., 0]
        newest = np.arange(terms.shape[2])[None, :] == (counts - 1)[:, None]
        scale = np.where(newest, self._beta[idx][:, None], 1.0)
        # Summed in order (a cumulative sum): the padding of shorter histories adds exact zeros,
        # so an episode's sum does not depend on the others, and the kernel sums alike.
        return np.cumsum(terms * scale[:, None, :], axis=2)[..., -1]

    def _temper(self, idx: np.ndarray) -> None:
        """Bring the newest observation of the episodes ``idx`` in, its exponent from 0 to 1."""
        if self.compiled:
            self._temper_compiled(idx)
            return
        cfg = self.config
        k, target = cfg.particles, cfg.ess_fraction * cfg.particles
        self._beta[idx] = 0.0
        todo = np.arange(len(idx))
        logw = np.zeros((len(idx), k))
        for level in range(cfg.max_levels):
            if not len(todo):
                break
            rows = idx[todo]
            new = self._log_likelihoods(rows, self.x[rows], last_only=True)
            remaining = 1.0 - self._beta[rows]
            last = level == cfg.max_levels - 1
            step = remaining if last else _exponent_step(logw[todo], new, remaining, target)
            self._beta[rows] = np.where(step >= remaining, 1.0, self._beta[rows] + step)
            logw[todo] += step[:, None] * new
            # An observation that every particle fits equally tells nothing new: no moves needed.
            informative = _ess(logw[todo]) < 0.99 * k
            self._resample(rows, logw[todo])
            logw[todo] = 0.0
            if informative.any():
                self._metropolis(rows[informative])
            todo = todo[self._beta[rows] < 1.0]
            self.levels += 1
        self._beta[idx] = 1.0

    def _temper_compiled(self, idx: np.ndarray) -> None:
        """:meth:`_temper` by the kernel, one episode a call (each draws from its own generator
        and writes only its own particles, so the episodes are split over numba's threads and
        give the same particles on any number of them)."""
        cfg = self.config
        target = cfg.ess_fraction * cfg.particles
        fixed = (self.lows, self.highs, self.prior.w3, cfg.action_noise, target, cfg.max_levels, cfg.moves)

        def temper(rows: np.ndarray) -> list[int]:
            levels = []
            for i in rows:
                args = (self.x[i], self._episode_history(i), self._count[i], self._sums[i], self._summed[i])
                taken, self._summed[i] = self._kernel.temper(self._params, *args, *fixed, self._rngs[i])
                levels.append(taken)
            return levels

        levels = [n for chunk in self._kernel.threaded(temper, idx, EPISODES_A_THREAD) for n in chunk]
        self._beta[idx] = 1.0
        self.levels += max(levels, default=0)  # as the numpy method counts: the block's longest

    def _episode_history(self, i: int) -> np.ndarray:
        """Episode ``i``'s observations (5, count), contiguous (one signature for the kernels)."""
        return np.ascontiguousarray(self._history[:, i, : self._count[i]])

    def _onto_surface(self, idx: np.ndarray, oversample: int = 8) -> None:
        """The posterior after each episode's first interior action, drawn directly.

        An interior action ``u`` is where the cost's derivative vanishes, which fixes ``v_ref``
        for every ``(w1, w2)``: ``v_ref = v + dt u + (2 w1 u - R) / (2 dt w2)``, ``R`` the conflict
        term's derivative.  So candidates draw ``(log10 w1, log10 w2)`` from the prior and take
        that ``v_ref``; those outside the prior, or for which ``u`` is not the cost's global
        minimum, are dropped.  On that surface the posterior density is the prior's times
        ``1 / |d a / d v_ref| = |J''(u)| / (2 dt w2)`` (the thickness of the likelihood's slab),
        times the likelihood of any earlier (bound) actions.  Tempering from the prior onto a
        slab ``sigma`` thin would need many levels and still under-sample parts of it.
        """
        k, dt = self.config.particles, self.model.dt
        m = k * oversample
        z, v, z_o, v_o, u = (h[:, None] for h in self._history[:, idx, self._count[idx] - 1])
        draws = np.stack([self._rngs[i].random((m, 2)) for i in idx])
        x = np.empty((len(idx), m, 3))
        x[..., :2] = self.lows[:2] + (self.highs[:2] - self.lows[:2]) * draws
        w1, w2 = 10.0 ** x[..., 0], 10.0 ** x[..., 1]
        conflict, conflict_curvature = self.model.cost_derivatives(u, z, v, z_o, v_o, 0.0, 0.0, self.prior.w3, 0.0)
        x[..., 2] = v + dt * u + (2.0 * w1 * u + conflict) / (2.0 * dt * w2)
        curvature = 2.0 * w1 + 2.0 * w2 * dt * dt + conflict_curvature
        action = self.model.action(z, v, z_o, v_o, w1, w2, self.prior.w3, x[..., 2])
        fits = (x[..., 2] >= self.lows[2]) & (x[..., 2] <= self.highs[2]) & (np.abs(action - u) < 1e-7)
        with np.errstate(divide="ignore"):
            logw = np.where(fits, np.log(np.abs(curvature) / (2.0 * dt * w2)), -np.inf)
        if self._count[idx].max() > 1:  # earlier actions, all at a bound
            self._beta[idx] = 0.0  # the newest is the surface itself
            logw = logw + np.where(fits, self._log_likelihoods(idx, np.where(fits[..., None], x, self.x[idx, :1])), 0.0)
        found = np.isfinite(logw).any(axis=1)
        self._beta[idx] = 1.0
        if (~found).any():  # no candidate fits (rare): temper from the prior instead
            self._temper(idx[~found])
        idx, x, logw = idx[found], x[found], logw[found]
        if not len(idx):
            return
        self._resample(idx, logw, x)
        self._metropolis(idx)

    def _resample(self, idx: np.ndarray, logw: np.ndarray, pool: np.ndarray | None = None) -> None:
        """Systematic resampling: K particles for each episode of ``idx`` from its ``pool`` of
        candidates (m, M, 3; default its own particles) by their log-weights ``logw`` (m, M)."""
        k = self.config.particles
        pool = self.x[idx] if pool is None else pool
        self._summed[idx] = False
        if self.compiled:
            for row, i in enumerate(idx):
                self._kernel.resample(self.x[i], logw[row], np.ascontiguousarray(pool[row]), self._rngs[i])
            return
        w = np.exp(logw - logw.max(axis=1, keepdims=True))
        cdf = np.cumsum(w / w.sum(axis=1, keepdims=True), axis=1)
        for row, i in enumerate(idx):
            positions = (self._rngs[i].random() + np.arange(k)) / k
            self.x[i] = pool[row, np.minimum(np.searchsorted(cdf[row], positions), pool.shape[1] - 1)]

    def _metropolis(self, idx: np.ndarray) -> None:
        """Random-walk Metropolis moves of the episodes ``idx``, the target every observation so far.

        Each round walks once in ``x`` itself, which suits a cloud still spread over the prior's
        decades, and once in ``lam = (w1, w2, w2 v_ref)``, where an observed interior action is a
        linear constraint (its first-order condition), so that a narrow posterior's ridges are
        straight and the particles' covariance shapes the proposals well.  The Hastings ratio of
        a walk in ``lam`` carries the Jacobian of the map back to ``x``.
        """
        self._summed[idx] = False
        if self.compiled:
            fixed = (self.lows, self.highs, self.prior.w3, self.config.action_noise, self.config.moves)
            for i in idx:
                history = self._episode_history(i)
                self._kernel.metropolis(
                    self._params, self.x[i], history, self._count[i], self._beta[i], *fixed, self._rngs[i]
                )
            return
        x = self.x[idx]
        current = self._log_likelihoods(idx, x)
        scales = {space: np.full(len(idx), 2.38 / np.sqrt(3.0)) for space in ("x", "lam")}
        for _ in range(self.config.moves):
            for space in ("x", "lam"):
                x, current = self._walk(idx, x, current, space, scales[space])
        self.x[idx] = x

    def _walk(self, idx, x, current, space: str, scale: np.ndarray):
        """One random-walk Metropolis step in ``space``; adapts ``scale`` in place."""
        k = self.config.particles
        y = x if space == "x" else _to_lam(x)
        centred = y - y.mean(1, keepdims=True)
        cov = np.einsum("mki,mkj->mij", centred, centred) / k
        # A floor on the spread, so that a cloud collapsed onto one point can still move (where
        # the posterior is that narrow, the moves are rejected).
        floor = (1e-6 * (self.highs - self.lows) if space == "x" else 1e-6 * np.abs(y).mean(1)) ** 2 + 1e-300
        chol = _cholesky3(cov + np.broadcast_to(floor, (len(idx), 3))[:, :, None] * np.eye(3))
        noise = np.stack([self._rngs[i].standard_normal((k, 3)) for i in idx])
        step = (chol[:, None, :, :] * noise[:, :, None, :]).sum(axis=3)  # chol @ noise, summed in order
        y_new = y + scale[:, None, None] * step
        x_new = y_new if space == "x" else _from_lam(y_new)
        inside = np.all((x_new >= self.lows) & (x_new <= self.highs), axis=2)  # NaN (w <= 0) is outside
        x_new = np.where(inside[..., None], x_new, x)
        proposed = np.where(inside, self._log_likelihoods(idx, x_new), -np.inf)
        log_ratio = proposed - current
        if space == "lam":
            log_ratio += _log_jacobian(x) - _log_jacobian(x_new)
        u = np.stack([self._rngs[i].random(k) for i in idx])
        accept = np.log(u) < log_ratio
        rate = accept.mean(axis=1)
        scale *= np.where(rate > 0.35, 1.3, np.where(rate < 0.15, 0.6, 1.0))
        return np.where(accept[..., None], x_new, x), np.where(accept, proposed, current)


def _cholesky3(a: np.ndarray) -> np.ndarray:
    """Lower Cholesky factors of 3 x 3 positive-definite matrices (..., 3, 3), by the textbook
    recurrence (LAPACK's order of operations is its own; the kernel's is this one)."""
    lo = np.zeros_like(a)
    for i in range(3):
        for j in range(i + 1):
            s = a[..., i, j].copy()
            for q in range(j):
                s -= lo[..., i, q] * lo[..., j, q]
            lo[..., i, j] = np.sqrt(s) if i == j else s / lo[..., j, j]
    return lo


def _to_lam(x: np.ndarray) -> np.ndarray:
    """``(w1, w2, w2 v_ref)`` of styles ``x = (log10 w1, log10 w2, v_ref)``."""
    w2 = 10.0 ** x[..., 1]
    return np.stack([10.0 ** x[..., 0], w2, w2 * x[..., 2]], axis=-1)


def _from_lam(lam: np.ndarray) -> np.ndarray:
    """The styles of ``lam``; NaN where a weight is not positive."""
    with np.errstate(invalid="ignore", divide="ignore"):
        w1, w2 = (np.where(lam[..., i] > 0, lam[..., i], np.nan) for i in (0, 1))
        return np.stack([np.log10(w1), np.log10(w2), lam[..., 2] / w2], axis=-1)


def _log_jacobian(x: np.ndarray) -> np.ndarray:
    """``log |d lam / d x|`` up to a constant: ``log(w1 w2^2)``."""
    return np.log(10.0) * (x[..., 0] + 2.0 * x[..., 1])


def _ess(logw: np.ndarray) -> np.ndarray:
    """Effective sample size of each row of log-weights."""
    w = np.exp(logw - logw.max(axis=1, keepdims=True))
    return w.sum(axis=1) ** 2 / (w * w).sum(axis=1)


def _exponent_step(logw: np.ndarray, loglik: np.ndarray, remaining: np.ndarray, target: float) -> np.ndarray:
    """The largest exponent increment, at most ``remaining``, that keeps each row's ESS at
    ``target`` (bisection; the whole remainder where it keeps more)."""
    full = _ess(logw + remaining[:, None] * loglik) >= target
    lo, hi = np.zeros(len(logw)), remaining.copy()
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        ok = _ess(logw + mid[:, None] * loglik) >= target
        lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
    return np.where(full, remaining, np.maximum(lo, 1e-12 * remaining))
