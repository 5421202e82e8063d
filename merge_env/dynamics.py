"""Vehicle dynamics: the double integrator of eq. 3 and the bounds it runs within."""

from __future__ import annotations

from merge_env.backend import NUMPY


def integrate(z, v, u, dt):
    """One step of ``z' = z + dt v + dt^2 u / 2``, ``v' = v + dt u`` (SI units)."""
    return z + dt * v + 0.5 * dt * dt * u, v + dt * u


def feasible_interval(v, u_min, u_max, v_min, v_max, dt, xp=NUMPY):
    """``(lo, hi)``: accelerations in ``[u_min, u_max]`` that keep ``v + dt u`` in ``[v_min, v_max]``.

    Where the speed is already outside its range (only possible through a user-given initial
    state), the interval collapses to the bound nearest to bringing it back.
    """
    lo = xp.maximum(u_min, (v_min - v) / dt)
    hi = xp.minimum(u_max, (v_max - v) / dt)
    lo = xp.minimum(lo, u_max)
    return lo, xp.maximum(lo, hi)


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
