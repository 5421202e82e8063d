"""The MPC in traffic: the ego's conflict term weighs its next few conflict partners, not one.

In MergeRampTraffic-v0 the ego meets a stream of ramp vehicles: the pair agents
(:class:`~agents.traffic.TrafficAgent`) plan against the next one only, so a plan that lets it go
first can run into the one behind it. :class:`TrafficMPCAgent` reads the ego's next ``partners``
ramp vehicles off the traffic observation (soonest at the conflict point first, as the env ranks
partners), predicts each with a pair predictor of :mod:`agents.predictors` (constant velocity,
the AIS model or the posterior, the last two with a memory for each partner, which follows it as
its rank changes: :class:`~agents.traffic_view.PartnerTracker`), and runs Algorithm 1's iterations on the MPC whose
conflict term is summed over them (:mod:`agents.mpc_problem`, ``MPCConfig.partners``). The lane's
leader, predicted at constant velocity, is in the MPC too (``MPCConfig.leader``: a term that keeps
the ego a gap behind it), and the action is bounded by the traffic env's no-overlap bound, a
backstop where the leader brakes harder than its prediction (without ``MPCConfig.leader``, IDM
car-following behind the leader caps it instead, as for the pair agents). With a right-of-way guard
(:mod:`agents.right_of_way`) the action then passes it against each of those partners in turn:
the CAV commits only while every one of them can still stop.
"""

from __future__ import annotations

import numpy as np

from agents.base import Agent
from agents.baselines import IDMAgent
from agents.batched_solver import BatchedSolver
from agents.impc import last_plans
from agents.mpc_problem import MPCConfig, leader_row
from agents.predictors import Predictor
from agents.right_of_way import RightOfWayGuard
from agents.solvers import default_guesses
from agents.traffic_view import Neighbours, PartnerTracker, U, V, Z
from merge_env.traffic import TrafficConfig
from merge_env.traffic.following import no_overlap_cap
from merge_env.traffic.sim import FEATURES

ABSENT_Z = -1e6
"""m: where a partner the ego has fewer of than ``partners`` is put, standing: so far back that its
conflict term is flat in the ego's plan (its gradient is under 1e-6 of a present one's)."""
ABSENT_LEAD = 1e6
"""m: where an ego without a leader has it, standing: so far ahead that its term is zero."""


