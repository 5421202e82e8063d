"""Safety and performance metrics of an episode (docs/specification.md, section 3).

The running statistics are an immutable :class:`EpisodeStats` of floats (single env) or arrays
(vector env), advanced by :func:`update_stats` and turned into the metric names of the
specification by :func:`episode_metrics`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from merge_env.backend import NUMPY, compilable
from merge_env.responsibility import RuleArgs, initial_flags, update_flags

METRIC_NAMES = (
    "min_conflict_distance",
    "unsafe",
    "collision",
    "cav_responsible",
    "travel_time",
    "energy",
    "jerk_rms",
    "pet",
    "order",
)
"""The keys of :func:`episode_metrics`, in its order."""

ORDER_NAMES = ("none", "cav_first", "hdv_first")
"""``order`` codes: 0 neither vehicle crossed the conflict point, 1 the CAV first, 2 the HDV first."""


@compilable
def conflict_distance(z1, z2, z_c, xp=NUMPY):
    """``d = sqrt((z1 - z_c)^2 + (z2 - z_c)^2)``, m: distance from "both at the conflict point"."""
    a = z1 - z_c
    b = z2 - z_c
    return xp.sqrt(a * a + b * b)


@compilable
def crossing_time(z, v, u, target, dt, xp=NUMPY):
    """Time into a step, s, at which ``z + v t + u t^2 / 2`` reaches ``target``.

    Only meaningful where the step does reach ``target``; the root is taken in the form that
    stays accurate when ``u`` is near zero.
    """
    s = target - z
    root = xp.sqrt(xp.maximum(v * v + 2.0 * u * s, 0.0))
    denom = v + root
    return xp.where(denom > 0.0, 2.0 * s / xp.where(denom > 0.0, denom, 1.0), dt)


@compilable
def _time_reached(t0, z, v, u, target, dt, xp):
    return (t0 + crossing_time(z, v, u, target, dt, xp),)


class EpisodeStats(NamedTuple):
    """Running statistics of an episode; every field is a float or an array of them."""

    steps: object
    min_distance: object
    energy: object
    jerk_sq_sum: object
    t_cav_cross: object
    t_hdv_cross: object
    t_cav_exit: object
    cav_committed: object
    """1.0 once the CAV can no longer brake to a stop before the conflict zone, else 0.0."""
    cav_violation: object
    """1.0 once the CAV has committed to the conflict zone while the ramp vehicle could no longer
    stop before it (:mod:`merge_env.responsibility`), else 0.0."""


@compilable
def initial_stats(start: tuple, z_c, rule: RuleArgs, xp=NUMPY) -> EpisodeStats:
    """Statistics of an episode that has just started in ``start = (z1, v1, z2, v2)``."""
    z1, v1, z2, v2 = start
    d = conflict_distance(z1, z2, z_c, xp)
    zero = d * 0.0
    nan = zero + math.nan
    committed, violation = initial_flags(z1, v1, z2, v2, rule, xp)
    return EpisodeStats(zero, d, zero, zero, nan, nan, nan, committed + zero, violation + zero)


@compilable
def update_stats(
    stats: EpisodeStats, prev, nxt, distance, u1_prev, z_c, z_end, dt, right_of_way: RuleArgs, xp=NUMPY
) -> EpisodeStats:
    """Advance the statistics over one step.

    Args:
        prev: ``(z1, v1, u1, z2, v2, u2)`` before the step, with the accelerations applied in it.
        nxt: ``(z1, v1, z2)`` after the step, m and m/s.
        distance: the conflict distance after the step, m.
        u1_prev: the CAV's acceleration of the step before, m/s^2 (0 at the first step).
        right_of_way: the responsibility rule (:class:`~merge_env.responsibility.RuleArgs`).
    """
    z1, v1, u1, z2, v2, u2 = prev
    z1n, v1n, z2n = nxt
    t0 = stats.steps * dt
    jerk = (u1 - u1_prev) / dt

    def first_reach(t_prev, z, v, u, zn, target):
        now = (z < target) & (zn >= target) & xp.isnan(t_prev)
        return xp.update_where(now, (t_prev,), _time_reached, t0, z, v, u, target, dt, xp)[0]

    flags = (stats.cav_committed, stats.cav_violation)
    committed, violation = update_flags(*flags, (z2, v2), (z1n, v1n), right_of_way, xp)
    return EpisodeStats(
        steps=stats.steps + 1.0,
        min_distance=xp.minimum(stats.min_distance, distance),
        energy=stats.energy + 0.5 * u1 * u1 * dt,
        jerk_sq_sum=stats.jerk_sq_sum + jerk * jerk,
        t_cav_cross=first_reach(stats.t_cav_cross, z1, v1, u1, z1n, z_c),
        t_hdv_cross=first_reach(stats.t_hdv_cross, z2, v2, u2, z2n, z_c),
        t_cav_exit=first_reach(stats.t_cav_exit, z1, v1, u1, z1n, z_end),
        cav_committed=committed,
        cav_violation=violation,
    )


def crossing_order(t_cav, t_hdv, xp=NUMPY):
    """Index into :data:`ORDER_NAMES` from the two crossing times (NaN: not crossed)."""
    cav_crossed = xp.logical_not(xp.isnan(t_cav))
    hdv_crossed = xp.logical_not(xp.isnan(t_hdv))
    cav_first = cav_crossed & (xp.logical_not(hdv_crossed) | (t_cav <= t_hdv))
    return xp.where(cav_first, 1, xp.where(hdv_crossed, 2, 0))


def episode_metrics(stats: EpisodeStats, r_safe: float, r_collision: float, xp=NUMPY) -> dict:
    """The metrics of docs/specification.md, section 3 from the statistics at the episode's end.

    ``cav_responsible`` is an unsafe episode in which the CAV took the right of way
    (:mod:`merge_env.responsibility`); ``travel_time`` is the exact time the CAV reaches ``z_end``
    within its last step (NaN if it never did); ``pet`` is the time between the first vehicle
    reaching ``z_c`` and the second (NaN if the second never did); ``order`` is a name from
    :data:`ORDER_NAMES`.
    """
    steps = xp.maximum(stats.steps, 1.0)
    order = crossing_order(stats.t_cav_cross, stats.t_hdv_cross, xp)
    return {
        "min_conflict_distance": stats.min_distance,
        "unsafe": stats.min_distance < r_safe,
        "collision": stats.min_distance < r_collision,
        "cav_responsible": (stats.min_distance < r_safe) & (stats.cav_violation > 0.0),
        "travel_time": stats.t_cav_exit,
        "energy": stats.energy,
        "jerk_rms": xp.sqrt(stats.jerk_sq_sum / steps),
        "pet": xp.abs(stats.t_hdv_cross - stats.t_cav_cross),
        "order": xp.take(ORDER_NAMES, order),
    }
