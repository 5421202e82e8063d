"""A primal-dual interior-point solver for many MPC problems at once (float64): numpy, and compiled.

Every problem is the MPC of :mod:`agents.mpc_problem`; its only constraints are linear (the
action bounds and, through the double integrator, the speed bounds), and the CAV's speeds and
conflict offsets are affine in the plan.  So each Newton step needs an ``H x H`` system per
problem, and all of them are solved together with a Cholesky factorisation whose batch runs
along the last axis (one numpy operation per matrix column, for every problem at once).

The method follows the barrier path of ``f(u) - mu sum log(slack)`` with a multiplier estimate
for every bound (primal-dual, as IPOPT does): each Newton system uses the multipliers' curvature
``lambda / slack``, which extrapolates well when ``mu`` shrinks, where a purely primal step
(curvature ``mu / slack^2``) keeps running into the bounds it should approach.  Where the bounds
cut a Newton step short, a projected step (each action clipped short of its own bound and of
its speed's) is tried first; otherwise a step goes 99 % of the way to the nearest bound at most,
then backtracks (Armijo) on the barrier function.  Either way the barrier function decreases.
Once the Newton decrement and the complementarity ``lambda slack - mu`` are small, ``mu``
shrinks, down to the stopping weight.  Iterates stay strictly feasible, so a converged plan satisfies the
bounds exactly; its objective is within ``4 H mu`` of the local optimum at the last weight ``mu``.
Where the exact Hessian is not positive definite (the conflict term is concave close to the
conflict point), that problem's step uses the Hessian with the concave curvature dropped, which
is.  Starts leave the batch as they converge, or are abandoned once another start of their
problem has converged long enough before to a lower objective than theirs (``patience``).

This module's numpy implementation is the reference; :mod:`agents.ipm_kernel` runs the same
method compiled, a problem at a time, and is what :class:`BatchedSolver` uses by default.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Sequence
from typing import NamedTuple

import numba
import numpy as np
from threadpoolctl import ThreadpoolController

from agents import ipm_kernel
from agents.mpc_problem import (
    BatchSolution,
    MPCConfig,
    Solution,
    braking_plan,
    cav_rollout,
    conflict_offset,
    feasible_plan,
    stage_cost,
    stage_cost_derivatives,
)

_TINY = np.finfo(float).tiny
PROBLEMS_A_THREAD = 64
"""The compiled solver splits a batch over numba's threads (``numba.set_num_threads``), at least
this many problems a thread: below it, waking a thread costs more than it saves."""
PARALLEL_CALLS = threading.Lock()
"""Held around every call of a parallel (``prange``) kernel: numba's default thread pool takes
one parallel call at a time."""


def batched_cholesky_solve(system: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``a x = b`` for a batch of symmetric matrices, given as ``system`` (n + 1, n, B):
    rows ``0..n-1`` hold the matrices ``a`` (only their lower triangles are read), row ``n`` the
    right-hand sides ``b``.

    The right-hand side rides along as an extra row of the factorisation, so that the forward
    substitution comes out of it as the last row of the factor; the batch runs along the last
    axis, a few numpy operations per column of the matrix for every problem at once.

    Returns:
        ``(x, ok)``: ``x`` (n, B); ``ok`` (B,) is False where ``a`` is not numerically positive
        definite (``x`` is then meaningless there).
    """
    n = system.shape[1]
    low = np.empty_like(system)
    # A pivot that is not positive leaves NaN (or inf) in its own problem's column only.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for j in range(n):
            col = low[j:, j]
            if j:
                np.subtract(system[j:, j], np.einsum("ikb,kb->ib", low[j:, :j], low[j, :j]), out=col)
            else:
                col[...] = system[:, 0]
            np.divide(col, np.sqrt(col[0]), out=col)
        pivots = low[np.arange(n), np.arange(n)]
        ok = np.all(pivots > 0, axis=0)
        x, y = np.empty((n, system.shape[2])), low[n]
        np.divide(y[n - 1], pivots[n - 1], out=x[n - 1])
        for i in reversed(range(n - 1)):
            np.subtract(y[i], np.einsum("kb,kb->b", low[i + 1 : n, i], x[i + 1 :]), out=x[i])
            np.divide(x[i], pivots[i], out=x[i])
    return x, ok


