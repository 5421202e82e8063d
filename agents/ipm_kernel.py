"""The batched solver's interior-point method compiled with numba: one problem at a time, its
starts in lockstep, every loop over the horizon's few entries written out in scalars.

It is the method of :class:`agents.batched_solver.BatchedSolver` step for step (the same barrier
path, Newton systems, projected and damped steps, Armijo backtracking, multiplier safeguard,
stopping rules and ``patience``); that module's numpy implementation is the reference it is
tested against.  The numpy version pays numpy's per-call cost on arrays of ten entries; here one
call solves the whole batch.  Compiled on first use and cached on disk (``cache=True``), so that
a later process loads the machine code instead of compiling again.

The cost and its derivatives are :mod:`agents.mpc_problem`'s ``control_cost``,
``conflict_cost`` (summed over the HDVs a problem weighs) and their derivatives themselves,
compiled; the speed and offset maps come from the solver, which builds them from the dynamics.

Every vector of the method is a row of one 2-D array ``V`` and every function takes row
numbers: an array view (``V[i]``) costs two atomic reference-count updates, which at about 40
views a Newton step took a tenth of the time.  A start ``s`` owns the rows ``s * _ROWS +`` ``_X``
(its plan over its speeds, 2H: each bound is on one entry), ``_OWN`` (its conflict offsets),
``_UP``/``_LO`` (slacks to the upper and lower bounds) and ``_LUP``/``_LLO`` (their
multipliers); the rows after the starts' are shared work space (:func:`_work_rows`).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np
from numba import njit, prange

import agents.mpc_problem
import merge_env.dynamics
from agents.mpc_problem import (
    conflict_cost,
    conflict_derivatives,
    conflict_offset,
    control_cost,
    control_derivatives,
    leader_cost,
    leader_derivatives,
)
from merge_env import compiled
from merge_env.dynamics import integrate

compiled.drop_stale_cache(__file__, compiled.sources_of(agents.mpc_problem, merge_env.dynamics))

_TINY = float(np.finfo(float).tiny)

Problem = namedtuple(
    "Problem", ["dt", "z_c", "rho", "u_min", "u_max", "v_min", "v_max", "omega1", "omega2", "omega3", "eps", "omega4"]
)
"""The MPC's scalars as the kernel reads them (a namedtuple compiles to a struct): the fields of
:class:`~agents.mpc_problem.MPCConfig` that the cost, the dynamics and the bounds use."""

Options = namedtuple(
    "Options",
    [
        "mu_initial",
        "mu_final",
        "rel_tol",
        "mu_stall",
        "shrink",
        "max_iter",
        "interior",
        "centring",
        "complementarity",
        "dual_spread",
        "projection",  # < 0: no projected steps
        "patience",  # < 0: never abandon
    ],
)
"""The solver's options (see :class:`~agents.batched_solver.BatchedSolver`)."""


# error_model="numpy": a division by zero gives inf or NaN as in the numpy reference, unchecked.
_JIT = dict(cache=True, error_model="numpy")
# Helpers are inlined into the kernel when it is compiled: a fifth faster, at 17 s of compiling instead of 11.
_INLINE = dict(_JIT, inline="always")


def packed(c: Problem, o: Options) -> np.ndarray:
    """A :data:`Problem` and its :data:`Options` as one float64 array, the form the kernels take
    (numba reads an array's type at a call far faster than a namedtuple's, and one problem is
    solved in tens of microseconds)."""
    return np.array([*c, *o], float)


@njit(**_JIT)
def unpack(q):
    """The :data:`Problem` and :data:`Options` of :func:`packed`'s array (in kernels)."""
    c = Problem(q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9], q[10], q[11])
    o = Options(q[12], q[13], q[14], q[15], q[16], int(q[17]), q[18], q[19], q[20], q[21], q[22], int(q[23]))
    return c, o


_control = njit(**_INLINE)(control_cost)
_conflict = njit(**_INLINE)(conflict_cost)
_control_derivatives = njit(**_INLINE)(control_derivatives)
_conflict_derivatives = njit(**_INLINE)(conflict_derivatives)
_leader = njit(**_INLINE)(leader_cost)
_leader_derivatives = njit(**_INLINE)(leader_derivatives)
_offset = njit(**_INLINE)(conflict_offset)
_integrate = njit(**_INLINE)(integrate)

