"""Maximum-entropy IRL of the human driver model (docs/specification.md, section 2), offline.

The driver's action distribution is ``p(u | theta) ∝ exp(-beta J(u))`` over its feasible interval,
with ``J = w1 phi1 + w2 phi2 + w3 phi3`` and ``w3`` fixed.  ``beta`` is the driver's rationality:
the env's drivers take the exact minimiser (``beta -> inf``), and without ``beta`` the likelihood
of such noise-free actions is maximised by inflating ``w1`` and ``w2`` (sharper distributions)
instead of matching their ratio to ``w3``.  Expanding ``phi2 = (v' - v_ref)^2`` with
``v' = v + dt u`` and dropping what does not depend on ``u``, ``beta J`` is linear in

    lam = beta (w1, w2, w2 v_ref, 1)   on the features   f(u) = (u^2, v'^2, -2 v', w3 phi3),

so the negative log-likelihood of observed actions is convex in ``lam``: its gradient is the
observed minus the expected features and its Hessian their covariance.  Newton's method finds the
global maximum-likelihood estimate in a few steps, for many drivers at once (arrays ``(n, T)``).

The partition function is a one-dimensional integral per step, computed by Gauss-Legendre
quadrature on panels placed around the cost's two local minima (where all the mass is), so that
it stays accurate however sharply peaked the distribution is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from merge_env.config import MergeRampConfig
from merge_env.driver import DriverModel
from merge_env.dynamics import integrate

W_BOUNDS = (1e-3, 1e3)  # search range of w1 and w2 (one decade beyond the default distribution)
V_REF_BOUNDS = (0.0, 30.0)  # m/s
BETA_BOUNDS = (1e-2, 1e5)  # rationality; the upper end stands for the exact minimiser
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(12)
_PANEL_WIDTH = 12.0  # half-width of the panels around each local minimum, in standard deviations


class Transitions(NamedTuple):
    """Observed driver steps, arrays (n, T): own position/speed, the other vehicle's, the action
    applied (m, m/s, m/s^2), and which entries are valid (episodes of different lengths)."""

    z: np.ndarray
    v: np.ndarray
    z_other: np.ndarray
    v_other: np.ndarray
    u: np.ndarray
    valid: np.ndarray

    @classmethod
    def from_states(cls, states: np.ndarray, valid: np.ndarray | None = None) -> Transitions:
        """The HDV's steps from env states ``y_t`` (n, T+1, 6): state at ``t``, action at ``t+1``."""
        s = np.asarray(states, float)
        if s.ndim == 2:
            s = s[None]
        ok = np.ones(s.shape[:2], bool) if valid is None else np.asarray(valid, bool).reshape(s.shape[:2])
        return cls(s[:, :-1, 3], s[:, :-1, 4], s[:, :-1, 0], s[:, :-1, 1], s[:, 1:, 5], ok[:, :-1] & ok[:, 1:])

    def take(self, idx) -> Transitions:
        return Transitions(*(x[idx] for x in self))


class Estimate(NamedTuple):
    """IRL estimates, each (n,): ``w1``, ``w2``, ``v_ref`` (m/s), the rationality ``beta``, the
    mean log-likelihood per informative step, standard errors (n, 3) of ``log10 w1``,
    ``log10 w2`` and ``v_ref`` from the Fisher information, and whether each of the three is
    identifiable from the data (n, 3)."""

    w1: np.ndarray
    w2: np.ndarray
    v_ref: np.ndarray
    beta: np.ndarray
    log_likelihood: np.ndarray
    stderr: np.ndarray
    identifiable: np.ndarray


