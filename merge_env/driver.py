"""The IRL human driver: a feature-based cost minimised in closed form each step.

The driver picks its acceleration ``u`` as the minimiser of ``w1 phi1 + w2 phi2 + w3 phi3`` over
a one-step horizon, assuming the other vehicle keeps its current speed (docs/specification.md, section 2)::

    phi1(u) = u^2
    phi2(u) = (v + dt u - v_ref)^2
    phi3(u) = -log((z_o + dt v_o - z_c)^2 + (z + dt v + dt^2 u / 2 - z_c)^2 + eps)

where ``(z, v)`` is the driver's own state and ``(z_o, v_o)`` the other vehicle's.  The same model
drives the ramp HDV in the environment and, with roles swapped and CAV bounds, the exploratory
CAV of the dataset generator.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from merge_env.backend import NUMPY, compilable
from merge_env.cubic import extreme_real_roots
from merge_env.dynamics import feasible_interval

if TYPE_CHECKING:  # config.py imports this module
    from merge_env.config import MergeRampConfig


WEIGHT_RANGE = (1e-12, 1e12)
"""Allowed driver weights ``w1``, ``w2``, ``w3``: within it the driver's cubic stays finite."""
SPEED_RANGE = (0.0, 100.0)
"""Allowed speeds, m/s: desired speeds and the scenario's speed bounds."""

W3 = 1e3
"""The conflict weight ``w3`` that normalises the other two: a driver's style is its ``w1``, ``w2``
and ``v_ref`` at this ``w3``."""