class _Point(NamedTuple):
    """Iterates of B problems, one column each.

    ``x`` (2H, B) stacks the plan over its speeds, so that every bound is on one entry of ``x``;
    ``slack`` (2, 2H, B) holds the distances to the upper and the lower bounds, ``lam`` their
    multipliers; ``own`` (H, B) the CAV's conflict offsets; ``cost`` and ``log_barrier`` (B,)
    the objective and ``-sum log(slack)`` (inf where a slack is not positive).
    """

    x: np.ndarray
    own: np.ndarray
    slack: np.ndarray
    lam: np.ndarray
    cost: np.ndarray
    log_barrier: np.ndarray

    def take(self, idx) -> _Point:
        return _Point(*(_columns(a, idx) for a in self))

    def value(self, mu: np.ndarray) -> np.ndarray:
        """The barrier function ``f(u) - mu sum log(slack)``."""
        return self.cost + mu * self.log_barrier


class _Direction(NamedTuple):
    """A Newton direction: in ``x`` (the slacks move by ``-x`` and ``x``), in the conflict offsets,
    and the multipliers' step."""

    x: np.ndarray
    own: np.ndarray
    lam: np.ndarray
    decrement: np.ndarray  # (B,) the Newton decrement, objective units


class _Batch:
    """The data of B problems (one column each): bounds, the HDV's offsets and the plan-free rollout."""

    def __init__(self, solver: BatchedSolver, z0, v0, z2_hat, v2_hat):
        cfg = solver.cfg
        h = cfg.horizon
        self.cfg, self.maps = cfg, solver
        zs, vs = (np.array(x) for x in cav_rollout(z0, v0, np.zeros((h, len(z0))), cfg.dt))
        self.own0, self.v_free = conflict_offset(zs, vs, cfg), vs  # (H, B): offsets and speeds of the plan u = 0
        self.other = np.ascontiguousarray(conflict_offset(z2_hat, v2_hat, cfg))  # (P, H, B); C order: see _columns
        self.v0 = v0
        self.upper = np.repeat([[cfg.u_max], [cfg.v_max]], h, axis=0)  # (2H, 1), the bounds on x
        self.lower = np.repeat([[cfg.u_min], [cfg.v_min]], h, axis=0)

    def take(self, idx: np.ndarray) -> None:
        """Keep the problems ``idx`` of what the iterations use (the rollout serves the first point only)."""
        self.other, self.v0 = _columns(self.other, idx), self.v0[idx]

    def state(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x`` (plans ``u`` (H, B) over their speeds) and the conflict offsets ``own``."""
        return np.concatenate([u, self.v_free + self.maps.speed_map @ u]), self.own0 + self.maps.offset_map @ u

    def point(self, u: np.ndarray, mu: np.ndarray) -> _Point:
        """The iterates at plans ``u`` strictly inside the bounds, with the multipliers ``mu / slack``
        of the barrier path."""
        x, own = self.state(u)
        slack, cost, log_barrier = self.evaluate(x, own)
        return _Point(x, own, slack, mu / slack, cost, log_barrier)

    def cost(self, u: np.ndarray) -> np.ndarray:
        """The objectives (B,) of plans ``u`` (H, B)."""
        return self.evaluate(*self.state(u))[1]

    def evaluate(self, x: np.ndarray, own: np.ndarray, idx: np.ndarray | None = None):
        """Slacks (2, 2H, B), objectives and ``-sum log(slack)`` (B,) at ``x`` and ``own`` of the problems ``idx``."""
        h = self.cfg.horizon
        slack = np.empty((2,) + x.shape)
        np.subtract(self.upper, x, out=slack[0])
        np.subtract(x, self.lower, out=slack[1])
        pairs = slack[0] * slack[1]
        inside = np.all(pairs > 0, axis=0)  # a pair's slacks cannot both be negative: upper > lower
        # The product of a step's four slacks stays within float64 range (each lies in 1e-16..30),
        # and takes a quarter of the logarithms.
        prod = np.where(inside, pairs[:h] * pairs[h:], 1.0)
        log_barrier = np.where(inside, -np.log(np.maximum(prod, _TINY)).sum(axis=0), np.inf)
        other = self.other if idx is None else _columns(self.other, idx)
        return slack, stage_cost(x[:h], x[h:], own, other, self.cfg).sum(axis=0), log_barrier


def _row_outer_products(m: np.ndarray) -> np.ndarray:
    """``m_k m_k^T`` of every row ``m_k`` of the (K, h) matrix ``m``, as (h * h, K) columns."""
    h = m.shape[1]
    return np.einsum("ki,kj->ijk", m, m).reshape(h * h, -1)


class BatchedSolver:
    """Many MPC problems at once; the same interface as the CasADi solvers plus :meth:`solve_batch`.

    Args:
        cfg: the MPC.
        mu_initial: first barrier weight (the objective's units).
        mu_final: least barrier weight; the objective is within ``4 H mu`` of the optimum.
        rel_tol: a start stops at the weight ``max(mu_final, rel_tol |f| / (4 H))``, so that its
            objective ``f`` is within ``rel_tol`` of the local optimum, relatively.
        mu_stall: below this weight, a start whose line search can no longer make progress
            (float64 precision reached) counts as converged.
        shrink: factor on ``mu`` once a barrier problem is solved (``mu^1.5`` when smaller).
        max_iter: Newton steps before a start counts as failed.
        interior: how far each guess is pulled towards a strictly feasible plan before the first
            step (the barrier needs a strictly feasible start; guesses often sit on a bound).
        centring: a barrier problem counts as solved, and ``mu`` shrinks, once the Newton
            decrement (objective units) is below ``centring * mu`` and every product
            ``lambda slack`` is within ``complementarity * mu`` of ``mu``.
        complementarity: see ``centring``.
        dual_spread: the multipliers are kept within ``[mu / (k slack), k mu / slack]``, ``k``
            this factor, so that they cannot drift from the barrier path (IPOPT's safeguard).
        projection: in a projected step, how close to its bound an action or a speed may come,
            as a fraction of its distance now (see :meth:`_line_search`); ``None``: no projected
            steps.  It saves most of the Newton steps of starts that cross the box (hard braking
            ending near full acceleration), one action at a time otherwise.
        patience: a start still running this many Newton steps after another start of its
            problem converged, and whose objective is still above that start's, is abandoned;
            ``None``: never.  The last few starts of a batch cost a whole step of numpy calls
            each, so abandoning hopeless ones shortens the loop (docs/performance.md).
        compiled: run the method compiled (:mod:`agents.ipm_kernel`, a problem at a time: 70
            times faster for one problem, 2.6 times at N = 1000, docs/performance.md); a batch
            of ``2 * PROBLEMS_A_THREAD`` problems or more is split over numba's threads.
            ``False``: the numpy implementation here, the reference the compiled one is tested
            against.  Their plans agree to 1e-8 but where one stops a Newton step earlier on a
            flat optimum (up to 7e-8, the same objective to 1e-12).

    Attributes:
        failed_starts: starts that did not converge, over the solver's life (abandoned ones apart).
        abandoned_starts: starts given up under ``patience``, over the solver's life.
        newton_steps: Newton steps over the solver's life, one per start per iteration.
    """

    name = "batched"

    def __init__(
        self,
        cfg: MPCConfig,
        mu_initial: float = 0.1,
        mu_final: float = 1e-8,
        rel_tol: float = 1e-8,
        mu_stall: float = 1e-6,
        shrink: float = 0.05,
        max_iter: int = 100,
        interior: float = 1e-2,
        centring: float = 1e4,
        complementarity: float = 10.0,
        dual_spread: float = 1e10,
        projection: float | None = 0.01,
        patience: int | None = 5,
        compiled: bool = True,
    ):
        self.cfg = cfg
        self.mu_initial, self.mu_final, self.rel_tol, self.mu_stall = mu_initial, mu_final, rel_tol, mu_stall
        self.shrink, self.max_iter, self.interior = shrink, max_iter, interior
        self.centring, self.complementarity, self.dual_spread = centring, complementarity, dual_spread
        self.projection, self.patience, self.compiled = projection, patience, compiled
        h = cfg.horizon
        zs, vs = (np.array(x) for x in cav_rollout(0.0, 0.0, np.eye(h), cfg.dt))
        self.speed_map = vs  # (H, H): d v_{k+1} / d u_j, from the dynamics themselves
        self.offset_map = conflict_offset(zs, vs, cfg) - conflict_offset(0.0, 0.0, cfg)  # its linear part
        # The Hessian in u, flattened, is linear in the bounds' curvature on the actions and the
        # speeds and in the conflict term's second derivatives (sum_k w_k m_k m_k^T over the rows
        # m_k of the maps), plus a constant: one matmul for all of it.
        self._offset_outer = _row_outer_products(self.offset_map)
        constant = (2 * cfg.omega1 * np.eye(h) + 2 * cfg.omega2 * vs.T @ vs).reshape(h * h, 1)
        self._hessian_map = np.concatenate(
            [_row_outer_products(np.eye(h)), _row_outer_products(vs), self._offset_outer, constant], axis=1
        )
        # (H, 3H): minus the chain rule from the derivatives in (x, own) to those in u.
        self._descent_map = -np.concatenate([np.eye(h), vs, self.offset_map]).T
        self._maps = np.ascontiguousarray(np.stack([vs, self.offset_map, constant.reshape(h, h)]))
        problem = ipm_kernel.Problem(*(float(getattr(cfg, f)) for f in ipm_kernel.Problem._fields))
        options = ipm_kernel.Options(
            float(mu_initial), float(mu_final), float(rel_tol), float(mu_stall), float(shrink), int(max_iter),
            float(interior), float(centring), float(complementarity), float(dual_spread),
            -1.0 if projection is None else float(projection), -1 if patience is None else int(patience),
        )  # fmt: skip
        self._kernel_args = ipm_kernel.packed(problem, options)
        self.failed_starts = self.abandoned_starts = self.newton_steps = 0

    # -- the interface shared with the CasADi solvers -------------------------------------------------
    def solve(self, instance, guesses: Sequence[np.ndarray]) -> Solution:
        """Best plan over ``guesses`` for one problem (an :class:`~agents.mpc_problem.MPCInstance`)."""
        out = self.solve_batch(
            np.array([instance.z0]),
            np.array([instance.v0]),
            np.asarray(instance.z2_hat)[None],
            np.asarray(instance.v2_hat)[None],
            np.asarray(guesses, float)[None],
        )
        return Solution(
            out.u[0], float(out.objective[0]), bool(out.success[0]), bool(out.fallback[0]), starts=int(out.success[0])
        )

    def solve_batch(self, z0, v0, z2_hat, v2_hat, guesses) -> BatchSolution:
        """Solve ``n`` problems from ``G`` starts each and keep each problem's best.

        Args:
            z0, v0: (n,) CAV position (m) and speed (m/s).
            z2_hat, v2_hat: (n, H) predicted HDV positions and speeds at steps 1..H, or (n, P, H)
                those of the ``P`` HDVs each problem weighs (the last row the leader's,
                :func:`~agents.mpc_problem.leader_row`, with ``MPCConfig.leader``).
            guesses: (n, G, H) initial plans, m/s^2.
        """
        z0, v0 = np.asarray(z0, float), np.asarray(v0, float)
        z2_hat, v2_hat = (_with_partners(np.asarray(a, float)) for a in (z2_hat, v2_hat))
        guesses = np.asarray(guesses, float)
        abandoned = self.abandoned_starts
        plans, objective, unconverged = self._best_starts(z0, v0, z2_hat, v2_hat, guesses)
        self.failed_starts += unconverged - (self.abandoned_starts - abandoned)
        failed = ~np.isfinite(objective)
        if failed.any():
            plans[failed] = braking_plan(v0[failed], self.cfg).T
            objective[failed] = self.objective(plans[failed], z0[failed], v0[failed], z2_hat[failed], v2_hat[failed])
        return BatchSolution(plans, objective, ~failed, failed)

    def _best_starts(self, z0, v0, z2_hat, v2_hat, guesses) -> tuple[np.ndarray, np.ndarray, int]:
        """Each problem's best start: its plan (n, H) and objective (n,), inf where none
        converged; and the number of starts that did not."""
        if self.compiled:
            return ipm_kernel.best_starts(*self._compiled_starts(z0, v0, z2_hat, v2_hat, guesses))
        with _one_blas_thread():
            plans, value = self._numpy_starts(z0, v0, z2_hat, v2_hat, guesses)
        best, rows = value.argmin(axis=1), np.arange(len(z0))
        return plans[rows, best], value[rows, best], int(np.count_nonzero(np.isinf(value)))

    def _numpy_starts(self, z0, v0, z2_hat, v2_hat, guesses):
        """Every start's plan (n, G, H) and objective (n, G), inf where it did not converge, in
        numpy (:meth:`_solve_starts`)."""
        n, g, h = guesses.shape

        def rep(x):  # one column per start
            return np.repeat(x, g, axis=0)

        u0 = np.ascontiguousarray(guesses.reshape(n * g, h).T)  # C order: see _columns
        u, value, converged = self._solve_starts(
            rep(z0), rep(v0), _problems_last(rep(z2_hat)), _problems_last(rep(v2_hat)), u0, np.repeat(np.arange(n), g)
        )
        return u.T.reshape(n, g, h), np.where(converged, value, np.inf).reshape(n, g)

    def _compiled_starts(self, z0, v0, z2_hat, v2_hat, guesses):
        """:meth:`_numpy_starts` compiled (:func:`agents.ipm_kernel.solve_problems`)."""
        # C-contiguous arguments only: a strided one would compile (and cache) another signature.
        z0, v0, guesses = (np.ascontiguousarray(a) for a in (z0, v0, guesses))
        offsets = conflict_offset(z2_hat, v2_hat, self.cfg)
        # the leader's row apart: without one the kernel is compiled with no trace of its term
        other = np.ascontiguousarray(offsets[:, :-1] if self.cfg.leader else offsets)
        lead = np.ascontiguousarray(offsets[:, -1]) if self.cfg.leader else None
        u, value, counts = np.empty_like(guesses), np.empty(guesses.shape[:2]), np.zeros(2, np.int64)
        args = (z0, v0, other, lead, guesses, self._kernel_args, self._maps, u, value, counts)
        blocks = len(z0) // PROBLEMS_A_THREAD
        if blocks > 1 and (blocks := min(numba.get_num_threads(), blocks)) > 1:  # asking numba takes 2 µs
            with PARALLEL_CALLS:
                ipm_kernel.solve_problems_parallel(*args, blocks)
        else:
            ipm_kernel.solve_problems(*args)
        self.newton_steps += int(counts[0])
        self.abandoned_starts += int(counts[1])
        return u, value

    def objective(self, u, z0, v0, z2_hat, v2_hat) -> np.ndarray:
        """MPC objectives (n,) of plans ``u`` (n, H) for the problems' data (as :meth:`solve_batch`)."""
        z2_hat, v2_hat = (_problems_last(_with_partners(np.asarray(a, float))) for a in (z2_hat, v2_hat))
        with _one_blas_thread():
            batch = _Batch(self, np.asarray(z0, float), np.asarray(v0, float), z2_hat, v2_hat)
            return batch.cost(np.asarray(u, float).T)

    # -- the interior-point method --------------------------------------------------------------------
    def _strictly_feasible(self, u: np.ndarray, v0: np.ndarray) -> np.ndarray:
        """Guesses clipped to the bounds, then pulled a little towards a plan strictly inside them."""
        c = self.cfg
        centre = np.zeros_like(u)
        centre[0] = np.clip((0.5 * (c.v_min + c.v_max) - v0) / c.dt, 0.5 * c.u_min, 0.5 * c.u_max)
        return (1 - self.interior) * feasible_plan(u, v0, c) + self.interior * centre

    def _solve_starts(self, z0, v0, z2_hat, v2_hat, u0, problem=None):
        """Run the method on B columns; returns plans (H, B), objectives (B,), converged (B,).

        ``problem`` (B,) says which problem each column is a start of (for ``patience``); by
        default each column is a problem of its own.
        """
        h = self.cfg.horizon
        batch = _Batch(self, z0, v0, z2_hat, v2_hat)
        mu = np.full(len(z0), self.mu_initial)
        point = batch.point(self._strictly_feasible(u0, v0), mu)
        out_u, converged = point.x[:h].copy(), np.zeros(len(z0), bool)
        active = np.arange(len(z0))
        problem = active if problem is None else np.asarray(problem)
        solved_at = np.full(problem.max(initial=0) + 1, -1)  # the step at which a problem's first start converged
        best = np.full(problem.max(initial=0) + 1, np.inf)  # and the best objective its starts converged to
        for step_index in range(self.max_iter):
            self.newton_steps += len(active)
            step = self._direction(batch, point, mu)
            point, moved = self._line_search(batch, point, step, mu)
            complementarity = np.abs(point.lam * point.slack - mu).max(axis=(0, 1))
            # Centring only as tight as the barrier weight warrants.
            centred = (step.decrement <= self.centring * mu) & (complementarity <= self.complementarity * mu)
            mu_stop = np.maximum(self.mu_final, self.rel_tol * np.abs(point.cost) / (4 * h))
            # A step that no longer decreases the barrier function at a small weight means the
            # iterate sits at the limit of float64 precision: as good as converged.
            done = (centred & (mu <= mu_stop)) | (~moved & (mu <= self.mu_stall))
            failed = (~moved & ~centred & ~done) | ~np.isfinite(step.decrement)
            if self.patience is not None:
                mine = problem[active]
                first = mine[done]
                solved_at[first[solved_at[first] < 0]] = step_index
                np.minimum.at(best, first, point.cost[done])
                # Never true for a problem none of whose starts converged: its best is inf.
                late = ~done & ~failed & (step_index - solved_at[mine] >= self.patience) & (point.cost > best[mine])
                self.abandoned_starts += int(np.count_nonzero(late))
                failed |= late
            mu = np.where(centred, np.maximum(np.minimum(mu * self.shrink, mu**1.5), mu_stop), mu)
            out_u[:, active[done]] = point.x[:h, done]
            converged[active[done]] = True
            keep = ~done & ~failed
            if not keep.any():
                break
            if not keep.all():
                active, point, mu = active[keep], point.take(keep), mu[keep]
                batch.take(keep)
        return out_u, _Batch(self, z0, v0, z2_hat, v2_hat).cost(out_u), converged

    def _direction(self, batch: _Batch, p: _Point, mu: np.ndarray) -> _Direction:
        """The primal-dual Newton direction on the barrier problems."""
        h, n = self.cfg.horizon, len(mu)
        d_u, d_v, d_own, dd_own = stage_cost_derivatives(p.x[:h], p.x[h:], p.own, batch.other, self.cfg)
        inv = 1.0 / p.slack
        curvature = p.lam * inv  # of each bound's barrier term, lambda / slack
        system = np.empty((h + 1, h, n))  # the Hessian over minus the gradient, for batched_cholesky_solve
        weights = np.concatenate([curvature.sum(axis=0), dd_own, np.ones((1, n))])
        np.matmul(self._hessian_map, weights, out=system[:h].reshape(h * h, n))
        gradients = np.concatenate([np.concatenate([d_u, d_v]) + mu * (inv[0] - inv[1]), d_own])
        np.matmul(self._descent_map, gradients, out=system[h])
        # A start whose system is too ill-conditioned for float64 gets a non-finite step; it is
        # then dropped as failed (the other starts and the braking fallback remain), so the
        # overflow there is expected, not an error.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            du, ok = batched_cholesky_solve(system)
            if not ok.all():
                bad = np.flatnonzero(~ok)
                convex = _columns(system, bad)
                convex[:h] -= (self._offset_outer @ np.minimum(_columns(dd_own, bad), 0.0)).reshape(h, h, -1)
                du[:, bad] = _solve_convex(convex)
            dx = np.concatenate([du, self.speed_map @ du])
            d_lam = mu * inv - p.lam  # then minus lambda / slack times the slacks' step, (-dx, dx)
            d_lam[0] += curvature[0] * dx
            d_lam[1] -= curvature[1] * dx
            return _Direction(dx, self.offset_map @ du, d_lam, np.einsum("kb,kb->b", system[h], du))

    def _line_search(self, batch: _Batch, p: _Point, step: _Direction, mu, tries: int = 30):
        """Where the bounds cut the Newton step short, first a projected step: every action takes
        its full step, clipped to ``projection`` of its distance to the bound it would cross,
        and so is the speed it leads to (see :meth:`_projected`).  Near a bang-bang plan, that
        lets many actions reach their bounds in one iteration, where the damped step lets one
        at a time.  Where it fails the damped step's test, or the bounds
        do not cut the step: the damped step, 99 % of the way to the nearest bound at most, then
        Armijo backtracking on the barrier function, ``tries`` trial steps in all at most.  The
        multipliers take their own step, 99 % of the way to zero at most.

        Returns the new iterates and (B,) whether each one moved.
        """
        alpha = np.minimum(1.0, 0.99 * _step_to_bounds(p.slack, step.x))
        f0 = p.value(mu)
        dx, d_own = alpha * step.x, alpha * step.own
        cut = alpha < 1.0 if self.projection is not None else np.zeros(len(mu), bool)
        if cut.any():
            dx[:, cut], d_own[:, cut] = self._projected(batch, p, step, cut)
        # Every column's first trial together, then the backtracking of those it failed.
        with np.errstate(invalid="ignore", over="ignore"):  # a non-finite step never passes; it fails the start
            new = [p.x + dx, p.own + d_own]
            new += batch.evaluate(*new)
        todo = np.flatnonzero(~(new[3] + mu * new[4] <= f0 - 1e-4 * alpha * step.decrement))
        alpha[todo[~cut[todo]]] *= 0.5  # the damped step of a column cut short is still to try
        todo = self._backtrack(batch, p, step, mu, f0, new, todo, alpha, tries - 1)
        moved = np.ones(len(mu), bool)
        moved[todo] = False
        for mine, before in zip(new, (p.x, p.own, p.slack, p.cost, p.log_barrier)):
            mine[..., todo] = before[..., todo]
        x, own, slack, cost, log_barrier = new
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            lam = p.lam + np.minimum(1.0, 0.99 * _step_to_boundary(p.lam, step.lam)) * step.lam
            lam = np.clip(lam * slack, mu / self.dual_spread, self.dual_spread * mu) / slack
        return _Point(x, own, slack, lam, cost, log_barrier), moved

    def _projected(self, batch: _Batch, p: _Point, step: _Direction, cols: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The projected step of the columns ``cols``, in ``x`` and in the conflict offsets: the
        actions clipped to ``projection`` of their distances to their bounds, then each speed in
        turn likewise (which moves its action)."""
        c, h = self.cfg, self.cfg.horizon
        slack, u = _columns(p.slack, cols), _columns(p.x[:h], cols)
        upper = batch.upper - self.projection * slack[0]
        lower = batch.lower + self.projection * slack[1]
        increments = c.dt * np.clip(u + _columns(step.x[:h], cols), lower[:h], upper[:h])
        speeds = np.empty((h + 1,) + u.shape[1:])
        speeds[0] = batch.v0[cols]
        for k in range(h):
            np.clip(speeds[k] + increments[k], lower[h + k], upper[h + k], out=speeds[k + 1])
        du = np.diff(speeds, axis=0) / c.dt - u
        return np.concatenate([du, self.speed_map @ du]), self.offset_map @ du

    @staticmethod
    def _backtrack(batch: _Batch, p: _Point, step: _Direction, mu, f0, new: list, todo, alpha, tries) -> np.ndarray:
        """Armijo backtracking of the columns ``todo`` from their step lengths ``alpha``, halved up
        to ``tries`` times; the trials that pass go into ``new``; returns the columns none did.

        Once few columns are left, eight halvings of each are evaluated together (numpy's
        per-call cost would otherwise make each halving of a lone column cost a batch's); the
        first that passes is the one halving in turn would take.
        """
        while len(todo) and tries > 0:
            m = min(tries, 1 if len(todo) > 16 else 8)
            cols = np.repeat(todo, m)
            scale = (alpha[todo, None] * 0.5 ** np.arange(m)).ravel()
            with np.errstate(invalid="ignore", over="ignore"):  # a non-finite step never passes; it fails the start
                x = _columns(p.x, cols) + scale * _columns(step.x, cols)
                own = _columns(p.own, cols) + scale * _columns(step.own, cols)
                slack, cost, log_barrier = batch.evaluate(x, own, cols)
            passed = (cost + mu[cols] * log_barrier <= f0[cols] - 1e-4 * scale * step.decrement[cols]).reshape(-1, m)
            hit = passed.any(axis=1)
            first = (np.arange(len(todo)) * m + np.argmax(passed, axis=1))[hit]
            for mine, theirs in zip(new, (x, own, slack, cost, log_barrier)):
                mine[..., todo[hit]] = theirs[..., first]
            todo, tries = todo[~hit], tries - m
            alpha[todo] *= 0.5**m
        return todo


@functools.cache
def _blas() -> ThreadpoolController:
    return ThreadpoolController()


def _one_blas_thread():
    """A context in which BLAS runs on one thread (the caller's settings come back after).

    Multi-threaded BLAS splits a matrix product differently for each thread count, which changes
    its last bits and, through the iterations, the answers at 1e-10: a dataset's bytes would then
    depend on the machine and on the number of workers.  On these small products the threads
    also cost more to wake than they save.
    """
    return _blas().limit(limits=1, user_api="blas")


def _with_partners(hat: np.ndarray) -> np.ndarray:
    """Predictions (n, H) of one HDV a problem as (n, 1, H); (n, P, H) as they are."""
    return hat[:, None] if hat.ndim == 2 else hat


def _problems_last(hat: np.ndarray) -> np.ndarray:
    """Predictions (n, P, H) as the numpy method's (P, H, n) columns."""
    return np.moveaxis(hat, 0, -1)


def _columns(a: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """The columns ``cols`` (indices or a mask) of ``a``'s last axis, C-contiguous: numpy's fancy
    indexing lays the indexed axis outermost, which slows every operation on the result."""
    return np.compress(cols, a, axis=-1) if cols.dtype == bool else np.take(a, cols, axis=-1)


def _solve_convex(system: np.ndarray) -> np.ndarray:
    """Solve the systems ``system`` (n + 1, n, B) (full matrices), positive definite by construction.

    Up to about 150 systems, LAPACK one matrix at a time beats the vectorised factorisation,
    whose cost is mostly numpy's per-call overhead there; a singular matrix (only from overflow)
    goes to the factorisation, which leaves its column non-finite.
    """
    if system.shape[2] <= 150:
        try:
            return np.linalg.solve(system[:-1].transpose(2, 0, 1), system[-1].T[..., None])[..., 0].T
        except np.linalg.LinAlgError:
            pass
    return batched_cholesky_solve(system)[0]


def _step_to_bounds(slack: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Per column, the largest ``t`` with ``x + t dx`` within the bounds, ``slack`` (2, 2H, B) away."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return (np.where(dx > 0, slack[0], slack[1]) / np.abs(dx)).min(axis=0)


def _step_to_boundary(value: np.ndarray, change: np.ndarray) -> np.ndarray:
    """Per column, the largest ``t`` with ``value + t change >= 0`` everywhere (``value`` > 0)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(change < 0, value / -change, np.inf).min(axis=(0, 1))