@dataclass(frozen=True)
class MaxEntIRL:
    """Maximum-entropy IRL for drivers of one :class:`~merge_env.driver.DriverModel`.

    Args:
        model: the driven vehicle's feature model and bounds.
        w3: the fixed conflict weight that normalises the others.
        max_stderr: (log10 w1, log10 w2, v_ref) standard errors above which a parameter is
            reported as not identifiable.
    """

    model: DriverModel
    w3: float
    max_stderr: tuple[float, float, float] = (0.3, 0.3, 1.0)

    @classmethod
    def for_hdv(cls, config: MergeRampConfig, **options) -> MaxEntIRL:
        """The estimator of ``config``'s ramp drivers, at its distribution's ``w3``."""
        return cls(DriverModel.for_hdv(config), w3=config.driver_distribution.w3, **options)

    # -- the likelihood -----------------------------------------------------------------------
    def features(self, u, t: Transitions) -> np.ndarray:
        """``f(u)`` (4, ...) for actions ``u`` broadcast with the fields of ``t``."""
        v_next = integrate(0.0, t.v, u, self.model.dt)[1]
        phi1, v_next_sq, phi3 = self.model.features(u, t.z, t.v, t.z_other, t.v_other, 0.0)
        return np.stack(np.broadcast_arrays(phi1, v_next_sq, -2.0 * v_next, self.w3 * phi3))

    def quadrature(self, lam: np.ndarray, t: Transitions):
        """Nodes and weights (n, T, Q) covering each step's feasible interval."""
        w1, w2, v_ref, beta = lam_to_driver(lam)
        # (n, T, 1) each: the cubic's solver works on arrays of one shape
        *args, w1, w2, w3, v_ref, beta = np.broadcast_arrays(
            *(x[..., None] for x in (t.z, t.v, t.z_other, t.v_other)),
            *(x[:, None, None] for x in (w1, w2, np.full_like(w1, self.w3), v_ref, beta)),
        )
        lo, hi = (x[..., None] for x in self.model.feasible_interval(t.v))
        minima = np.concatenate(self.model.local_minima(*args, w1, w2, w3, v_ref), axis=-1)  # (n, T, 2)
        h = 1e-4
        j = self.model.cost(
            minima[..., None] + np.array([-h, 0.0, h]), *(x[..., None] for x in (*args, w1, w2, w3, v_ref))
        )
        curvature = np.maximum((j[..., 0] - 2 * j[..., 1] + j[..., 2]) / (h * h), 2 * (w1 + w2 * self.model.dt**2))
        slope = np.abs(j[..., 2] - j[..., 0]) / (2 * h)  # not zero where a minimum sits on a bound
        # Where the density falls off: a Gaussian's width at an inner minimum, an exponential's at
        # a bound; graded panels resolve both scales.
        scale = np.minimum(_PANEL_WIDTH / np.sqrt(beta * curvature), 40.0 / (beta * slope + 1e-300))
        graded = [minima + f * scale for f in (-1.0, -0.1, 0.1, 1.0)]
        edges = np.sort(np.clip(np.concatenate([lo, hi, *graded], axis=-1), lo, hi), axis=-1)
        a, b = edges[..., :-1, None], edges[..., 1:, None]  # (n, T, panels, 1)
        nodes = 0.5 * (a + b) + 0.5 * (b - a) * _NODES
        weights = 0.5 * (b - a) * _WEIGHTS
        shape = nodes.shape[:2] + (-1,)
        return nodes.reshape(shape), weights.reshape(shape)

    def log_partition(self, lam: np.ndarray, t: Transitions, moments: bool = True):
        """``log Z`` (n, T); with ``moments``, also the expected features (n, T, 4) and their
        covariance (n, T, 4, 4)."""
        nodes, weights = self.quadrature(lam, t)
        f = self.features(nodes, Transitions(*(x[..., None] for x in t)))  # (4, n, T, Q)
        cost = np.einsum("in,inkq->nkq", lam.T, f)
        ref = cost.min(axis=-1, keepdims=True)
        mass = weights * np.exp(-(cost - ref))
        total = mass.sum(axis=-1)
        total = np.where(total > 0, total, 1.0)  # only steps with no choice, which the NLL leaves out
        log_z = np.log(total) - ref[..., 0]
        if not moments:
            return log_z, None, None
        p = mass / total[..., None]
        mean = (f * p).sum(axis=-1)
        centred = f - mean[..., None]
        weighted = centred * p
        cov = np.empty(mean.shape[1:] + (4, 4))
        for i in range(4):  # the 10 distinct entries, each one pass over the nodes
            for j in range(i, 4):
                cov[..., i, j] = cov[..., j, i] = (weighted[i] * centred[j]).sum(axis=-1)
        return log_z, np.moveaxis(mean, 0, -1), cov

    def negative_log_likelihood(self, lam: np.ndarray, t: Transitions, derivatives: bool = True):
        """Per driver (n,): the NLL summed over informative steps, and with ``derivatives`` its
        gradient (n, 4) and Hessian (n, 4, 4)."""
        valid = self.informative(t)
        f_obs = self.features(t.u, t)
        log_z, mean, cov = self.log_partition(lam, t, moments=derivatives)
        step_nll = np.einsum("in,ink->nk", lam.T, f_obs) + log_z
        nll = np.where(valid, step_nll, 0.0).sum(axis=1)
        if not derivatives:
            return nll, None, None
        grad = np.einsum("nki,nk->ni", np.moveaxis(f_obs, 0, -1) - mean, valid)
        hess = np.einsum("nkij,nk->nij", cov, valid)
        return nll, grad, hess

    def informative(self, t: Transitions) -> np.ndarray:
        """Valid steps where the driver had a choice (a step with no choice carries no information)."""
        lo, hi = self.model.feasible_interval(t.v)
        return t.valid & (hi - lo > 1e-9)

    # -- fitting --------------------------------------------------------------------------------
    def fit(self, t: Transitions, lam0: np.ndarray | None = None, max_iter: int = 60, tol: float = 1e-6) -> Estimate:
        """Maximum-likelihood drivers for the n trajectories of ``t`` (projected Newton, until a
        step lowers the NLL by less than ``tol`` per step)."""
        lam = self.initial_lam(len(t.u)) if lam0 is None else np.array(lam0, float)
        active = np.arange(len(lam))
        for _ in range(max_iter):
            sub = t.take(active)
            lam[active], decrease = self.newton_step(lam[active], sub)
            active = active[decrease > tol * np.maximum(1.0, self.informative(sub).sum(axis=1))]
            if not len(active):
                break
        return self.estimate(lam, t)

    def initial_lam(self, n: int) -> np.ndarray:
        """The prior's centre: ``w1 = w2 = 1``, ``v_ref = 13 m/s``, ``beta = 1``."""
        return np.tile(driver_to_lam(1.0, 1.0, 13.0, 1.0), (n, 1))

    def newton_step(self, lam: np.ndarray, t: Transitions):
        """One damped Newton step on every driver, within the search bounds; returns the new
        ``lam`` (n, 4) and the decrease of the NLL (n,)."""
        nll, grad, hess = self.negative_log_likelihood(lam, t)
        reg = 1e-10 * np.trace(hess, axis1=1, axis2=2)[:, None, None] + 1e-12
        step = -np.linalg.solve(hess + reg * np.eye(4), grad[..., None])[..., 0]
        alpha = np.ones(len(lam))
        out, new_nll = lam.copy(), nll.copy()
        todo = np.arange(len(lam))
        for _ in range(30):
            trial = project(lam[todo] + alpha[todo, None] * step[todo])
            sub_nll = self.negative_log_likelihood(trial, t.take(todo), derivatives=False)[0]
            ok = sub_nll <= nll[todo] + 1e-4 * np.einsum("ni,ni->n", grad[todo], trial - lam[todo])
            out[todo[ok]], new_nll[todo[ok]] = trial[ok], sub_nll[ok]
            todo = todo[~ok]
            if not len(todo):
                break
            alpha[todo] *= 0.5
        return out, nll - new_nll

    def estimate(self, lam: np.ndarray, t: Transitions) -> Estimate:
        """The drivers of ``lam`` with their log-likelihood, standard errors and identifiability."""
        nll, _, hess = self.negative_log_likelihood(lam, t)
        steps = np.maximum(self.informative(t).sum(axis=1), 1)
        w1, w2, v_ref, beta = lam_to_driver(lam)
        cov = np.linalg.pinv(hess)
        ln10 = np.log(10.0)
        jac = np.zeros((len(lam), 3, 4))  # d(log10 w1, log10 w2, v_ref) / d lam
        jac[:, 0, 0], jac[:, 0, 3] = 1.0 / (lam[:, 0] * ln10), -1.0 / (lam[:, 3] * ln10)
        jac[:, 1, 1], jac[:, 1, 3] = 1.0 / (lam[:, 1] * ln10), -1.0 / (lam[:, 3] * ln10)
        jac[:, 2, 1], jac[:, 2, 2] = -lam[:, 2] / lam[:, 1] ** 2, 1.0 / lam[:, 1]
        var = np.einsum("nij,njk,nik->ni", jac, cov, jac)
        stderr = np.sqrt(np.maximum(var, 0.0))
        at_bound = np.stack([_near(w1, W_BOUNDS), _near(w2, W_BOUNDS), _near(v_ref, V_REF_BOUNDS)], axis=1)
        identifiable = (stderr <= np.array(self.max_stderr)) & ~at_bound
        return Estimate(w1, w2, v_ref, beta, -nll / steps, stderr, identifiable)


