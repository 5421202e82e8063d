"""Who was responsible for a close approach: RSS's rule for routes of different priority.

Responsibility-Sensitive Safety (Shalev-Shwartz, Shammah, Shashua 2017, "On a Formal Model of
Safe and Scalable Self-driving Cars", the rules for routes of different priority, "right of way
is given, not taken", and responsibility judged at the *blame time*, when the situation became
one the CAV could no longer get out of) applied to the merge, where the ramp is the route of
lower priority (as SUMO's junction model has it):

- the *conflict zone* is the stretch ``[z_c - zone, z_c + zone]`` of each road; with ``zone =
  r_safe`` an unsafe approach (conflict distance below ``r_safe``) needs both vehicles in it;
- the CAV *commits* at the step after which it can no longer brake to a stop before the zone
  (:func:`~merge_env.dynamics.stopping_distance` at its braking bound, exact for the env's
  steps); that step is the blame time (an episode that starts committed: its first state);
- the ramp vehicle *can still stop* before the zone when it stands still short of it, or when,
  after a response time ``rho`` at its worst-case acceleration ``a_max`` and then braking at
  ``b_min``, it stands before ``z_c - zone``: ``z2 + v2 rho + a_max rho^2 / 2 + (v2 + a_max
  rho)^2 / (2 b_min) <= z_c - zone``;
- the CAV may commit while the ramp vehicle can still stop before the zone (the ramp vehicle must
  then yield: its response time covers the step in which the CAV commits);
- the CAV is *responsible* for an unsafe episode when, in the state from which it committed, the
  ramp vehicle could no longer stop before the zone and had not yet left it: it cut in front of a
  committed vehicle, or followed a vehicle in the zone too closely.

A ramp vehicle standing still is taken to be able to stay standing: the response-time worst case
is a driver still carrying on a motion before it responds, and one at rest at a stop line is
already yielding (without this, a vehicle waiting within 0.66 m of the zone, where SUMO's drivers
wait, would hold the right of way by standing there).

The rules are a few lines of arithmetic on the two vehicles' longitudinal states; the ``ad-rss``
library computes them for general road geometries through its own world model of lanes and
objects, which this one-dimensional scenario would have to build each step for the same answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from merge_env.backend import NUMPY, compilable
from merge_env.dynamics import stopping_distance


@dataclass(frozen=True)
class RightOfWay:
    """The parameters of the responsibility rule (SI units).

    Attributes:
        response_time: the ramp driver's response time ``rho``, s.
        accel: its worst-case acceleration during the response time, m/s^2; ``None``: the HDV's
            acceleration bound.
        brake: the braking it is sure to manage after it, ``b_min``, m/s^2 (> 0).
        zone: half-length of the conflict zone on each road, m; ``None``: ``r_safe``.

    RSS leaves these to the application; the defaults are this project's: a brisk human response
    (0.5 s) and firm but not emergency braking (4 m/s^2, under the HDV's 5). With them a ramp
    vehicle moving at 5 m/s needs 8.2 m to stop, one at 10 m/s 21.9 m.
    """

    response_time: float = 0.5
    accel: float | None = None
    brake: float = 4.0
    zone: float | None = None


class RuleArgs(NamedTuple):
    """The rule in numbers, for one scenario (``MergeRampConfig.right_of_way_args``)."""

    zone_lo: float  # m: z_c - zone
    zone_hi: float  # m: z_c + zone
    response_time: float  # s
    accel: float  # m/s^2: the ramp vehicle's worst case during the response time
    brake: float  # m/s^2 (> 0): its braking after it
    cav_brake: float  # m/s^2 (< 0): the CAV's braking bound, which decides when it commits
    dt: float  # s: the env's step


@compilable
def rss_stopping_distance(v, response_time: float, accel: float, brake: float):
    """Distance (m) a vehicle at speed ``v`` (m/s) needs to stand still when it accelerates at
    ``accel`` for ``response_time`` s and then brakes at ``brake`` (RSS's worst case)."""
    v_resp = v + accel * response_time
    return v * response_time + 0.5 * accel * response_time * response_time + v_resp * v_resp / (2.0 * brake)


@compilable
def ramp_committed(z2, v2, rule: RuleArgs, xp=NUMPY):
    """Whether the ramp vehicle at ``(z2, v2)`` can no longer stop before the zone and has not yet
    left it (``z2 < zone_hi``): committing the CAV then is taking the right of way."""
    moving = v2 > 0.0
    reach = xp.where(moving, rss_stopping_distance(v2, rule.response_time, rule.accel, rule.brake), 0.0)
    return (z2 < rule.zone_hi) & (z2 + reach > rule.zone_lo)


@compilable
def cav_committed(z1, v1, rule: RuleArgs, xp=NUMPY):
    """Whether the CAV at ``(z1, v1)`` can no longer brake to a stop before the zone."""
    return z1 + stopping_distance(v1, rule.cav_brake, rule.dt, xp) >= rule.zone_lo


@compilable
def initial_flags(z1, v1, z2, v2, rule: RuleArgs, xp=NUMPY) -> tuple:
    """``(committed, violation)`` (each 0.0 or 1.0) of an episode starting in ``(z1, v1, z2,
    v2)``: whether the CAV starts committed, and whether it does so while the ramp vehicle could
    no longer stop."""
    committed = cav_committed(z1, v1, rule, xp)
    return xp.where(committed, 1.0, 0.0), xp.where(committed & ramp_committed(z2, v2, rule, xp), 1.0, 0.0)


@compilable
def update_flags(committed, violation, hdv_before: tuple, after: tuple, rule: RuleArgs, xp=NUMPY) -> tuple:
    """``(committed, violation)`` after a step in which the CAV reached ``after = (z1', v1')``:
    the violation is set at the step the CAV commits, from the ramp vehicle's state
    ``hdv_before = (z2, v2)`` before it (the state the CAV decided in). Committing happens once
    (``z1 + stopping_distance(v1)`` never decreases), so the flag carries it from step to step."""
    z2, v2 = hdv_before
    now = cav_committed(after[0], after[1], rule, xp)
    committing = (committed == 0.0) & now
    return xp.where(now, 1.0, 0.0), xp.update_where(committing, (violation,), _violation, z2, v2, rule, xp)[0]


@compilable
def _violation(z2, v2, rule: RuleArgs, xp):
    """``(1.0,)`` where committing the CAV now takes the right of way, else ``(0.0,)``."""
    return (xp.where(ramp_committed(z2, v2, rule, xp), 1.0, 0.0),)
