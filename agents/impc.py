"""The iterative MPC agent (Algorithm 1 of the paper) for any predictor and solver."""

from __future__ import annotations

from typing import Callable

import numpy as np

from agents.base import Agent
from agents.mpc_problem import MPCConfig, MPCInstance
from agents.predictors import Predictor
from agents.solvers import CasadiSolver, default_guesses
from merge_env.config import MergeRampConfig


class IterativeMPCAgent(Agent):
    """At each step: with ``u^(0) = 0``, repeat ``j_max`` times: predict the HDV against
    ``u^(j-1)``, solve the MPC for ``u^(j)``; apply the first action of ``u^(j_max)``.

    Each solve starts from the previous step's plan shifted, hard braking, full acceleration and
    ``u^(j-1)``.  A failed solve applies the braking fallback; :attr:`last_info` reports it per call
    and :attr:`fallbacks` counts them.

    Args:
        config: the scenario.
        make_predictor: builds one predictor per episode slot of a batch.
        mpc: the MPC parameters.
        solver: a solver built for ``mpc``.
        j_max: iterations of predict-then-solve per step (>= 1).
    """

    def __init__(self, config: MergeRampConfig, make_predictor: Callable[[], Predictor], mpc: MPCConfig,
                 solver: CasadiSolver, j_max: int = 1):
        super().__init__(config)
        if not (isinstance(j_max, int) and j_max >= 1):
            raise ValueError(f"j_max must be an integer >= 1, got {j_max!r}")
        self.mpc, self.solver, self.j_max = mpc, solver, j_max
        self._make_predictor = make_predictor
        self._predictors: list[Predictor] = []
        self._plans: list[np.ndarray | None] = []
        self.fallbacks = 0
        self.solves = 0
        self.last_info: dict = {}

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        n = len(observations)
        if len(self._predictors) != n:
            self._predictors = [self._make_predictor() for _ in range(n)]
            self._plans = [None] * n
            episode_start = np.ones(n, bool)
        actions, failed, objectives = np.empty(n), np.zeros(n, bool), np.empty(n)
        for i, obs in enumerate(observations):
            predictor = self._predictors[i]
            if episode_start[i]:
                predictor.reset(obs)
                self._plans[i] = None
            predictor.update(obs)
            plan = np.zeros(self.mpc.horizon)
            for _ in range(self.j_max):
                z2_hat, v2_hat = predictor.predict(obs, plan)
                guesses = default_guesses(self.mpc, self._plans[i]) + [plan]
                solution = self.solver.solve(MPCInstance(float(obs[0]), float(obs[1]), z2_hat, v2_hat), guesses)
                plan = solution.u
                self.solves += 1
                failed[i] |= solution.fallback
            self._plans[i] = plan
            actions[i], objectives[i] = plan[0], solution.objective
        self.fallbacks += int(failed.sum())
        self.last_info = {"solver_failed": failed, "objective": objectives, "fallbacks_total": self.fallbacks}
        return actions

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        """SB3's protocol; without ``episode_start``, a call continues the episodes already seen."""
        if episode_start is None and self._predictors:
            n = 1 if np.ndim(observation) == 1 else len(observation)
            episode_start = np.zeros(n, bool) if n == len(self._predictors) else None
        return super().predict(observation, state, episode_start, deterministic)