class TrafficMPCAgent(Agent):
    """Algorithm 1 against the ego's next ``mpc.partners`` conflict partners, each predicted by
    ``predictor``, and behind the ego's leader (see the module's docstring).

    Args:
        traffic: the traffic env's settings.
        mpc: the MPC; ``mpc.partners`` is how many ramp vehicles its conflict term weighs.
        solver: a batched solver for ``mpc`` (any number of partners).
        predictor: a pair predictor (:mod:`agents.predictors`) with ``reorder``, serving every
            partner of every episode as a pair of its own with the ego.
        j_max: predict-then-solve iterations a step (as :class:`~agents.impc.IterativeMPCAgent`).
        guard: the right-of-way guard, applied against each of the partners (None: unguarded).
    """

    def __init__(
        self,
        traffic: TrafficConfig,
        mpc: MPCConfig,
        solver: BatchedSolver,
        predictor: Predictor,
        j_max: int = 1,
        guard: RightOfWayGuard | None = None,
    ):
        super().__init__(traffic.scenario)
        if not (isinstance(j_max, int) and j_max >= 1):
            raise ValueError(f"j_max must be an integer >= 1, got {j_max!r}")
        self.traffic, self.mpc, self.solver, self.predictor, self.j_max, self.guard = (
            traffic, mpc, solver, predictor, j_max, guard,
        )  # fmt: skip
        self.obs_dim = (1 + traffic.k_nearest) * len(FEATURES)
        self.follow = IDMAgent(traffic.scenario)
        self.tracker = PartnerTracker(mpc.partners, mpc.dt)
        self._previous = np.zeros((0, mpc.horizon))  # each episode's last plan (zeros: none yet)
        self._pairs = np.zeros((0, 6))  # this step's (ego, partner) pairs, N * P rows of y_t
        self.last_info: dict = {}

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        n = len(observations)
        self._previous, episode_start = last_plans(self._previous, episode_start)
        rows = observations.reshape(n, -1, len(FEATURES))
        seen = Neighbours(rows, self.traffic)
        first, z2, v2, present = self.observe(rows, seen, episode_start)
        gap, v_lead = seen.leader(first, present[:, 0])
        led = np.isfinite(gap)
        plans = self.plan(rows, z2, v2, present, self.leader_prediction(rows, gap, v_lead) if self.mpc.leader else None)
        u = np.minimum(plans[:, 0], np.where(led, self.behind_leader(rows, gap, np.where(led, v_lead, 0.0)), np.inf))
        return u if self.guard is None else self.guarded(rows, z2, v2, u)

    def behind_leader(self, rows: np.ndarray, gap: np.ndarray, v_lead: np.ndarray) -> np.ndarray:
        """The most the ego may accelerate (m/s^2) behind its leader ``gap`` m ahead at ``v_lead``
        m/s: with the leader in the MPC, what still ends the step a length behind where the
        leader ends braking as hard as a vehicle can (the traffic env's own bound,
        :func:`~merge_env.traffic.following.no_overlap_cap`); without it, IDM car-following."""
        z, v = rows[:, 0, Z], rows[:, 0, V]
        if not self.mpc.leader:
            return self.follow.accel(v, gap, v_lead)
        c, length = self.traffic.scenario, self.traffic.follow.vehicle_length
        brake = min(c.hdv_accel[0], c.cav_accel[0])
        return no_overlap_cap(z, v, z + gap + length, v_lead, brake, length, c.dt)

    def observe(self, rows: np.ndarray, seen: Neighbours, episode_start: np.ndarray):
        """Track the partners and give the predictor this step's pairs, each partner keeping its
        memory; the first partner's neighbour index (N,), the partners' positions (m) and speeds
        (m/s), (N, P) each (a missing one at :data:`ABSENT_Z`, standing), and which are there."""
        n, p = len(rows), self.mpc.partners
        picked, present, was = self.tracker.update(seen, episode_start)
        idx = np.arange(n)[:, None]
        z2, v2 = np.where(present, seen.z[idx, picked], ABSENT_Z), np.where(present, seen.v[idx, picked], 0.0)
        u2 = np.where(present, rows[idx, 1 + picked, U], 0.0)
        ego = np.repeat(rows[:, 0, [Z, V, U]], p, axis=0)
        self._pairs = np.concatenate([ego, np.stack([z2, v2, u2], axis=2).reshape(n * p, 3)], axis=1)
        self.predictor.reorder((idx * p + np.maximum(was, 0)).ravel())
        self.predictor.reset(self._pairs, (was < 0).ravel())  # a partner new to the ego starts afresh
        self.predictor.update(self._pairs)
        return picked[:, 0], z2, v2, present

    def leader_prediction(self, rows: np.ndarray, gap: np.ndarray, v_lead: np.ndarray):
        """The leader's prediction rows ``(z, v)`` (N, 1, H) for the MPC (:func:`~agents.mpc_problem.leader_row`),
        at constant velocity from its gap ``gap`` (m, ``inf``: none) and speed ``v_lead`` (m/s)."""
        led = np.isfinite(gap)
        z = np.where(led, rows[:, 0, Z] + gap + self.traffic.follow.vehicle_length, ABSENT_LEAD)
        steps = self.mpc.dt * np.arange(1, self.mpc.horizon + 1)
        z_lead = z[:, None] + np.where(led, v_lead, 0.0)[:, None] * steps
        return tuple(a[:, None] for a in leader_row(z_lead, self.mpc))

    def plan(self, rows: np.ndarray, z2: np.ndarray, v2: np.ndarray, present: np.ndarray, lead=None) -> np.ndarray:
        """Algorithm 1's plans (N, H) against the partners :meth:`observe` gave the predictor,
        and the leader's prediction rows ``lead`` (:meth:`leader_prediction`; ``None`` without
        ``MPCConfig.leader``)."""
        n, h, p = len(rows), self.mpc.horizon, self.mpc.partners
        shifted = np.concatenate([self._previous[:, 1:], self._previous[:, -1:]], axis=1)
        fixed = [shifted, *(np.broadcast_to(g, (n, h)) for g in default_guesses(self.mpc))]
        plans, failed, last = np.zeros((n, h)), np.zeros(n, bool), None
        for _ in range(self.j_max):
            z_hat, v_hat = (a.reshape(n, p, h) for a in self.predictor.predict(self._pairs, np.repeat(plans, p, 0)))
            z_hat = np.where(present[..., None], z_hat, ABSENT_Z)  # a missing partner stands far back
            v_hat = np.where(present[..., None], v_hat, 0.0)
            if lead is not None:
                z_hat, v_hat = np.concatenate([z_hat, lead[0]], axis=1), np.concatenate([v_hat, lead[1]], axis=1)
            todo = np.ones(n, bool) if last is None else ~((z_hat == last[0]) & (v_hat == last[1])).all(axis=(1, 2))
            last = (z_hat, v_hat)
            if not todo.any():
                break
            guesses = np.stack(fixed + [plans], axis=1)[todo]
            solution = self.solver.solve_batch(rows[todo, 0, Z], rows[todo, 0, V], z_hat[todo], v_hat[todo], guesses)
            plans = plans.copy()
            plans[todo] = solution.u
            failed[todo] |= solution.fallback
        self._previous = plans
        self.last_info = {"solver_failed": failed, "plans": plans, "partners_present": present}
        return plans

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