# A start's rows, from s * _ROWS.
_X, _OWN, _UP, _LO, _LUP, _LLO = range(6)
_ROWS = 6
# Work rows, from g * _ROWS (g starts): bounds and the plan-free rollout, the Newton system and
# step, a trial point and the projected step, the multipliers' step, the gradients and curvatures.
_WORK = (
    "UPPER", "LOWER", "V_FREE", "OWN0", "RHS", "DU", "DX", "DOWN", "TX", "TOWN", "TUP", "TLO",
    "PX", "POWN", "DLUP", "DLLO", "GX", "WX", "GOWN", "DD", "IUP", "ILO",
)  # fmt: skip
(UPPER, LOWER, V_FREE, OWN0, RHS, DU, DX, DOWN, TX, TOWN, TUP, TLO,
 PX, POWN, DLUP, DLLO, GX, WX, GOWN, DD, IUP, ILO) = range(len(_WORK))  # fmt: skip


@njit(**_INLINE)
def _cost(u, v, own, other, lead, k, c):
    """:func:`~agents.mpc_problem.stage_cost` at step ``k`` against the HDVs' offsets ``other``
    (P, H) and the leader's bound ``lead[k]`` (``lead`` (H,)), or without a leader (``None``:
    the kernel is specialised on that type, and its code then has no trace of the term)."""
    cost = _control(u, v, c)
    for j in range(other.shape[0]):
        cost = cost + _conflict(own, other[j, k], c, math.log)
    if lead is not None:
        cost = cost + _leader(own, lead[k], c)
    return cost


@njit(**_INLINE)
def _cost_derivatives(u, v, own, other, lead, k, c):
    """:func:`~agents.mpc_problem.stage_cost_derivatives` at step ``k`` (``other``, ``lead`` as
    :func:`_cost`'s)."""
    d_u, d_v = _control_derivatives(u, v, c)
    d_own, dd_own = 0.0, 0.0
    for j in range(other.shape[0]):
        d, dd = _conflict_derivatives(own, other[j, k], c)
        d_own, dd_own = d_own + d, dd_own + dd
    if lead is not None:
        d, dd = _leader_derivatives(own, lead[k], c)
        d_own, dd_own = d_own + d, dd_own + dd
    return d_u, d_v, d_own, dd_own


@njit(**_INLINE)
def _evaluate(V, x, own, up, lo, w, other, lead, c):
    """Fill the slacks (rows ``up``, ``lo``) of the point (rows ``x``, ``own``); return its
    objective and ``-sum log(slack)`` (inf outside the bounds)."""
    h = other.shape[1]
    inside = True
    for i in range(2 * h):
        V[up, i] = V[w + UPPER, i] - V[x, i]
        V[lo, i] = V[x, i] - V[w + LOWER, i]
        if not V[up, i] * V[lo, i] > 0:
            inside = False
    cost, log_barrier = 0.0, 0.0
    for k in range(h):
        cost += _cost(V[x, k], V[x, h + k], V[own, k], other, lead, k, c)
        # The product of a step's four slacks stays within float64 range and takes a quarter of the logarithms.
        log_barrier -= math.log(max((V[up, k] * V[lo, k]) * (V[up, h + k] * V[lo, h + k]), _TINY))
    return cost, (log_barrier if inside else math.inf)


@njit(**_INLINE)
def _plan_state(V, u, x, own, w, maps):
    """Rows ``x`` (plan ``u`` over its speeds) and ``own`` (its conflict offsets) of the plan in row ``u``."""
    h = maps.shape[1]
    for k in range(h):
        v, o = V[w + V_FREE, k], V[w + OWN0, k]
        for j in range(k + 1):  # both maps are lower triangular: step k depends on actions 0..k
            v += maps[0, k, j] * V[u, j]
            o += maps[1, k, j] * V[u, j]
        V[x, k], V[x, h + k], V[own, k] = V[u, k], v, o


@njit(**_INLINE)
def _feasible_start(V, u, guess, v0, interior, c):
    """Row ``u``: the guess with each action clipped to what keeps its speed within bounds
    (:func:`~agents.mpc_problem.feasible_plan`), pulled ``interior`` of the way towards a plan
    strictly inside them."""
    v = v0
    for k in range(guess.shape[0]):
        lo = min(max(c.u_min, (c.v_min - v) / c.dt), c.u_max)
        hi = max(lo, min(c.u_max, (c.v_max - v) / c.dt))
        a = min(max(guess[k], lo), hi)
        v = _integrate(0.0, v, a, c.dt)[1]
        V[u, k] = (1 - interior) * a
    centre = min(max((0.5 * (c.v_min + c.v_max) - v0) / c.dt, 0.5 * c.u_min), 0.5 * c.u_max)
    V[u, 0] += interior * centre


