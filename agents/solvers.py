"""MPC solvers behind one interface: ``solve(instance, guesses) -> Solution``.

- ``ipopt``: CasADi ``nlpsol`` with IPOPT, compiled once per :class:`MPCConfig` with the state and
  the HDV prediction as parameters: the reference.
- ``sqp``: CasADi ``sqpmethod`` with qpOASES on the same problem, falling back to IPOPT for a
  start where it reports failure.
- ``batched``: :class:`agents.batched_solver.BatchedSolver`, a primal-dual interior-point
  method over many problems at once, compiled with numba (its numpy implementation the reference).

All have ``solve(instance, guesses) -> Solution`` for one problem and ``solve_batch(z0, v0, z2_hat,
v2_hat, guesses) -> BatchSolution`` for many.  Every solver tries each initial guess (multi-start:
passing before and after the HDV are separate local optima) and keeps the best plan that is
feasible to 1e-8.  When none is, it returns
:func:`~agents.mpc_problem.braking_plan` with ``fallback=True``; it never raises on a failed solve.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Sequence

import casadi as ca
import numpy as np

from agents.batched_solver import BatchedSolver
from agents.mpc_problem import (
    BatchSolution,
    MPCConfig,
    MPCInstance,
    Solution,
    braking_plan,
    cav_rollout,
    objective,
    objective_terms,
    speed_map,
)

FEASIBILITY_TOL = 1e-8


def default_guesses(cfg: MPCConfig, previous: np.ndarray | None = None) -> list[np.ndarray]:
    """Initial guesses: the previous plan shifted by one step, hard braking, full acceleration."""
    h = cfg.horizon
    guesses = [] if previous is None else [np.append(previous[1:], previous[-1])]
    return guesses + [np.full(h, cfg.u_min), np.full(h, cfg.u_max)]


class CasadiSolver:
    """An ``nlpsol`` built once for a config, solved from several starts."""

    name = "casadi"

    def __init__(self, cfg: MPCConfig, plugin: str, options: dict):
        self.cfg = cfg
        h, m = cfg.horizon, cfg.rows()  # the HDVs' rows, then the leader's
        u = ca.SX.sym("u", h)
        p = ca.SX.sym("p", 2 + 2 * m * h)  # MPCInstance.as_parameters
        z0, v0 = p[0], p[1]
        z2_hat = [p[2 + j * h : 2 + (j + 1) * h] for j in range(m)]
        v2_hat = [p[2 + (m + j) * h : 2 + (m + j + 1) * h] for j in range(m)]
        plan = [u[k] for k in range(h)]
        f = ca.sum1(ca.vertcat(*objective_terms(plan, z0, v0, z2_hat, v2_hat, cfg, log=ca.log)))
        g = ca.vertcat(*cav_rollout(z0, v0, plan, cfg.dt)[1])  # speeds at steps 1..H
        with _native_stdout_silenced():  # qpOASES prints its licence banner on construction
            # Without timings, reading the success flag from the stats costs half as much.
            self._solver = ca.nlpsol(
                self.name, plugin, {"x": u, "p": p, "f": f, "g": g}, {"record_time": False, **options}
            )
        bounds = {"lbx": cfg.u_min, "ubx": cfg.u_max, "lbg": cfg.v_min, "ubg": cfg.v_max}
        self._args = {
            name: np.full(self._solver.size1_in(name), bounds.get(name, 0.0)) for name in self._solver.name_in()
        }
        self._res = {name: np.zeros(self._solver.size1_out(name)) for name in ("x", "f")}
        self._bind()
        self._speed_map = speed_map(cfg)

    def _bind(self) -> None:
        """Evaluate through a buffer that reads and writes ``_args`` and ``_res`` in place.

        Converting numpy arrays to DMs on each call cost about as much as an SQP solve.  A
        buffer holds one memory of the solver, so a solver object serves one thread at a time.
        """
        with _native_stdout_silenced():  # a new qpOASES memory prints the banner too
            self._buffer, self._run = self._solver.buffer()
        for i, name in enumerate(self._solver.name_in()):
            self._buffer.set_arg(i, memoryview(self._args[name]))
        for name, out in self._res.items():
            self._buffer.set_res(self._solver.index_out(name), memoryview(out))

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()  # the buffer cannot be pickled; a copy binds its own
        del state["_buffer"], state["_run"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._bind()

    def solve_from(self, instance: MPCInstance, guess: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The plan IPOPT/SQP converges to from ``guess`` and its objective, or ``None`` if the
        solve failed or its plan is infeasible."""
        return self._start(instance, guess)

    def solve(self, instance: MPCInstance, guesses: Sequence[np.ndarray]) -> Solution:
        """Best feasible plan over ``guesses``; the braking fallback if there is none."""
        return best_of(self.cfg, instance, [self._start(instance, g) for g in guesses])

    def _evaluate(self, params: np.ndarray, guess: np.ndarray) -> tuple[np.ndarray, float, bool]:
        """One run of the compiled solver: its plan, objective and success flag."""
        c = self.cfg
        self._args["p"][:] = params
        np.clip(guess, c.u_min, c.u_max, out=self._args["x0"])
        self._run()
        return self._res["x"].copy(), float(self._res["f"][0]), bool(self._buffer.stats()["success"])

    def _start(self, instance: MPCInstance, guess: np.ndarray) -> tuple[np.ndarray, float] | None:
        c = self.cfg
        if np.size(instance.z2_hat) != c.rows() * c.horizon:
            leader = " and a leader" if c.leader else ""
            raise ValueError(
                f"this solver weighs {c.partners} HDV(s){leader} over {c.horizon} steps; the prediction has "
                f"shape {np.shape(instance.z2_hat)}"
            )
        try:
            u, f, success = self._evaluate(instance.as_parameters(), np.asarray(guess, float))
        except RuntimeError:
            return None
        if not success:
            return None
        u = np.clip(u, c.u_min, c.u_max)
        v = instance.v0 + self._speed_map @ u
        # NaN fails both comparisons, so a non-finite plan is refused too.
        ok = c.v_min - FEASIBILITY_TOL <= v.min() and v.max() <= c.v_max + FEASIBILITY_TOL
        return (u, f) if ok else None

    def solve_batch(self, z0, v0, z2_hat, v2_hat, guesses) -> BatchSolution:
        """``n`` problems one after the other (arguments as :meth:`BatchedSolver.solve_batch`);
        a guess repeated within a problem is solved once."""
        out = [
            self.solve(MPCInstance(float(z0[i]), float(v0[i]), z2_hat[i], v2_hat[i]), _distinct(guesses[i]))
            for i in range(len(z0))
        ]
        return BatchSolution(
            np.array([s.u for s in out]),
            np.array([s.objective for s in out]),
            np.array([s.success for s in out]),
            np.array([s.fallback for s in out]),
        )


