"""The MPC problem of the paper's eq. 6-7: one definition for every solver, test and benchmark.

For a horizon of ``H`` steps from the CAV's state ``(z0, v0)`` and a prediction ``(z2_hat, v2_hat)``
of the HDV at steps ``1..H``::

    minimise  sum_k  w1 u_k^2 + w2 (v_{k+1} - v_max)^2
                     - w3 log((z_{k+1} - z_c + rho v_{k+1})^2 + (z2_hat_{k+1} - z_c + rho v2_hat_{k+1})^2 + eps)
    subject to the double integrator, u_k in [u_min, u_max], v_{k+1} in [v_min, v_max].

Against several HDVs (``MPCConfig.partners``, for traffic) the conflict term is summed over
them, each with its own prediction; with one it is the paper's problem, to the last bit. In
traffic the CAV also has a leader on its road (``MPCConfig.leader``): a term
``w4 max(0, z_{k+1} + rho v_{k+1} - (zL_hat_{k+1} - gap))^2`` keeps the CAV's position ``rho`` s
ahead at its speed (the conflict term's look-ahead) a ``gap`` behind the leader's predicted
position. The leader enters every solver as one more row of the prediction, after the HDVs'
(:func:`leader_row`), whose conflict offset is then the bound of that term.

The objective is written once, over an array namespace whose ``log`` is numpy's or CasADi's, so
that the same expression is evaluated by numpy and differentiated by CasADi.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from merge_env.config import MergeRampConfig, default_config
from merge_env.dynamics import feasible_interval, integrate

MAX_HORIZON = 200  # steps: 40 s at the paper's 0.2 s, longer than any episode; bounds the solver's memory
MAX_PARTNERS = 16  # HDVs one MPC weighs at most
RHO_RANGE = (0.0, 5.0)
"""Allowed look-ahead rho, s: how far ahead, at each vehicle's speed, the conflict term looks."""