@njit(**_INLINE)
def _cholesky_solve(a, V, b, out):
    """Solve ``a V[out] = V[b]`` in place of ``a``'s lower triangle; False where ``a`` is not positive definite."""
    n = a.shape[0]
    for j in range(n):
        d = a[j, j]
        for k in range(j):
            d -= a[j, k] * a[j, k]
        if not d > 0:
            return False
        d = math.sqrt(d)
        a[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            s = a[i, j]
            for k in range(j):
                s -= a[i, k] * a[j, k]
            a[i, j] = s * inv
        s = V[b, j]
        for k in range(j):
            s -= V[out, k] * a[j, k]
        V[out, j] = s * inv  # the forward substitution, overwritten by the back substitution below
    for i in range(n - 1, -1, -1):
        s = V[out, i]
        for k in range(i + 1, n):
            s -= a[k, i] * V[out, k]
        V[out, i] = s / a[i, i]
    return True


@njit(**_INLINE)
def _newton_system(V, r, w, other, lead, mu, c, maps, convex, a):
    """The Hessian ``a`` (lower triangle) and minus the gradient (row ``RHS``) of start ``r``'s
    barrier problem in the plan, the part of the multipliers' step that does not depend on the
    step (rows ``DLUP``, ``DLLO``) and the slacks' inverses (``IUP``, ``ILO``); ``convex``: the
    conflict term's concave curvature dropped; ``lead``: the leader's bounds (H,), or ``None``."""
    h = other.shape[1]
    for k in range(h):
        d_u, d_v, d_own, dd_own = _cost_derivatives(V[r + _X, k], V[r + _X, h + k], V[r + _OWN, k], other, lead, k, c)
        V[w + GX, k], V[w + GX, h + k], V[w + GOWN, k] = d_u, d_v, d_own
        V[w + DD, k] = max(dd_own, 0.0) if convex else dd_own
    for i in range(2 * h):
        inv_up, inv_lo = 1.0 / V[r + _UP, i], 1.0 / V[r + _LO, i]
        V[w + IUP, i], V[w + ILO, i] = inv_up, inv_lo
        V[w + WX, i] = V[r + _LUP, i] * inv_up + V[r + _LLO, i] * inv_lo  # the bounds' curvature
        V[w + GX, i] += mu * (inv_up - inv_lo)
        V[w + DLUP, i] = mu * inv_up - V[r + _LUP, i]
        V[w + DLLO, i] = mu * inv_lo - V[r + _LLO, i]
    for i in range(h):
        for j in range(i):
            a[i, j] = maps[2, i, j]
        a[i, i] = maps[2, i, i] + V[w + WX, i]
        V[w + RHS, i] = -V[w + GX, i]
    # Rank-one updates row by row of the maps, lower triangular: step k depends on actions 0..k.
    for k in range(h):
        w_v, w_o, g_v, g_o = V[w + WX, h + k], V[w + DD, k], V[w + GX, h + k], V[w + GOWN, k]
        for i in range(k + 1):
            s_i, m_i = maps[0, k, i], maps[1, k, i]
            c_i, d_i = w_v * s_i, w_o * m_i
            for j in range(i + 1):
                a[i, j] += c_i * maps[0, k, j] + d_i * maps[1, k, j]
            V[w + RHS, i] -= s_i * g_v + m_i * g_o


@njit(**_INLINE)
def _maps_times(V, du, dx, d_own, maps):
    """Rows ``dx = (du, speed_map du)`` and ``d_own = offset_map du`` (``du`` may be ``dx``: each
    action is read before any entry that depends on it is written)."""
    h = maps.shape[1]
    for k in range(h - 1, -1, -1):
        sv, so = 0.0, 0.0
        for j in range(k + 1):
            sv += maps[0, k, j] * V[du, j]
            so += maps[1, k, j] * V[du, j]
        V[dx, h + k], V[d_own, k] = sv, so
    for k in range(h):
        V[dx, k] = V[du, k]


@njit(**_INLINE)
def _step_to_bounds(V, r, dx, n):
    """The largest ``t`` with ``x + t dx`` within start ``r``'s bounds (NaN if ``dx`` holds one)."""
    t = math.inf
    for i in range(n):
        d = V[dx, i]
        q = (V[r + _UP, i] if d > 0 else V[r + _LO, i]) / abs(d)
        if q < t or math.isnan(q):
            t = q
    return t


@njit(**_INLINE)
def _projected(V, r, w, v0, projection, dt, maps):
    """The projected step into rows ``PX``, ``POWN``: each action its full step clipped to
    ``projection`` of its distance to the bound it would cross, then each speed in turn likewise
    (which moves its action)."""
    h = maps.shape[1]
    v = v0
    for k in range(h):
        lo_u = V[w + LOWER, k] + projection * V[r + _LO, k]
        hi_u = V[w + UPPER, k] - projection * V[r + _UP, k]
        a = min(max(V[r + _X, k] + V[w + DU, k], lo_u), hi_u)
        lo_v = V[w + LOWER, h + k] + projection * V[r + _LO, h + k]
        hi_v = V[w + UPPER, h + k] - projection * V[r + _UP, h + k]
        v_next = min(max(v + dt * a, lo_v), hi_v)
        V[w + PX, k] = (v_next - v) / dt - V[r + _X, k]
        v = v_next
    _maps_times(V, w + PX, w + PX, w + POWN, maps)


@njit(**_INLINE)
def _trial(V, r, w, dx, d_own, scale, other, lead, c):
    """Evaluate start ``r``'s point plus ``scale`` times the step (rows ``dx``, ``d_own``) into
    rows ``TX``, ``TOWN``, ``TUP``, ``TLO``; returns its objective and ``-sum log(slack)``."""
    h = other.shape[1]
    for i in range(2 * h):
        V[w + TX, i] = V[r + _X, i] + scale * V[dx, i]
    for k in range(h):
        V[w + TOWN, k] = V[r + _OWN, k] + scale * V[d_own, k]
    return _evaluate(V, w + TX, w + TOWN, w + TUP, w + TLO, w, other, lead, c)


@njit(**_INLINE)
def _line_search(V, r, w, other, lead, v0, f0, mu, decrement, c, o, maps):
    """Where the bounds cut the Newton step short, a projected step first; otherwise, or where it
    fails the test, the damped step, then Armijo backtracking: 30 trials at most (see
    :meth:`agents.batched_solver.BatchedSolver._line_search`).  Returns ``(moved, cost,
    log_barrier)`` of the accepted trial, which is left in the trial rows."""
    h = other.shape[1]
    alpha = min(1.0, 0.99 * _step_to_bounds(V, r, w + DX, 2 * h))
    cut = alpha < 1.0 and o.projection >= 0
    if cut:
        _projected(V, r, w, v0, o.projection, c.dt, maps)
        cost, lb = _trial(V, r, w, w + PX, w + POWN, 1.0, other, lead, c)
    else:
        cost, lb = _trial(V, r, w, w + DX, w + DOWN, alpha, other, lead, c)
    if cost + mu * lb <= f0 - 1e-4 * alpha * decrement:
        return True, cost, lb
    if not cut:  # a cut step's damped step is still to try
        alpha *= 0.5
    for _ in range(29):
        cost, lb = _trial(V, r, w, w + DX, w + DOWN, alpha, other, lead, c)
        if cost + mu * lb <= f0 - 1e-4 * alpha * decrement:
            return True, cost, lb
        alpha *= 0.5
    return False, 0.0, 0.0


@njit(**_INLINE)
def _update_multipliers(V, r, w, n, mu, spread):
    """The multipliers' step (rows ``DLUP``, ``DLLO``), 99 % of the way to zero at most, then kept
    within ``[mu / (spread slack), spread mu / slack]``; returns the largest ``|lambda slack - mu|``
    (NaN if any is)."""
    t = math.inf
    for lam, d in ((r + _LUP, w + DLUP), (r + _LLO, w + DLLO)):
        for i in range(n):
            if V[d, i] < 0:
                t = min(t, V[lam, i] / -V[d, i])
    t = min(1.0, 0.99 * t)
    lowest, highest = mu / spread, spread * mu
    worst = 0.0
    for lam, d, s in ((r + _LUP, w + DLUP, r + _UP), (r + _LLO, w + DLLO, r + _LO)):
        for i in range(n):
            lam_i = min(max((V[lam, i] + t * V[d, i]) * V[s, i], lowest), highest) / V[s, i]
            V[lam, i] = lam_i
            q = abs(lam_i * V[s, i] - mu)
            if not q <= worst:  # NaN stays
                worst = q
    return worst


@njit(**_INLINE)
def _iterate(V, r, w, state, other, lead, v0, c, o, maps, a):
    """One Newton step of the start whose rows begin at ``r`` (updated in place; ``state`` = its
    cost, ``-sum log(slack)`` and barrier weight); returns ``(done, failed)``."""
    h = other.shape[1]
    mu = state[2]
    _newton_system(V, r, w, other, lead, mu, c, maps, False, a)
    if not _cholesky_solve(a, V, w + RHS, w + DU):
        _newton_system(V, r, w, other, lead, mu, c, maps, True, a)
        if not _cholesky_solve(a, V, w + RHS, w + DU):
            V[w + DU, :h] = math.nan
    decrement = 0.0
    for i in range(h):
        decrement += V[w + RHS, i] * V[w + DU, i]
    _maps_times(V, w + DU, w + DX, w + DOWN, maps)
    for i in range(2 * h):  # the multipliers' step: minus lambda / slack times the slacks' step (-dx, dx)
        V[w + DLUP, i] += V[r + _LUP, i] * V[w + IUP, i] * V[w + DX, i]
        V[w + DLLO, i] -= V[r + _LLO, i] * V[w + ILO, i] * V[w + DX, i]
    f0 = state[0] + mu * state[1]
    moved, cost, lb = _line_search(V, r, w, other, lead, v0, f0, mu, decrement, c, o, maps)
    if moved:
        for i in range(2 * h):
            V[r + _X, i], V[r + _UP, i], V[r + _LO, i] = V[w + TX, i], V[w + TUP, i], V[w + TLO, i]
        for k in range(h):
            V[r + _OWN, k] = V[w + TOWN, k]
        state[0], state[1] = cost, lb
    complementarity = _update_multipliers(V, r, w, 2 * h, mu, o.dual_spread)
    centred = decrement <= o.centring * mu and complementarity <= o.complementarity * mu
    mu_stop = max(o.mu_final, o.rel_tol * abs(state[0]) / (4 * h))
    done = (centred and mu <= mu_stop) or (not moved and mu <= o.mu_stall)
    failed = (not moved and not centred and not done) or not math.isfinite(decrement)
    if centred:
        state[2] = max(min(mu * o.shrink, mu**1.5), mu_stop)
    return done, failed


@njit(**_JIT)
def solve_problems(z0, v0, other, lead, guesses, q, maps, out_u, out_value, counts):
    """Run the method from every start of every problem, a problem's starts in lockstep (for ``patience``).

    Args:
        z0, v0: (n,) CAV positions (m) and speeds (m/s).
        other: (n, P, H) the conflict offsets of the P HDVs a problem weighs, predicted at steps 1..H, m.
        lead: (n, H) the bounds of the leader's term (its row's conflict offsets,
            :func:`~agents.mpc_problem.leader_row`), m, or ``None`` without a leader.
        guesses: (n, G, H) initial plans, m/s^2.
        q: a :data:`Problem` and its :data:`Options`, :func:`packed`.
        maps: (3, H, H) the solver's speed map, offset map and the Hessian's constant part.
        out_u: (n, G, H) receives each start's plan; out_value: (n, G) its objective, inf where
            the start did not converge.
        counts: (2,) int64, incremented by the Newton steps and the abandoned starts.
    """
    c, o = unpack(q)
    n, g, h = guesses.shape
    w = g * _ROWS
    V = np.zeros((w + len(_WORK), 2 * h))
    V[w + UPPER, :h], V[w + UPPER, h:], V[w + LOWER, :h], V[w + LOWER, h:] = c.u_max, c.v_max, c.u_min, c.v_min
    state = np.empty((g, 3))  # cost, -sum log(slack), mu
    active, converged = np.empty(g, np.bool_), np.empty(g, np.bool_)
    a = np.empty((h, h))
    for p in range(n):
        lead_p = None if lead is None else lead[p]
        z, v = z0[p], v0[p]
        for k in range(h):  # the rollout of the plan u = 0
            z, v = _integrate(z, v, 0.0, c.dt)
            V[w + V_FREE, k], V[w + OWN0, k] = v, _offset(z, v, c)
        for s in range(g):
            r = s * _ROWS
            _feasible_start(V, w + DU, guesses[p, s], v0[p], o.interior, c)
            _plan_state(V, w + DU, r + _X, r + _OWN, w, maps)
            state[s, 0], state[s, 1] = _evaluate(V, r + _X, r + _OWN, r + _UP, r + _LO, w, other[p], lead_p, c)
            state[s, 2] = o.mu_initial
            for i in range(2 * h):
                V[r + _LUP, i], V[r + _LLO, i] = o.mu_initial / V[r + _UP, i], o.mu_initial / V[r + _LO, i]
            out_u[p, s] = V[r + _X, :h]
            active[s], converged[s] = True, False
        solved_at, best = -1, math.inf
        for step_index in range(o.max_iter):
            for s in range(g):
                if not active[s]:
                    continue
                counts[0] += 1
                done, failed = _iterate(V, s * _ROWS, w, state[s], other[p], lead_p, v0[p], c, o, maps, a)
                if done:
                    out_u[p, s] = V[s * _ROWS + _X, :h]
                    converged[s] = True
                    best = min(best, state[s, 0])
                    if solved_at < 0:
                        solved_at = step_index
                active[s] = not (done or failed)
            if o.patience >= 0:
                for s in range(g):
                    # Never true while no start converged: best is then inf.
                    if active[s] and step_index - solved_at >= o.patience and state[s, 0] > best:
                        active[s] = False
                        counts[1] += 1
            if not active.any():
                break
        for s in range(g):
            out_value[p, s] = _plan_cost(V, out_u[p, s], w, other[p], lead_p, maps, c) if converged[s] else math.inf


@njit(**_JIT)
def best_starts(u, value):
    """Each problem's best start of :func:`solve_problems`' ``u`` (n, G, H) and ``value`` (n, G):
    its plan (n, H) and objective (n,), the first least one as numpy's ``argmin`` takes it (a
    NaN first), and the number of starts that did not converge (objective inf)."""
    n, g, h = u.shape
    plans, objective, unconverged = np.empty((n, h)), np.empty(n), 0
    for p in range(n):
        best = 0
        for s in range(g):
            unconverged += math.isinf(value[p, s])
            if s > 0 and not math.isnan(value[p, best]) and (math.isnan(value[p, s]) or value[p, s] < value[p, best]):
                best = s
        plans[p] = u[p, best]
        objective[p] = value[p, best]
    return plans, objective, unconverged


@njit(**_INLINE)
def _plan_cost(V, u, w, other, lead, maps, c):
    """The MPC objective of plan ``u``, from the plan itself (not the iterates)."""
    h = u.shape[0]
    V[w + PX, :h] = u
    _plan_state(V, w + PX, w + TX, w + TOWN, w, maps)
    value = 0.0
    for k in range(h):
        value += _cost(V[w + TX, k], V[w + TX, h + k], V[w + TOWN, k], other, lead, k, c)
    return value


@njit(cache=True, parallel=True)
def solve_problems_parallel(z0, v0, other, lead, guesses, q, maps, out_u, out_value, counts, blocks):
    """:func:`solve_problems` on ``blocks`` contiguous blocks of the problems, one thread each
    (numba's threads).  Problems do not interact, so every plan is the one the serial kernel
    gives, whatever the number of blocks or threads."""
    n = z0.shape[0]
    per_block = np.zeros((blocks, 2), np.int64)
    for b in prange(blocks):
        lo, hi = b * n // blocks, (b + 1) * n // blocks
        # the leader's bounds sliced only where there are any: an optional array defeats the
        # parallel pass's shape analysis, and None keeps the serial kernel's leader-free form
        if lead is None:
            solve_problems(z0[lo:hi], v0[lo:hi], other[lo:hi], None, guesses[lo:hi], q, maps,
                           out_u[lo:hi], out_value[lo:hi], per_block[b])  # fmt: skip
        else:
            solve_problems(z0[lo:hi], v0[lo:hi], other[lo:hi], lead[lo:hi], guesses[lo:hi], q, maps,
                           out_u[lo:hi], out_value[lo:hi], per_block[b])  # fmt: skip
    for b in range(blocks):
        counts[0] += per_block[b, 0]
        counts[1] += per_block[b, 1]