@dataclass(frozen=True)
class Driver:
    """One driver's style.

    Attributes:
        w1: weight of the acceleration feature, (s^2/m)^2 scale, > 0.
        w2: weight of the speed-tracking feature, > 0.
        w3: weight of the conflict-distance (log) feature (:data:`W3` normalises the model).
        v_ref: desired speed, m/s, >= 0.
    """

    w1: float
    w2: float
    v_ref: float
    w3: float = W3

    def __post_init__(self) -> None:
        for name in ("w1", "w2", "w3", "v_ref"):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_, str)):
                raise ValueError(f"driver {name} must be a number, got {value!r}")
            object.__setattr__(self, name, float(value))
        lo, hi = WEIGHT_RANGE
        for name in ("w1", "w2", "w3"):
            value = getattr(self, name)
            if not lo <= value <= hi:  # NaN fails too
                raise ValueError(f"driver weight {name} must be in [{lo:g}, {hi:g}], got {value!r}")
        if not SPEED_RANGE[0] <= self.v_ref <= SPEED_RANGE[1]:
            raise ValueError(
                f"driver v_ref must be in [{SPEED_RANGE[0]:g}, {SPEED_RANGE[1]:g}] m/s, got {self.v_ref!r}"
            )

    def to_dict(self) -> dict[str, float]:
        """The driver as ``{"w1", "w2", "w3", "v_ref"}``, the form of ``reset(options=...)``."""
        return {k: float(v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, values: Mapping[str, float]) -> Driver:
        """Build from a mapping with keys ``w1``, ``w2``, ``v_ref`` and optionally ``w3``."""
        unknown = set(values) - {"w1", "w2", "w3", "v_ref"}
        missing = {"w1", "w2", "v_ref"} - set(values)
        if unknown or missing:
            raise ValueError(
                f"driver must have keys w1, w2, v_ref (and optionally w3); "
                f"missing {sorted(missing)}, unknown {sorted(unknown)}"
            )
        return cls(**dict(values))  # __post_init__ checks and converts each value


PRESETS: dict[str, Driver] = {
    # Indifferent to effort, wants to go fast, and keeps its speed against the log term.
    "aggressive": Driver(w1=0.01, w2=100.0, v_ref=16.0),
    "neutral": Driver(w1=1.0, w2=1.0, v_ref=13.0),
    # Low desired speed and moderate tracking: the conflict-distance term makes it yield.
    "conservative": Driver(w1=0.1, w2=3.0, v_ref=10.0),
}
"""Named driver styles; see ``tests/test_driver.py`` for the behaviour each one shows."""


def preset(name: str) -> Driver:
    """The named preset driver (``aggressive``, ``neutral`` or ``conservative``)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown driver preset {name!r}; choose one of {sorted(PRESETS)}") from None


@dataclass(frozen=True)
class DriverDistribution:
    """The style distribution: ``log10 w1 ~ U(range)``, ``log10 w2 ~ U(range)``, ``v_ref ~ U(range)``.

    Attributes:
        log10_w1: (low, high) of ``log10 w1``.
        log10_w2: (low, high) of ``log10 w2``.
        v_ref: (low, high) of the desired speed, m/s.
        w3: the fixed conflict weight.
    """

    log10_w1: tuple[float, float] = (-2.0, 2.0)
    log10_w2: tuple[float, float] = (-2.0, 2.0)
    v_ref: tuple[float, float] = (10.0, 16.0)
    w3: float = W3

    @property
    def lows(self) -> tuple[float, float, float]:
        return (self.log10_w1[0], self.log10_w2[0], self.v_ref[0])

    @property
    def highs(self) -> tuple[float, float, float]:
        return (self.log10_w1[1], self.log10_w2[1], self.v_ref[1])

    def from_unit_draws(self, draws: np.ndarray) -> Driver:
        """The driver for three values already drawn from ``U(lows, highs)``."""
        return Driver(w1=10.0 ** draws[0], w2=10.0 ** draws[1], v_ref=float(draws[2]), w3=self.w3)

    def sample(self, rng: np.random.Generator) -> Driver:
        """Draw one driver with ``rng``."""
        return self.from_unit_draws(rng.uniform(self.lows, self.highs))


# The driver's equations, as functions of the model ``m`` (anything with DriverModel's attributes)
# rather than methods: DriverModel takes them as its methods, and the compiled kernels
# (merge_env/step_kernel.py, agents/posterior_kernel.py) take the same functions with a tuple of
# those attributes, so that each equation has one implementation.


@compilable
def features(m, u, z, v, z_other, v_other, v_ref, xp=NUMPY):
    """``(phi1, phi2, phi3)`` of acceleration ``u`` (m/s^2) in the given state."""
    dt = m.dt
    gap_other = z_other + dt * v_other - m.z_c
    gap_own = z + dt * v + 0.5 * dt * dt * u - m.z_c
    phi1 = u * u
    dv = v + dt * u - v_ref
    phi2 = dv * dv
    phi3 = -xp.log(gap_other * gap_other + gap_own * gap_own + m.eps)
    return phi1, phi2, phi3


@compilable
def cost(m, u, z, v, z_other, v_other, w1, w2, w3, v_ref, xp=NUMPY):
    """``w1 phi1 + w2 phi2 + w3 phi3`` of acceleration ``u``."""
    phi1, phi2, phi3 = features(m, u, z, v, z_other, v_other, v_ref, xp)
    return w1 * phi1 + w2 * phi2 + w3 * phi3


@compilable
def cost_derivatives(m, u, z, v, z_other, v_other, w1, w2, w3, v_ref):
    """``dJ/du`` and ``d^2J/du^2`` of the cost at acceleration ``u`` (numpy arrays)."""
    dt = m.dt
    c = 0.5 * dt * dt
    gap_other = z_other + dt * v_other - m.z_c
    a = gap_other * gap_other + m.eps
    g = z + dt * v + c * u - m.z_c
    r = a + g * g
    first = 2.0 * w1 * u + 2.0 * w2 * dt * (v + dt * u - v_ref) - 2.0 * w3 * c * g / r
    second = 2.0 * w1 + 2.0 * w2 * dt * dt - 2.0 * w3 * c * c * (a - g * g) / (r * r)
    return first, second


@compilable
def feasible_interval_of(m, v, xp=NUMPY):
    """``(lo, hi)``: the accelerations within bounds that keep the speed within bounds."""
    return feasible_interval(v, m.u_min, m.u_max, m.v_min, m.v_max, m.dt, xp)


@compilable
def local_minima(m, z, v, z_other, v_other, w1, w2, w3, v_ref, xp=NUMPY):
    """The cost's two candidate minimisers ``(u_small, u_large)`` within the feasible interval.

    They are the smallest and largest real roots of the cubic ``dJ/du = 0`` (times the log's
    argument), clipped to the interval; they coincide where the cost has one minimum.
    """
    alpha = w1 + w2 * (m.dt * m.dt)
    beta = w2 * m.dt * (v - v_ref)
    lo, hi = feasible_interval_of(m, v, xp)
    return quadratic_log_minima(m, alpha, beta, z, v, z_other, v_other, w3, lo, hi, xp)


@compilable
def quadratic_log_minima(m, alpha, beta, z, v, z_other, v_other, w3, lo, hi, xp=NUMPY):
    """The two candidate minimisers within ``[lo, hi]`` of ``alpha u^2 + 2 beta u + w3 phi3(u)``
    (up to a constant): the cost of :func:`local_minima` for any quadratic part."""
    dt = m.dt
    c = 0.5 * dt * dt
    gap_other = z_other + dt * v_other - m.z_c
    a = gap_other * gap_other + m.eps
    b = z + dt * v - m.z_c
    # dJ/du = 2 (alpha u + beta) - 2 w3 c (b + c u) / (a + (b + c u)^2); times the denominator
    # this is a cubic with leading coefficient alpha c^2 > 0.
    ab = a + b * b
    w3c = w3 * c
    r_small, r_large = extreme_real_roots(
        alpha * (c * c),
        (2.0 * alpha * b + beta * c) * c,
        alpha * ab + (2.0 * c) * beta * b - w3c * c,
        beta * ab - w3c * b,
        xp,
    )
    # dJ/du has the sign of the cubic, so the cost's local minima are its smallest and largest
    # real roots; clipped to the interval, they also cover both ends of it.
    return xp.clip(r_small, lo, hi), xp.clip(r_large, lo, hi)


@compilable
def action(m, z, v, z_other, v_other, w1, w2, w3, v_ref, xp=NUMPY):
    """The exact minimiser of the driver's cost over the feasible interval.

    Arguments are floats (with ``xp=SCALAR``) or broadcastable float64 arrays (``xp=NUMPY``).
    """
    u_small, u_large = local_minima(m, z, v, z_other, v_other, w1, w2, w3, v_ref, xp)
    # Where the two coincide (one minimum, or both clipped to one bound) nothing is compared.
    args = (m, u_small, u_large, z, v, z_other, v_other, w1, w2, w3, v_ref, xp)
    return xp.update_where(u_small != u_large, (u_small,), _cheaper, *args)[0]


@compilable
def _cheaper(m, u_small, u_large, z, v, z_other, v_other, w1, w2, w3, v_ref, xp):
    """``(u,)``: whichever of the two candidates costs less (the smaller on a tie)."""
    j_small, j_large = xp.on_pair(cost, m, u_small, u_large, z, v, z_other, v_other, w1, w2, w3, v_ref, xp)
    return (xp.where(j_large < j_small, u_large, u_small),)


@compilable
def following_action(m, z, v, z_other, v_other, w1, w2, w3, v_ref, slack, w4, xp=NUMPY):
    """The IRL driver's action with a leader: the minimiser over the feasible interval of the
    paper's cost plus the car-following feature ``w4 max(0, dt^2 u / 2 - slack)^2``
    (docs/specification.md, "Traffic").

    ``slack`` (m) is how far the driver's next position, coasting (``u = 0``), stays short of the
    one that would leave its desired gap to the leader: ``z_l + dt v_l - L - s_des - (z + dt v)``
    (``inf``: no leader, where this is :func:`action` bit for bit). The feature is quadratic in
    ``u`` beyond ``u_k = slack / c`` (``c = dt^2 / 2``) and zero short of it, so on each side the
    minimiser is a root of the paper's cubic with its quadratic part changed: four candidates.
    """
    plain = action(m, z, v, z_other, v_other, w1, w2, w3, v_ref, xp)
    args = (m, z, v, z_other, v_other, w1, w2, w3, v_ref, slack, w4, xp)
    return xp.update_where(slack < math.inf, (plain,), _followed, *args)[0]


@compilable
def _followed(m, z, v, z_other, v_other, w1, w2, w3, v_ref, slack, w4, xp):
    """``(u,)``: :func:`following_action` where there is a leader (``slack`` finite)."""
    dt = m.dt
    c = 0.5 * dt * dt
    u_k = slack / c
    lo, hi = feasible_interval_of(m, v, xp)
    alpha = w1 + w2 * (dt * dt)
    beta = w2 * dt * (v - v_ref)
    gaps = (z, v, z_other, v_other, w3)
    free = quadratic_log_minima(m, alpha, beta, *gaps, lo, xp.maximum(xp.minimum(hi, u_k), lo), xp)
    close = quadratic_log_minima(
        m, alpha + w4 * c * c, beta - w4 * c * slack, *gaps, xp.minimum(xp.maximum(lo, u_k), hi), hi, xp
    )
    # the cheapest of the four, the first of equals
    best = free[0]
    best_cost = _following_cost(m, best, z, v, z_other, v_other, w1, w2, w3, v_ref, slack, w4, xp)
    for u in (free[1], close[0], close[1]):
        j = _following_cost(m, u, z, v, z_other, v_other, w1, w2, w3, v_ref, slack, w4, xp)
        cheaper = j < best_cost
        best, best_cost = xp.where(cheaper, u, best), xp.where(cheaper, j, best_cost)
    return (best,)


@compilable
def _following_cost(m, u, z, v, z_other, v_other, w1, w2, w3, v_ref, slack, w4, xp):
    """The paper's cost of ``u`` plus the car-following feature."""
    excess = xp.maximum(0.5 * m.dt * m.dt * u - slack, 0.0)
    return cost(m, u, z, v, z_other, v_other, w1, w2, w3, v_ref, xp) + w4 * excess * excess


@dataclass(frozen=True)
class DriverModel:
    """The feature model and its exact minimiser for one kind of vehicle.

    Build it from a scenario with :meth:`for_hdv` (the ramp's human driver) or :meth:`for_cav`
    (the exploratory CAV); the scenario's config is the one home of these values.

    Attributes:
        dt: time step, s.
        z_c: conflict point on both roads, m.
        eps: regulariser inside the log, m^2.
        u_min, u_max: acceleration bounds of the driven vehicle, m/s^2.
        v_min, v_max: speed bounds of the driven vehicle, m/s (``v_max`` may be ``inf``).
    """

    dt: float
    z_c: float
    eps: float
    u_min: float
    u_max: float
    v_min: float
    v_max: float = math.inf

    @classmethod
    def for_hdv(cls, config: MergeRampConfig) -> DriverModel:
        """The ramp HDV's model in ``config``: its acceleration bounds, no upper speed bound."""
        return cls(
            dt=config.dt,
            z_c=config.conflict_point,
            eps=config.eps,
            u_min=config.hdv_accel[0],
            u_max=config.hdv_accel[1],
            v_min=config.hdv_min_speed,
        )

    @classmethod
    def for_cav(cls, config: MergeRampConfig) -> DriverModel:
        """The model of a CAV that drives like a human (roles swapped), within the CAV's bounds."""
        return cls(
            dt=config.dt,
            z_c=config.conflict_point,
            eps=config.eps,
            u_min=config.cav_accel[0],
            u_max=config.cav_accel[1],
            v_min=config.cav_speed[0],
            v_max=config.cav_speed[1],
        )

    features = features
    cost = cost
    cost_derivatives = cost_derivatives
    feasible_interval = feasible_interval_of
    local_minima = local_minima
    action = action