@dataclass(frozen=True)
class MPCConfig:
    """Parameters of the MPC (docs/mpc.md; SI units).

    The scenario's fields (step, conflict point, bounds, the cost's speed and effort weights) have
    no defaults here: :meth:`from_env` takes them from a :class:`~merge_env.config.MergeRampConfig`,
    their one home.

    Attributes:
        dt: step, s.
        z_c: conflict point, m.
        u_min, u_max: CAV acceleration bounds, m/s^2.
        v_min, v_max: CAV speed bounds, m/s; ``v_max`` is also the speed the cost tracks.
        omega1, omega2: weights of the acceleration and speed terms (the reward's).
        eps: regulariser in the log, m^2.
        horizon: H, steps of ``dt``.
        omega3: weight of the conflict term.
        rho: look-ahead of the conflict term, s (the paper uses 0.6, 0.8, 1.0).
        partners: how many HDVs the conflict term weighs, each with its own prediction (the
            paper's MPC: 1; the CasADi solvers are built for this many, the batched solver
            takes any).
        leader: whether the last row of every prediction is a leader on the CAV's road
            (:func:`leader_row`) instead of an HDV; the paper's MPC has none.
        omega4: weight of the leader term, 1/m^2.
        leader_gap: least distance from the CAV's position ``rho`` s ahead at its speed to the
            leader's predicted position, m: a vehicle length and a jam distance.
    """

    dt: float
    z_c: float
    u_min: float
    u_max: float
    v_min: float
    v_max: float
    omega1: float
    omega2: float
    eps: float
    horizon: int = 10
    omega3: float = 1e3
    rho: float = 1.0
    partners: int = 1
    leader: bool = False
    omega4: float = 1e3
    leader_gap: float = 7.0

    def __post_init__(self) -> None:
        h = self.horizon
        if isinstance(h, bool) or not (isinstance(h, int) and 1 <= h <= MAX_HORIZON):
            raise ValueError(f"MPCConfig.horizon must be an integer in [1, {MAX_HORIZON}], got {h!r}")
        p = self.partners
        if isinstance(p, bool) or not (isinstance(p, int) and 1 <= p <= MAX_PARTNERS):
            raise ValueError(f"MPCConfig.partners must be an integer in [1, {MAX_PARTNERS}], got {p!r}")
        if not isinstance(self.leader, bool):
            raise ValueError(f"MPCConfig.leader must be True or False, got {self.leader!r}")
        for name in ("dt", "omega3", "eps", "omega4", "leader_gap"):
            if not getattr(self, name) > 0:
                raise ValueError(f"MPCConfig.{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("omega1", "omega2"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"MPCConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        if not RHO_RANGE[0] <= self.rho <= RHO_RANGE[1]:
            raise ValueError(f"MPCConfig.rho must be in [{RHO_RANGE[0]:g}, {RHO_RANGE[1]:g}] s, got {self.rho!r}")
        if not (self.u_min < 0 < self.u_max and 0 <= self.v_min < self.v_max):
            raise ValueError(
                f"MPCConfig bounds are inconsistent: u in [{self.u_min}, {self.u_max}], "
                f"v in [{self.v_min}, {self.v_max}]"
            )

    def rows(self) -> int:
        """Rows of a prediction: the HDVs', then the leader's if there is one."""
        return self.partners + int(self.leader)

    @classmethod
    def from_env(cls, env_config: MergeRampConfig | None = None, **overrides) -> MPCConfig:
        """The MPC for a scenario (the default one if ``None``), with ``overrides`` of any field."""
        c = default_config() if env_config is None else env_config
        base = dict(
            dt=c.dt,
            z_c=c.conflict_point,
            u_min=c.cav_accel[0],
            u_max=c.cav_accel[1],
            v_min=c.cav_speed[0],
            v_max=c.cav_speed[1],
            omega1=c.reward.omega1,
            omega2=c.reward.omega2,
            eps=c.eps,
        )
        return cls(**{**base, **overrides})


@dataclass
class Solution:
    """Result of one solve.

    Attributes:
        u: the plan (H,), m/s^2.
        objective: its MPC objective.
        success: whether some start converged to a feasible plan.
        fallback: whether ``u`` is the braking fallback.
        starts: how many starts converged.
    """

    u: np.ndarray
    objective: float
    success: bool
    fallback: bool
    starts: int = 0


class BatchSolution(NamedTuple):
    """Results for ``n`` problems: plans (n, H) in m/s^2, objectives (n,), and (n,) flags."""

    u: np.ndarray
    objective: np.ndarray
    success: np.ndarray
    fallback: np.ndarray


class MPCInstance(NamedTuple):
    """The data of one MPC solve: CAV state (m, m/s) and HDV prediction (H,) at steps 1..H (or
    the predictions (P, H) of the ``P`` HDVs the MPC weighs, then the leader's row with
    ``MPCConfig.leader``)."""

    z0: float
    v0: float
    z2_hat: np.ndarray
    v2_hat: np.ndarray

    def as_parameters(self) -> np.ndarray:
        """``[z0, v0, z2_hat..., v2_hat...]`` (the HDVs' one after the other), the parameter
        vector of the compiled solvers."""
        return np.concatenate([[self.z0, self.v0], np.ravel(self.z2_hat), np.ravel(self.v2_hat)])


def cav_rollout(z0, v0, u, dt: float):
    """CAV positions and speeds at steps ``1..H`` of plan ``u`` (a list or array of H actions)."""
    zs, vs = [], []
    z, v = z0, v0
    for uk in u:
        z, v = integrate(z, v, uk, dt)
        zs.append(z)
        vs.append(v)
    return zs, vs


def conflict_offset(z, v, cfg: MPCConfig):
    """``z - z_c + rho v``: how far ahead of the conflict point a vehicle will be ``rho`` s later, m."""
    return z - cfg.z_c + cfg.rho * v


def control_cost(u, v, cfg: MPCConfig):
    """``omega1 u^2 + omega2 (v - v_max)^2``: the effort and speed part of ``l_k``."""
    dv = v - cfg.v_max
    return cfg.omega1 * u * u + cfg.omega2 * dv * dv


def conflict_cost(own, other, cfg: MPCConfig, log=np.log):
    """``-omega3 log(own^2 + other^2 + eps)``: the part of ``l_k`` for one HDV at conflict offset ``other``."""
    return -cfg.omega3 * log(own * own + other * other + cfg.eps)


def leader_row(z_lead, cfg: MPCConfig):
    """The prediction row ``(z, v)`` of a leader predicted at positions ``z_lead`` (m): the point
    ``leader_gap`` behind it, standing, whose conflict offset is the most the CAV's may be."""
    z_lead = np.asarray(z_lead, float)
    return z_lead - cfg.leader_gap, np.zeros_like(z_lead)


def leader_cost(own, bound, cfg: MPCConfig):
    """``omega4 max(0, own - bound)^2``: the part of ``l_k`` for a leader whose row's conflict
    offset is ``bound`` (written with a comparison, not ``max``, so that CasADi takes it too)."""
    excess = own - bound
    excess = excess * (excess > 0.0)
    return cfg.omega4 * excess * excess


def leader_derivatives(own, bound, cfg: MPCConfig):
    """First and second derivatives of :func:`leader_cost` in ``own``."""
    excess = own - bound
    on = excess > 0.0
    return 2.0 * cfg.omega4 * excess * on, 2.0 * cfg.omega4 * on


def stage_cost(u, v, own, others, cfg: MPCConfig, log=np.log):
    """``l_k`` from the CAV's action ``u_k``, its speed ``v_{k+1}`` and conflict offset ``own`` at
    ``k+1``, and the prediction rows' offsets ``others`` along the first axis (one entry per HDV
    weighed, the paper's MPC has one; the last is the leader's with ``cfg.leader``)."""
    cost = control_cost(u, v, cfg)
    hdvs = len(others) - int(cfg.leader)
    for other in others[:hdvs]:
        cost = cost + conflict_cost(own, other, cfg, log)
    if cfg.leader:
        cost = cost + leader_cost(own, others[hdvs], cfg)
    return cost


def control_derivatives(u, v, cfg: MPCConfig):
    """``d/du`` and ``d/dv`` of :func:`control_cost`; its second derivatives are the constants
    ``2 omega1`` and ``2 omega2``."""
    return 2.0 * cfg.omega1 * u, 2.0 * cfg.omega2 * (v - cfg.v_max)


def conflict_derivatives(own, other, cfg: MPCConfig):
    """First and second derivatives of :func:`conflict_cost` in ``own``."""
    r = own * own + other * other + cfg.eps
    return -2.0 * cfg.omega3 * own / r, -2.0 * cfg.omega3 * (r - 2.0 * own * own) / (r * r)


def stage_cost_derivatives(u, v, own, others, cfg: MPCConfig):
    """First and second partial derivatives of :func:`stage_cost` in ``(u, v, own)``.

    Returns:
        ``(d_u, d_v, d_own, dd_own)``; the second derivatives in ``u`` and ``v`` are the
        constants ``2 omega1`` and ``2 omega2`` and the mixed ones are zero.
    """
    d_u, d_v = control_derivatives(u, v, cfg)
    d_own, dd_own = 0.0, 0.0
    hdvs = len(others) - int(cfg.leader)
    for other in others[:hdvs]:
        d, dd = conflict_derivatives(own, other, cfg)
        d_own, dd_own = d_own + d, dd_own + dd
    if cfg.leader:
        d, dd = leader_derivatives(own, others[hdvs], cfg)
        d_own, dd_own = d_own + d, dd_own + dd
    return d_u, d_v, d_own, dd_own


def partners_of(hat) -> list:
    """A prediction of one HDV ``(H,)``, or of several ``(P, H)``, as the list of their ``(H,)`` rows."""
    return [hat] if np.ndim(hat) == 1 else list(hat)


def objective_terms(u, z0, v0, z2_hat, v2_hat, cfg: MPCConfig, log=np.log):
    """The stage costs ``l_k`` of plan ``u``, against the HDVs predicted at ``z2_hat`` and
    ``v2_hat`` (sequences of their ``(H,)`` predictions, one an HDV); ``log`` is ``np.log`` or
    ``casadi.log``."""
    zs, vs = cav_rollout(z0, v0, u, cfg.dt)
    return [
        stage_cost(
            u[k],
            vs[k],
            conflict_offset(zs[k], vs[k], cfg),
            [conflict_offset(z2[k], v2[k], cfg) for z2, v2 in zip(z2_hat, v2_hat)],
            cfg,
            log,
        )
        for k in range(cfg.horizon)
    ]


def objective(u, instance: MPCInstance, cfg: MPCConfig) -> float:
    """The MPC objective of plan ``u`` (H,) in numpy."""
    z2_hat, v2_hat = partners_of(instance.z2_hat), partners_of(instance.v2_hat)
    return float(sum(objective_terms(np.asarray(u, float), instance.z0, instance.v0, z2_hat, v2_hat, cfg)))


def speeds(u, v0: float, dt: float) -> np.ndarray:
    """CAV speeds at steps ``1..H`` of plan ``u``."""
    return np.array(cav_rollout(0.0, v0, u, dt)[1])


def speed_map(cfg: MPCConfig) -> np.ndarray:
    """The (H, H) matrix ``M`` with speeds ``v_{1..H} = v0 + M u``: the double integrator is affine in the plan."""
    return np.array(cav_rollout(0.0, 0.0, np.eye(cfg.horizon), cfg.dt)[1])


def bound_violation(u, v0: float, cfg: MPCConfig) -> float:
    """Largest violation of the acceleration and speed bounds by plan ``u`` (0 when feasible)."""
    u = np.asarray(u, float)
    v = speeds(u, v0, cfg.dt)
    return float(max(0.0, np.max(cfg.u_min - u), np.max(u - cfg.u_max), np.max(cfg.v_min - v), np.max(v - cfg.v_max)))


def feasible_plan(u, v0, cfg: MPCConfig):
    """Plan ``u`` with each action clipped, in turn, to what keeps the speed within its bounds.

    ``u`` is (H,) or (H, B) with ``v0`` scalar or (B,): a batch of plans lies along the last axis.
    """
    out = np.array(u, dtype=float)
    v = v0
    for k in range(cfg.horizon):
        lo, hi = feasible_interval(v, cfg.u_min, cfg.u_max, cfg.v_min, cfg.v_max, cfg.dt)
        out[k] = np.clip(out[k], lo, hi)
        v = integrate(0.0, v, out[k], cfg.dt)[1]
    return out


def braking_plan(v0, cfg: MPCConfig) -> np.ndarray:
    """Hard braking within the bounds: ``u_min`` until the CAV would stop, then what holds it at rest.

    This is the documented fallback of every solver when no start converges.
    """
    return feasible_plan(np.full((cfg.horizon,) + np.shape(v0), cfg.u_min), v0, cfg)


def random_instances(n: int, cfg: MPCConfig, seed: int = 0) -> list[MPCInstance]:
    """Random MPC instances against a constant-velocity HDV, for tests and benchmarks.

    Half of them time both vehicles to reach ``z_c`` within 0.5-2.5 s, where passing before and
    after the HDV are competing local optima.
    """
    rng = np.random.default_rng(seed)
    k = np.arange(1, cfg.horizon + 1)
    out = []
    for i in range(n):
        v0, v2 = rng.uniform(cfg.v_min, cfg.v_max), rng.uniform(0.0, 16.0)
        if i % 2:
            z0, z2 = cfg.z_c - v0 * rng.uniform(0.5, 2.5), cfg.z_c - v2 * rng.uniform(0.5, 2.5)
        else:
            z0, z2 = rng.uniform(0.0, cfg.z_c + 10.0), rng.uniform(0.0, cfg.z_c + 10.0)
        out.append(MPCInstance(z0, v0, z2 + cfg.dt * k * v2, np.full(cfg.horizon, v2)))
    return out
