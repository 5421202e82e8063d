"""A vectorised barrier-Newton solver for many MPC problems at once (numpy, float64).

Every problem is the MPC of :mod:`agents.mpc_problem`; its only constraints are linear (the
action bounds and, through the double integrator, the speed bounds), and the CAV's speeds and
conflict offsets are affine in the plan.  So each Newton step needs an ``H x H`` system per
problem, and all of them are solved together with a Cholesky factorisation whose batch runs
along the last axis (one numpy operation per matrix column, for every problem at once).

The method is a primal log-barrier path-following: at barrier weight ``mu`` a damped Newton step
(fraction-to-the-boundary, Armijo backtracking) on ``f(u) - mu sum log(slack)``; once the Newton
decrement is small, ``mu`` shrinks, down to ``mu_final``.  Iterates stay strictly feasible, so a
converged plan satisfies the bounds exactly; its objective is within ``4 H mu_final`` of the
local optimum.  Where the exact Hessian is not positive definite (the conflict term is concave
close to the conflict point), that problem's step uses the Hessian with the concave curvature
dropped, which is.  Problems are removed from the batch as they converge.
"""

from __future__ import annotations

from typing import NamedTuple, Sequence

import numpy as np

from agents.solvers import BatchSolution, Solution
from agents.mpc_problem import (
    MPCConfig,
    MPCInstance,
    braking_plan,
    cav_rollout,
    conflict_offset,
    feasible_plan,
    stage_cost,
    stage_cost_derivatives,
)


_TINY = np.finfo(float).tiny