def driver_to_lam(w1, w2, v_ref, beta=1.0) -> np.ndarray:
    """``beta (w1, w2, w2 v_ref, 1)``, the linear parameters of the likelihood (..., 4)."""
    w1, w2, v_ref, beta = np.broadcast_arrays(*(np.asarray(x, float) for x in (w1, w2, v_ref, beta)))
    return np.stack([beta * w1, beta * w2, beta * w2 * v_ref, beta], axis=-1)


def lam_to_driver(lam: np.ndarray):
    """``(w1, w2, v_ref, beta)`` from ``lam`` (n, 4)."""
    beta = lam[:, 3]
    return lam[:, 0] / beta, lam[:, 1] / beta, lam[:, 2] / lam[:, 1], beta


def project(lam: np.ndarray) -> np.ndarray:
    """``lam`` with ``w1``, ``w2``, ``v_ref`` and ``beta`` clipped to the search bounds."""
    beta = np.clip(lam[:, 3], *BETA_BOUNDS)
    w1, w2 = (np.clip(lam[:, i] / beta, *W_BOUNDS) for i in (0, 1))
    v_ref = np.clip(np.divide(lam[:, 2], lam[:, 1], out=np.zeros(len(lam)), where=lam[:, 1] > 0), *V_REF_BOUNDS)
    return driver_to_lam(w1, w2, v_ref, beta)


def _near(x: np.ndarray, bounds: tuple[float, float]) -> np.ndarray:
    lo, hi = bounds
    scale = np.log10 if lo > 0 else (lambda y: y)
    return (np.abs(scale(x) - scale(lo)) < 1e-3) | (np.abs(scale(x) - scale(hi)) < 1e-3)
