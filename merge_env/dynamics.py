"""Vehicle dynamics: the double integrator of eq. 3 and the bounds it runs within."""

from __future__ import annotations

from merge_env.backend import NUMPY, compilable


@compilable
def integrate(z, v, u, dt):
    """One step of ``z' = z + dt v + dt^2 u / 2``, ``v' = v + dt u`` (SI units)."""
    return z + dt * v + 0.5 * dt * dt * u, v + dt * u


@compilable
def feasible_interval(v, u_min, u_max, v_min, v_max, dt, xp=NUMPY):
    """``(lo, hi)``: accelerations in ``[u_min, u_max]`` that keep ``v + dt u`` in ``[v_min, v_max]``.

    Where the speed is already outside its range (only possible through a user-given initial
    state), the interval collapses to the bound nearest to bringing it back.
    """
    lo = xp.maximum(u_min, (v_min - v) / dt)
    hi = xp.minimum(u_max, (v_max - v) / dt)
    lo = xp.minimum(lo, u_max)
    return lo, xp.maximum(lo, hi)


@compilable
def stopping_distance(v, u_brake, dt, xp=NUMPY):
    """The distance (m) a vehicle at speed ``v`` (m/s) covers braking at ``u_brake`` (< 0, m/s^2)
    until it stands, stepped as :func:`bounded_step` steps it (speed floor 0): whole steps at
    ``u_brake``, then the one step that ends at rest.  ``z + stopping_distance(v)`` stays the same
    along braking, which makes "able to stop short of a line" an invariant of braking."""
    loss = -u_brake * dt  # speed lost per whole braking step
    n = xp.floor(v / loss)
    rest = v - n * loss
    return n * dt * v - 0.5 * loss * dt * n * n + 0.5 * rest * dt


@compilable
def bounded_step(z, v, u, u_min, u_max, v_min, v_max, dt, xp=NUMPY):
    """Apply acceleration ``u`` clipped to the feasible interval and integrate one step.

    Returns:
        ``(z', v', u_applied)``; the speed is clipped once more so that rounding never leaves
        it a hair outside ``[v_min, v_max]``.
    """
    lo, hi = feasible_interval(v, u_min, u_max, v_min, v_max, dt, xp)
    u_applied = xp.clip(u, lo, hi)
    z_next, v_next = integrate(z, v, u_applied, dt)
    return z_next, xp.clip(v_next, v_min, v_max), u_applied