def batched_cholesky_solve(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``a x = b`` for a batch of symmetric matrices ``a`` (n, n, B) and ``b`` (n, B).

    Returns:
        ``(x, ok)``: ``ok`` (B,) is False where ``a`` is not numerically positive definite
        (``x`` is then meaningless there).
    """
    n = a.shape[0]
    low = np.zeros_like(a)
    ok = np.ones(a.shape[2], bool)
    for j in range(n):
        d = a[j, j] - np.einsum("kb,kb->b", low[j, :j], low[j, :j])
        ok &= d > 0
        ljj = np.sqrt(np.where(ok, d, 1.0))
        low[j, j] = ljj
        low[j + 1 :, j] = (a[j + 1 :, j] - np.einsum("ikb,kb->ib", low[j + 1 :, :j], low[j, :j])) / ljj
    y = np.empty_like(b)
    for i in range(n):
        y[i] = (b[i] - np.einsum("kb,kb->b", low[i, :i], y[:i])) / low[i, i]
    x = np.empty_like(b)
    for i in reversed(range(n)):
        x[i] = (y[i] - np.einsum("kb,kb->b", low[i + 1 :, i], x[i + 1 :])) / low[i, i]
    return x, ok


class _Point(NamedTuple):
    """Iterates (H, B) with what the method needs of them: speeds, conflict offsets, slacks
    (4, H, B) to the upper and lower action and speed bounds, cost and log-barrier (B,)."""

    u: np.ndarray
    v: np.ndarray
    own: np.ndarray
    slack: np.ndarray
    cost: np.ndarray
    log_barrier: np.ndarray  # -sum log(slack); inf where a slack is not positive

    def take(self, idx) -> "_Point":
        return _Point(*(x[..., idx] for x in self))

    def put(self, idx, other: "_Point") -> None:
        for mine, theirs in zip(self, other):
            mine[..., idx] = theirs

    def value(self, mu: np.ndarray) -> np.ndarray:
        """The barrier function ``f(u) - mu sum log(slack)``."""
        return self.cost + mu * self.log_barrier


class _Batch:
    """The data of B problems (one column each) and their affine maps from plans to states."""

    def __init__(self, solver: "BatchedSolver", z0, v0, z2_hat, v2_hat):
        cfg = solver.cfg
        self.cfg, self.maps = cfg, solver
        zeros = np.zeros((cfg.horizon, len(z0)))
        zs, vs = (np.array(x) for x in cav_rollout(z0, v0, zeros, cfg.dt))
        self.own0 = conflict_offset(zs, vs, cfg)  # (H, B): offsets and speeds of the plan u = 0
        self.v_free = vs
        self.other = conflict_offset(z2_hat, v2_hat, cfg)

    def take(self, idx: np.ndarray) -> None:
        self.own0, self.v_free, self.other = self.own0[:, idx], self.v_free[:, idx], self.other[:, idx]

    def evaluate(self, u: np.ndarray, idx=slice(None)) -> _Point:
        """Everything about plans ``u`` (H, B) of the problems ``idx``."""
        c = self.cfg
        v = self.v_free[:, idx] + self.maps.speed_map @ u
        own = self.own0[:, idx] + self.maps.offset_map @ u
        slack = np.stack([c.u_max - u, u - c.u_min, c.v_max - v, v - c.v_min])
        inside = np.all(slack > 0, axis=(0, 1))
        # The product of a step's four slacks stays within float64 range (each lies in 1e-16..30),
        # and takes a quarter of the logarithms.
        log_barrier = np.where(inside, -np.log(np.maximum(np.where(inside, slack.prod(axis=0), 1.0), _TINY)).sum(axis=0), np.inf)
        return _Point(u, v, own, slack, stage_cost(u, v, own, self.other[:, idx], c).sum(axis=0), log_barrier)


class BatchedSolver:
    """Many MPC problems at once; the same interface as the CasADi solvers plus :meth:`solve_batch`.

    Args:
        cfg: the MPC.
        mu_initial: first barrier weight (the objective's units).
        mu_final: last barrier weight; the objective is within ``4 H mu_final`` of the optimum.
            The defaults (0.1 down to 1e-8, shrinking 20-fold, ``centring`` 1e3) were chosen on
            closed-loop time: about half the time of 1.0 to 1e-9 by tenfold with ``centring``
            10, with the same benchmark outcomes and objectives within 3e-11 relative of
            IPOPT's on 1000 random instances.
        mu_stall: below this weight, a start whose line search can no longer make progress
            (float64 precision reached) counts as converged.
        shrink: factor on ``mu`` once a barrier problem is solved (``mu^1.5`` when smaller).
        max_iter: Newton steps before a start counts as failed.
        interior: how far each guess is pulled towards a strictly feasible plan before the first
            step (the barrier needs a strictly feasible start; guesses often sit on a bound).
        centring: a barrier problem counts as solved, and ``mu`` shrinks, once the Newton
            decrement (objective units) is below ``centring * mu``.  At the last weight that is
            1e-5 against objectives of order 1e3, so the tolerance stays tight.
    """

    name = "batched"

    def __init__(self, cfg: MPCConfig, mu_initial: float = 0.1, mu_final: float = 1e-8, mu_stall: float = 1e-6,
                 shrink: float = 0.05, max_iter: int = 100, interior: float = 1e-2, centring: float = 1e3):
        self.cfg = cfg
        self.mu_initial, self.mu_final, self.mu_stall = mu_initial, mu_final, mu_stall
        self.shrink, self.max_iter, self.interior, self.centring = shrink, max_iter, interior, centring
        h = cfg.horizon
        zs, vs = (np.array(x) for x in cav_rollout(0.0, 0.0, np.eye(h), cfg.dt))
        self.speed_map = vs  # (H, H): d v_{k+1} / d u_j, from the dynamics themselves
        self.offset_map = conflict_offset(zs, vs, cfg) - conflict_offset(0.0, 0.0, cfg)  # its linear part
        # Outer products of the maps' rows, flattened, so that sum_k w_k m_k m_k^T is one matmul.
        self._speed_outer = np.einsum("ki,kj->ijk", vs, vs).reshape(h * h, h)
        self._offset_outer = np.einsum("ki,kj->ijk", self.offset_map, self.offset_map).reshape(h * h, h)
        self._constant_hessian = 2 * cfg.omega1 * np.eye(h) + 2 * cfg.omega2 * vs.T @ vs
        self.failed_starts = 0

    # -- the interface shared with the CasADi solvers -------------------------------------------------
    def solve(self, instance: MPCInstance, guesses: Sequence[np.ndarray]):
        """Best plan over ``guesses`` for one problem."""
        out = self.solve_batch(np.array([instance.z0]), np.array([instance.v0]), np.asarray(instance.z2_hat)[None],
                               np.asarray(instance.v2_hat)[None], np.asarray(guesses, float)[None])
        return Solution(out.u[0], float(out.objective[0]), bool(out.success[0]), bool(out.fallback[0]),
                        starts=int(out.success[0]))

    def solve_batch(self, z0, v0, z2_hat, v2_hat, guesses) -> BatchSolution:
        """Solve ``n`` problems from ``G`` starts each and keep each problem's best.

        Args:
            z0, v0: (n,) CAV position (m) and speed (m/s).
            z2_hat, v2_hat: (n, H) predicted HDV positions and speeds at steps 1..H.
            guesses: (n, G, H) initial plans, m/s^2.
        """
        z0, v0 = np.asarray(z0, float), np.asarray(v0, float)
        n, g, h = np.shape(guesses)
        rep = lambda x: np.repeat(np.asarray(x, float), g, axis=0)  # noqa: E731  one column per start
        u0 = np.asarray(guesses, float).reshape(n * g, h).T
        u, value, converged = self._solve_starts(rep(z0), rep(v0), rep(z2_hat).T, rep(v2_hat).T, u0)
        self.failed_starts += int(np.count_nonzero(~converged))
        value = np.where(converged, value, np.inf).reshape(n, g)
        best = np.argmin(value, axis=1)
        plans = u.T.reshape(n, g, h)[np.arange(n), best]
        objective = value[np.arange(n), best]
        failed = ~np.isfinite(objective)
        if failed.any():
            plans[failed] = braking_plan(v0[failed], self.cfg).T
            objective[failed] = self.objective(plans[failed], z0[failed], v0[failed], z2_hat[failed], v2_hat[failed])
        return BatchSolution(plans, objective, ~failed, failed)

    def objective(self, u, z0, v0, z2_hat, v2_hat) -> np.ndarray:
        """MPC objectives (n,) of plans ``u`` (n, H) for the problems' data."""
        batch = _Batch(self, np.asarray(z0, float), np.asarray(v0, float), np.asarray(z2_hat).T, np.asarray(v2_hat).T)
        return batch.evaluate(np.asarray(u, float).T).cost

    # -- the barrier method ---------------------------------------------------------------------------
    def _strictly_feasible(self, u: np.ndarray, v0: np.ndarray) -> np.ndarray:
        """Guesses clipped to the bounds, then pulled a little towards a plan strictly inside them."""
        c = self.cfg
        centre = np.zeros_like(u)
        centre[0] = np.clip((0.5 * (c.v_min + c.v_max) - v0) / c.dt, 0.5 * c.u_min, 0.5 * c.u_max)
        return (1 - self.interior) * feasible_plan(u, v0, c) + self.interior * centre

    def _solve_starts(self, z0, v0, z2_hat, v2_hat, u0):
        """Run the barrier method on B columns; returns plans (H, B), objectives (B,), converged (B,)."""
        batch = _Batch(self, z0, v0, z2_hat, v2_hat)
        point = batch.evaluate(self._strictly_feasible(u0, v0))
        b = point.u.shape[1]
        out_u, converged = point.u.copy(), np.zeros(b, bool)
        mu = np.full(b, self.mu_initial)
        active = np.arange(b)
        for _ in range(self.max_iter):
            step, decrement = self._newton_step(batch, point, mu)
            point, moved = self._line_search(batch, point, step, mu, decrement)
            centred = decrement <= self.centring * mu  # centring only as tight as the barrier weight warrants
            # A step that no longer decreases the barrier function at a small weight means the
            # iterate sits at the limit of float64 precision: as good as converged.
            done = (centred & (mu <= self.mu_final)) | (~moved & (mu <= self.mu_stall))
            failed = (~moved & ~centred & ~done) | ~np.isfinite(decrement)
            mu = np.where(centred, np.maximum(np.minimum(mu * self.shrink, mu**1.5), self.mu_final), mu)
            out_u[:, active[done]] = point.u[:, done]
            converged[active[done]] = True
            keep = ~done & ~failed
            if not keep.any():
                break
            active, point, mu = active[keep], point.take(keep), mu[keep]
            batch.take(keep)
        return out_u, _Batch(self, z0, v0, z2_hat, v2_hat).evaluate(out_u).cost, converged

    def _newton_step(self, batch: _Batch, p: _Point, mu: np.ndarray):
        """Newton direction (H, B) on the barrier problems and the Newton decrement (B,)."""
        d_u, d_v, d_own, dd_own = stage_cost_derivatives(p.u, p.v, p.own, batch.other, self.cfg)
        inv = 1.0 / p.slack
        grad = d_u + mu * (inv[0] - inv[1]) + self.speed_map.T @ (d_v + mu * (inv[2] - inv[3])) + self.offset_map.T @ d_own
        h = self.cfg.horizon
        inv2 = inv * inv
        base = self._constant_hessian.reshape(h * h, 1) + self._speed_outer @ (mu * (inv2[2] + inv2[3]))
        base = base.reshape(h, h, -1)
        diag = np.arange(h)
        base[diag, diag] += mu * (inv2[0] + inv2[1])
        # A start whose system is too ill-conditioned for float64 gets a non-finite step; it is
        # then dropped as failed (the other starts and the braking fallback remain), so the
        # overflow there is expected, not an error.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            step, ok = batched_cholesky_solve(base + (self._offset_outer @ dd_own).reshape(h, h, -1), -grad)
            if not ok.all():
                convex = base[..., ~ok] + (self._offset_outer @ np.maximum(dd_own[:, ~ok], 0.0)).reshape(h, h, -1)
                step[:, ~ok] = batched_cholesky_solve(convex, -grad[:, ~ok])[0]
            return step, -np.einsum("kb,kb->b", grad, step)

    def _line_search(self, batch: _Batch, p: _Point, step, mu, decrement, tries: int = 30):
        """Damped step: 99 % of the way to the nearest bound at most, then Armijo backtracking.

        Returns the new iterates and (B,) whether each one moved.
        """
        v_step = self.speed_map @ step
        rate = np.stack([step, -step, v_step, -v_step])  # how fast each slack shrinks along the step
        with np.errstate(divide="ignore", invalid="ignore"):
            limit = np.where(rate > 0, p.slack / rate, np.inf).min(axis=(0, 1))
        alpha = np.minimum(1.0, 0.99 * limit)
        f0 = p.value(mu)
        todo = np.arange(p.u.shape[1])
        out, moved = p, np.ones(len(todo), bool)  # columns still to try are never overwritten
        for _ in range(tries):
            with np.errstate(invalid="ignore", over="ignore"):  # a non-finite step never passes; it fails the start
                trial = batch.evaluate(p.u[:, todo] + alpha[todo] * step[:, todo], todo)
            accept = trial.value(mu[todo]) <= f0[todo] - 1e-4 * alpha[todo] * decrement[todo]
            out.put(todo[accept], trial.take(accept))
            todo = todo[~accept]
            if not len(todo):
                break
            alpha[todo] *= 0.5
        moved[todo] = False
        return out, moved
