"""The iterative MPC agent (Algorithm 1 of the paper) for any predictor and solver."""

from __future__ import annotations

import numpy as np

from agents.base import Agent
from agents.mpc_problem import MPCConfig
from agents.predictors import Predictor
from agents.shield import SafetyShield
from merge_env.config import MergeRampConfig


def last_plans(previous: np.ndarray, episode_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each episode's last plan (N, H), zeros where one starts, and which start: all of them when
    the number of episodes changed (a new batch)."""
    n = len(episode_start)
    if len(previous) != n:
        previous, episode_start = np.zeros((n, previous.shape[1])), np.ones(n, bool)
    previous[episode_start] = 0.0
    return previous, episode_start


def _changed(z2_hat, v2_hat, z2_last, v2_last) -> slice | np.ndarray | None:
    """The episodes whose prediction changed: all (a slice: views instead of copies), their
    rows, or None."""
    changed = ~((z2_hat == z2_last) & (v2_hat == v2_last)).all(axis=1)
    count = np.count_nonzero(changed)
    return slice(None) if count == len(changed) else np.flatnonzero(changed) if count else None


class IterativeMPCAgent(Agent):
    """At each step: with ``u^(0) = 0``, repeat ``j_max`` times: predict the HDV against
    ``u^(j-1)``, solve the MPC for ``u^(j)``; apply the first action of ``u^(j_max)``.

    Each solve starts from the previous step's plan shifted (zeros at an episode's start), hard
    braking, full acceleration and ``u^(j-1)``; a batch of observations is one ``solve_batch``
    call per iteration, so the ``batched`` solver handles a whole vector env at once.  An
    iteration whose prediction equals the previous one's is skipped, since its problem is the
    one just solved (so ``cv``, which ignores the plan, solves once whatever ``j_max``).  A failed
    solve applies the braking fallback; :attr:`last_info` reports it per call (with the plans
    made, (N, H)) and :attr:`fallbacks` counts them.

    Args:
        config: the scenario.
        predictor: the model of the HDV, serving every episode of a batch.
        mpc: the MPC parameters.
        solver: a solver built for ``mpc`` (see :func:`agents.solvers.make_solver`).
        j_max: iterations of predict-then-solve per step (>= 1).
        batch_solver: the solver for batches of more than one observation (default ``solver``).
        shield: a :class:`~agents.shield.SafetyShield` that replaces an action starting no plan
            it verifies safe (None: the paper's MPC).
    """

    def __init__(
        self,
        config: MergeRampConfig,
        predictor: Predictor,
        mpc: MPCConfig,
        solver,
        j_max: int = 1,
        batch_solver=None,
        shield: SafetyShield | None = None,
    ):
        super().__init__(config)
        if not (isinstance(j_max, int) and j_max >= 1):
            raise ValueError(f"j_max must be an integer >= 1, got {j_max!r}")
        self.mpc, self.predictor, self.solver, self.j_max = mpc, predictor, solver, j_max
        self.batch_solver = solver if batch_solver is None else batch_solver
        self.shield = shield
        self._previous = np.zeros((0, mpc.horizon))  # each slot's last plan (zeros: none yet)
        self.fallbacks = 0
        self.solves = 0
        self.last_info: dict = {}

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        n, h = len(observations), self.mpc.horizon
        self._previous, episode_start = last_plans(self._previous, episode_start)
        self.predictor.reset(observations, episode_start)
        self.predictor.update(observations)
        solver = self.solver if n == 1 else self.batch_solver
        z0, v0 = observations[:, 0], observations[:, 1]
        guesses = np.empty((n, 4, h))  # the shifted plan, hard braking, full throttle, u^(j-1)
        guesses[:, 0, :-1], guesses[:, 0, -1] = self._previous[:, 1:], self._previous[:, -1]
        guesses[:, 1], guesses[:, 2] = self.mpc.u_min, self.mpc.u_max
        plans, failed, objective = np.zeros((n, h)), np.zeros(n, bool), np.full(n, np.nan)
        last = None
        for _ in range(self.j_max):
            z2_hat, v2_hat = self.predictor.predict(observations, plans)
            # Where the prediction did not change (a predictor that ignores the plan, or a plan
            # at its fixed point), the problem is the one just solved: its answer stands.
            todo = slice(None) if last is None else _changed(z2_hat, v2_hat, *last)
            last = (z2_hat, v2_hat)
            if todo is None:
                break
            guesses[:, 3] = plans
            solution = solver.solve_batch(z0[todo], v0[todo], z2_hat[todo], v2_hat[todo], guesses[todo])
            plans = plans.copy()
            plans[todo], objective[todo] = solution.u, solution.objective
            failed[todo] |= solution.fallback
            self.solves += len(solution.u)
        self._previous = plans
        self.fallbacks += int(failed.sum())
        self.last_info = {
            "solver_failed": failed,
            "objective": objective,
            "fallbacks_total": self.fallbacks,
            "plans": plans,
        }
        if self.shield is None:
            return plans[:, 0].copy()
        self.shield.observe(observations, episode_start)
        actions = self.shield.filter(observations, plans)
        self.last_info.update(self.shield.last_info)
        return actions

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """SB3's protocol; without ``episode_start``, a call continues the episodes already seen."""
        if episode_start is None and len(self._previous):
            n = 1 if np.ndim(observation) == 1 else len(observation)
            episode_start = np.zeros(n, bool) if n == len(self._previous) else None
        return super().predict(observation, state, episode_start, deterministic)