@contextlib.contextmanager
def _native_stdout_silenced():
    """Send what compiled code writes to file descriptor 1 to /dev/null for the block."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no usable descriptor 1 (some embedded interpreters): nothing to silence
        yield
        return
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        try:
            yield
        finally:
            os.dup2(saved, 1)
            os.close(saved)


def _distinct(guesses: np.ndarray) -> list[np.ndarray]:
    kept: list[np.ndarray] = []
    for g in guesses:
        if not any(np.array_equal(g, k) for k in kept):
            kept.append(g)
    return kept


def best_of(cfg: MPCConfig, instance: MPCInstance, starts: Sequence[tuple[np.ndarray, float] | None]) -> Solution:
    """The lowest-objective ``(plan, objective)`` among the converged starts (``None`` marks a failed one)."""
    found = [s for s in starts if s is not None]
    if not found:
        u = braking_plan(instance.v0, cfg)
        return Solution(u, objective(u, instance, cfg), success=False, fallback=True)
    u, j = min(found, key=lambda item: item[1])
    return Solution(u, j, success=True, fallback=False, starts=len(found))


class IpoptSolver(CasadiSolver):
    """The reference: IPOPT through CasADi, exact Hessian, tight tolerances."""

    name = "ipopt"

    def __init__(self, cfg: MPCConfig):
        super().__init__(
            cfg,
            "ipopt",
            {
                "print_time": False,
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "ipopt.tol": 1e-10,
                "ipopt.max_iter": 300,
                "ipopt.bound_relax_factor": 0.0,  # keep iterates inside the bounds exactly
            },
        )


class SqpSolver(CasadiSolver):
    """CasADi's ``sqpmethod`` with qpOASES, falling back to IPOPT for a start where it fails.

    Where the Hessian is not positive definite (the conflict term is concave near the conflict
    point) its negative eigenvalues are clipped, which takes fewer iterations and fails less
    often than adding a multiple of the identity (docs/performance.md).
    """

    name = "sqp"

    def __init__(self, cfg: MPCConfig):
        super().__init__(
            cfg,
            "sqpmethod",
            {
                "qpsol": "qpoases",
                "qpsol_options": {"printLevel": "none", "error_on_fail": False},
                "convexify_strategy": "eigen-clip",
                "max_iter": 100,
                "tol_pr": 1e-10,
                "tol_du": 1e-10,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "print_time": False,
                "error_on_fail": False,
            },
        )
        self._ipopt: IpoptSolver | None = None
        self.ipopt_fallbacks = 0

    def _start(self, instance: MPCInstance, guess: np.ndarray) -> tuple[np.ndarray, float] | None:
        found = super()._start(instance, guess)
        if found is None:
            self.ipopt_fallbacks += 1
            self._ipopt = self._ipopt or IpoptSolver(self.cfg)
            found = self._ipopt._start(instance, guess)
        return found


SOLVER_NAMES = ("batched", "ipopt", "sqp")


def make_solver(name: str, cfg: MPCConfig):
    """The solver called ``name`` (``ipopt``, ``sqp`` or ``batched``) for ``cfg``."""
    if name == "ipopt":
        return IpoptSolver(cfg)
    if name == "sqp":
        return SqpSolver(cfg)
    if name == "batched":
        return BatchedSolver(cfg)
    raise ValueError(f"unknown MPC solver {name!r}; choose one of {list(SOLVER_NAMES)}")
