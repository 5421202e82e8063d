"""The ``idm`` family: the Intelligent Driver Model with a gap-acceptance rule at the merge.

Car following is the IDM of Treiber, Hennecke and Helbing (2000), "Congested traffic states in
empirical observations and microscopic simulations", with the free-road exponent ``delta = 4``::

    a_idm = a [1 - (v / v0)^4 - (s* / s)^2],   s* = s0 + max(0, v T + v dv / (2 sqrt(a b)))

At the merge the ramp driver treats a stop line, ``r_safe`` before the conflict point, as a
standing leader until it accepts the gap: the CAV's time to reach the conflict point, less the
driver's own time to reach it accelerating at ``a``, must be at least its critical gap (the margin
it wants at the conflict point, the quantity SUMO's ``jmTimegapMinor`` sets). The line is put
``r_safe`` before the point because the scenario's safety metric counts a ramp vehicle within
``r_safe`` of the conflict point as in conflict with a CAV passing it. Once the driver can no
longer stop before that line braking at the HDV's bound (it is committed), the line it brakes
for while the gap is not accepted is the last one short of a collision, ``r_collision`` before
the conflict point. Once the CAV has passed the conflict point and is ahead, it is the leader.

Parameter ranges (drawn uniformly per episode; :class:`IDMRanges`):

- desired speed ``v0`` 10-16 m/s: the scenario's own desired-speed range (the IRL drivers'
  ``v_ref``), around the 54 km/h (15 m/s) city value of Treiber and Kesting (2013, *Traffic Flow
  Dynamics*, Table 11.2);
- time headway ``T`` 1.0-1.6 s: from Treiber and Kesting's city value (1.0 s) to the 1.6 s of
  Treiber, Hennecke and Helbing (2000);
- jam distance ``s0`` 1.5-2.5 m: around the 2 m of both;
- maximum acceleration ``a`` 0.73-1.5 m/s^2: from the 0.73 m/s^2 of Treiber, Hennecke and Helbing
  (2000) past Treiber and Kesting's 1.0 m/s^2 to a brisker ramp driver;
- comfortable deceleration ``b`` 1.5-2.0 m/s^2: Treiber and Kesting's 1.5 m/s^2 and Treiber,
  Hennecke and Helbing's 1.67 m/s^2, up to 2 m/s^2;
- critical gap 0.5-2.0 s: the range of the SUMO drivers' ``jmTimegapMinor`` in
  ``MergeRampSumo-v0`` around SUMO's default of 1 s.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from merge_env.backend import NUMPY, SCALAR, compilable
from merge_env.human.protocol import DriverFamily

INF = math.inf
MIN_GAP = 0.1  # m: the IDM's gap is kept above this, so that s* / s stays finite


@dataclass(frozen=True)
class IDMRanges:
    """Uniform ranges of the ``idm`` family's parameters (see the module's docstring for sources).

    Attributes:
        desired_speed: ``v0``, m/s.
        time_headway: ``T``, s.
        min_gap: ``s0``, m.
        max_accel: ``a``, m/s^2.
        comfortable_decel: ``b``, m/s^2.
        critical_gap: the margin at the conflict point the driver accepts, s.
    """

    desired_speed: tuple[float, float] = (10.0, 16.0)
    time_headway: tuple[float, float] = (1.0, 1.6)
    min_gap: tuple[float, float] = (1.5, 2.5)
    max_accel: tuple[float, float] = (0.73, 1.5)
    comfortable_decel: tuple[float, float] = (1.5, 2.0)
    critical_gap: tuple[float, float] = (0.5, 2.0)

    def __post_init__(self) -> None:
        for name, (lo, hi) in asdict(self).items():
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                raise ValueError(f"IDMRanges.{name} must be a finite (low, high) with 0 < low <= high, got {(lo, hi)}")


@compilable
def idm_accel(v, gap, dv, v0, T, s0, a, b, xp=NUMPY):
    """The IDM's acceleration, m/s^2, at speed ``v`` with ``gap`` (m, ``inf``: a free road) to a
    leader approached at ``dv = v - v_leader`` (m/s)."""
    s_star = s0 + xp.maximum(v * T + v * dv / (2.0 * xp.sqrt(a * b)), 0.0)
    ratio = v / v0
    ratio2 = ratio * ratio
    inter = s_star / xp.maximum(gap, MIN_GAP)
    return a * (1.0 - ratio2 * ratio2 - inter * inter)


@compilable
def ramp_idm_accel(z1, v1, z2, v2, params, geometry, xp=NUMPY):
    """The ramp driver's IDM acceleration with gap acceptance (the module's docstring).

    Args:
        z1, v1, z2, v2: the CAV's and the HDV's positions (m) and speeds (m/s).
        params: ``(v0, T, s0, a, b, critical_gap)``.
        geometry: ``(z_c, stop_line, last_line, vehicle_length, max_brake)``: the conflict point,
            the stop line and the last line short of a collision (m), the CAV's length (m), the
            HDV's hardest braking (m/s^2, > 0).
    """
    v0, T, s0, a, b, critical_gap = params
    z_c, stop_line, last_line, length, max_brake = geometry
    cav_leads = (z1 >= z_c) & (z1 > z2)
    lead_gap = xp.where(cav_leads, z1 - z2 - length, INF)
    t_cav = (z_c - z1) / xp.maximum(v1, 1e-3)
    own = xp.maximum(z_c - z2, 0.0)
    t_own = (xp.sqrt(v2 * v2 + 2.0 * a * own) - v2) / a
    accepted = t_cav - t_own >= critical_gap
    committed = z2 + v2 * v2 / (2.0 * max_brake) > stop_line
    waits = (z1 < z_c) & (z2 < last_line) & xp.logical_not(accepted)
    stop_gap = xp.where(waits, xp.where(committed, last_line, stop_line) - z2, INF)
    to_stop = stop_gap < lead_gap
    gap = xp.where(to_stop, stop_gap, lead_gap)
    dv = xp.where(to_stop, v2, xp.where(cav_leads, v2 - v1, 0.0))
    return idm_accel(v2, gap, dv, v0, T, s0, a, b, xp)


def idm_geometry(config, vehicle_length: float) -> tuple[float, float, float, float, float]:
    """The ``geometry`` of :func:`ramp_idm_accel` in a scenario ``config``."""
    c = config
    return (
        c.conflict_point,
        c.conflict_point - c.r_safe,
        c.conflict_point - c.r_collision,
        vehicle_length,
        -c.hdv_accel[0],
    )


class IDMDriver(DriverFamily):
    """The ``idm`` family (the module's docstring): ``gym.make("MergeRamp-v0", driver="idm")``,
    or ``driver=IDMDriver(IDMRanges(...))`` for other ranges.

    Args:
        ranges: the parameter ranges.
        vehicle_length: the CAV's length, m, subtracted from the gap when it leads.
    """

    name = "idm"
    PARAMETERS = tuple(IDMRanges.__dataclass_fields__)

    def __init__(self, ranges: IDMRanges | None = None, vehicle_length: float = 5.0):
        self.range_set = ranges or IDMRanges()
        if not (math.isfinite(vehicle_length) and vehicle_length >= 0.0):
            raise ValueError(f"vehicle_length must be a finite number >= 0 m, got {vehicle_length!r}")
        self.vehicle_length = float(vehicle_length)

    def ranges(self) -> dict[str, tuple[float, float]]:
        return asdict(self.range_set)

    def bind(self, config, num_envs: int) -> None:
        super().bind(config, num_envs)
        c = config
        self.geometry = idm_geometry(c, self.vehicle_length)
        self._geometry_array = np.array(self.geometry)

    def checked(self, fixed, n=1):
        out = super().checked(fixed, n)
        bad = [k for k, v in out.items() if np.any(v <= 0.0)]
        if bad:
            raise ValueError(f"idm driver parameter(s) {bad} must be > 0")
        return out

    def acceleration(self, state: tuple) -> float:
        z1, v1, _, z2, v2, _ = state
        return ramp_idm_accel(z1, v1, z2, v2, self._row0, self.geometry, SCALAR)

    def accelerations(self, state: tuple, xp=NUMPY) -> np.ndarray:
        z1, v1, _, z2, v2, _ = state
        return ramp_idm_accel(z1, v1, z2, v2, tuple(self.params), self.geometry, xp)

    def compiled_accelerations(self, state: np.ndarray) -> np.ndarray:
        from merge_env import step_kernel  # imports numba: only for a compiled env

        return step_kernel.idm_accelerations(state, self.params, self._geometry_array)

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and (other.range_set, other.vehicle_length) == (
            self.range_set,
            self.vehicle_length,
        )

    def __hash__(self) -> int:
        return hash((type(self), self.range_set, self.vehicle_length))

    def __repr__(self) -> str:
        return f"IDMDriver({self.range_set!r}, vehicle_length={self.vehicle_length})"
