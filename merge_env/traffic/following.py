"""How a vehicle in traffic reacts to its leader, for any back-end: the numpy step of
:mod:`merge_env.traffic.sim` calls these on arrays over vehicles, the compiled one of
:mod:`merge_env.traffic.kernel` on one vehicle at a time (both through ``xp``), so that each
equation has one implementation. The HDV's own choice is the IRL driver's with a leader,
:func:`merge_env.driver.following_action`; this module gives it its ``slack``.
"""

from __future__ import annotations

import math

from merge_env.backend import NUMPY, compilable
from merge_env.human.idm import idm_accel

CAV_TIME_HEADWAY, CAV_COMFORT_BRAKE = 1.5, 2.0
"""The uncontrolled CAVs' IDM: time headway (s) and comfortable braking (m/s^2)."""


@compilable
def leader_slack(z, v, z_lead, v_lead, length, min_gap, time_headway, dt):
    """How far a driver's next position, coasting, stays short of the one that leaves its desired
    gap ``min_gap + time_headway v`` behind its leader's next position, coasting (m)."""
    coasting = z + dt * v
    wanted = z_lead + dt * v_lead - length - (min_gap + time_headway * v)
    return wanted - coasting


@compilable
def no_overlap_cap(z, v, z_lead, v_lead, lead_brake, length, dt, xp=NUMPY):
    """The most a vehicle may accelerate (m/s^2) and still end the step a ``length`` behind where
    its leader ends braking at ``lead_brake`` (< 0, m/s^2) as hard as it can."""
    stops = v_lead + lead_brake * dt < 0.0
    lead_z = xp.where(
        stops, z_lead + v_lead * v_lead / (-2.0 * lead_brake), z_lead + v_lead * dt + 0.5 * lead_brake * dt * dt
    )
    room = lead_z - length - z - dt * v
    return room / (0.5 * dt * dt)


@compilable
def cav_following_accel(v, lead_gap, v_lead, partner_gap, v_partner, v_max, min_gap, a_max, xp=NUMPY):
    """An uncontrolled CAV's IDM acceleration (m/s^2) behind its leader ``lead_gap`` ahead (m,
    ``inf``: none), or behind its conflict partner mapped onto its road when that is nearer
    (``partner_gap``, the ``idm`` CAV's rule)."""
    use_partner = partner_gap < lead_gap
    gap = xp.where(use_partner, partner_gap, lead_gap)
    dv = xp.where(gap < math.inf, v - xp.where(use_partner, v_partner, v_lead), 0.0)
    return idm_accel(v, gap, dv, v_max, CAV_TIME_HEADWAY, min_gap, a_max, CAV_COMFORT_BRAKE, xp)
