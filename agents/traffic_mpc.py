"""The MPC in traffic: the ego's conflict term weighs its next few conflict partners, not one.

In MergeRampTraffic-v0 the ego meets a stream of ramp vehicles: the pair agents
(:class:`~agents.traffic.TrafficAgent`) plan against the next one only, so a plan that lets it go
first can run into the one behind it. :class:`TrafficMPCAgent` reads the ego's next ``partners``
ramp vehicles off the traffic observation (soonest at the conflict point first, as the env ranks
partners), predicts each at constant velocity, and solves the MPC whose conflict term is summed
over them (:mod:`agents.mpc_problem`, ``MPCConfig.partners``); the lane's leader caps the action
by IDM car-following, as for the pair agents. With a right-of-way guard
(:mod:`agents.right_of_way`) the action then passes it against each of those partners in turn:
the CAV commits only while every one of them can still stop.
"""

from __future__ import annotations

import numpy as np

from agents.base import Agent
from agents.baselines import IDMAgent
from agents.batched_solver import BatchedSolver
from agents.mpc_problem import MPCConfig
from agents.right_of_way import RightOfWayGuard
from agents.solvers import default_guesses
from agents.traffic_view import Neighbours, V, Z
from merge_env.traffic import TrafficConfig
from merge_env.traffic.sim import FEATURES

ABSENT_Z = -1e6
"""m: where a partner the ego has fewer of than ``partners`` is put, standing: so far back that its
conflict term is flat in the ego's plan (its gradient is under 1e-6 of a present one's)."""


class TrafficMPCAgent(Agent):
    """The MPC against the ego's next ``mpc.partners`` conflict partners, each at constant
    velocity, capped by IDM behind its leader (see the module's docstring).

    Args:
        traffic: the traffic env's settings.
        mpc: the MPC; ``mpc.partners`` is how many ramp vehicles its conflict term weighs.
        solver: a batched solver for ``mpc`` (any number of partners).
        guard: the right-of-way guard, applied against each of the partners (None: unguarded).
    """

    def __init__(
        self, traffic: TrafficConfig, mpc: MPCConfig, solver: BatchedSolver, guard: RightOfWayGuard | None = None
    ):
        super().__init__(traffic.scenario)
        self.traffic, self.mpc, self.solver, self.guard = traffic, mpc, solver, guard
        self.obs_dim = (1 + traffic.k_nearest) * len(FEATURES)
        self.follow = IDMAgent(traffic.scenario)
        self._k_dt = mpc.dt * np.arange(1, mpc.horizon + 1)
        self._previous = np.zeros((0, mpc.horizon))  # each episode's last plan (zeros: none yet)
        self.last_info: dict = {}

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        n, h = len(observations), self.mpc.horizon
        if len(self._previous) != n:
            self._previous = np.zeros((n, h))
        self._previous[episode_start] = 0.0
        rows = observations.reshape(n, -1, len(FEATURES))
        seen = Neighbours(rows, self.traffic)
        z2_hat, v2_hat = self.predictions(seen)
        shifted = np.concatenate([self._previous[:, 1:], self._previous[:, -1:]], axis=1)
        guesses = np.stack([shifted, *(np.broadcast_to(g, (n, h)) for g in default_guesses(self.mpc))], axis=1)
        solution = self.solver.solve_batch(rows[:, 0, Z], rows[:, 0, V], z2_hat, v2_hat, guesses)
        self._previous = solution.u
        first = seen.partners(1)[:, 0]
        gap, v_lead = seen.leader(first, np.isfinite(seen.rank[np.arange(n), first]))
        led = np.isfinite(gap)
        u_follow = np.where(led, self.follow.accel(rows[:, 0, V], gap, np.where(led, v_lead, 0.0)), np.inf)
        self.last_info = {"solver_failed": solution.fallback, "plans": solution.u, "partners": z2_hat.shape[1]}
        u = np.minimum(solution.u[:, 0], u_follow)
        return u if self.guard is None else self.guarded(rows, *self.partner_states(seen), u)

    def guarded(self, rows: np.ndarray, z2: np.ndarray, v2: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``u`` (N,) through the guard against each partner at ``(z2, v2)`` (N, P) in turn: the
        guard's admissible actions are all those below some bound, so each pass keeps the
        earlier passes' verdicts and the result is admissible against every partner."""
        z1, v1 = rows[:, 0, Z], rows[:, 0, V]
        overridden = np.zeros(len(u), bool)
        for j in range(z2.shape[1]):
            states = np.stack([z1, v1, np.zeros_like(z1), z2[:, j], v2[:, j], np.zeros_like(z1)], axis=1)
            u = self.guard.filter(states, u)
            overridden |= self.guard.last_info["guard_override"]
        self.last_info["guard_override"] = overridden
        return u

    def partner_states(self, seen: Neighbours) -> tuple[np.ndarray, np.ndarray]:
        """The next ``mpc.partners`` partners' positions (m) and speeds (m/s), (N, P) each; a
        missing one stands at :data:`ABSENT_Z` (where it never stops the guard, nor weighs in
        the plan)."""
        picked = seen.partners(self.mpc.partners)
        n = np.arange(len(picked))[:, None]
        present = np.isfinite(seen.rank[n, picked])
        return np.where(present, seen.z[n, picked], ABSENT_Z), np.where(present, seen.v[n, picked], 0.0)

    def predictions(self, seen: Neighbours) -> tuple[np.ndarray, np.ndarray]:
        """The partners' positions and speeds at steps 1..H at constant velocity, (N, P, H) each."""
        z, v = (x[..., None] for x in self.partner_states(seen))
        return z + self._k_dt * v, np.repeat(v, len(self._k_dt), axis=2)
