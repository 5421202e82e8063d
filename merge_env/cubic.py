"""Closed-form real roots of a cubic, vectorised through an array back-end."""

from __future__ import annotations

from merge_env.backend import NUMPY, compilable


@compilable
def extreme_real_roots(a3, a2, a1, a0, xp=NUMPY):
    """Smallest and largest real root of ``a3 u^3 + a2 u^2 + a1 u + a0`` with ``a3 > 0``.

    Cardano's formula (one real root) or the trigonometric form (three real roots), each in
    the variant that avoids cancellation; where there is one real root both outputs hold it.

    Returns:
        ``(smallest, largest)``, floats or arrays shaped like the broadcast coefficients.
    """
    a, b, c = a2 / a3, a1 / a3, a0 / a3
    shift = a / 3.0
    p = b - a * shift
    q = (2.0 * a * a / 27.0 - b / 3.0) * a + c
    half_q = 0.5 * q
    p3 = p / 3.0
    disc = half_q * half_q + p3 * p3 * p3

    # One real root (disc > 0): m is the larger-magnitude cube root, n = -p / (3 m).  Finite (and
    # replaced below) where there are three.
    sign_q = xp.where(q >= 0.0, 1.0, -1.0)
    m = xp.cbrt(-half_q - sign_q * xp.sqrt(xp.maximum(disc, 0.0)))
    m_safe = xp.where(m == 0.0, 1.0, m)
    single = m + xp.where(m == 0.0, 0.0, -p / (3.0 * m_safe)) - shift
    return xp.update_where(disc <= 0.0, (single, single), _three_real_roots, p3, half_q, shift, xp)


@compilable
def _three_real_roots(p3, half_q, shift, xp):
    """Smallest and largest of three real roots (``p3 = p / 3 <= 0``).

    The largest is ``2 r cos(theta)``; the other two solve ``t^2 + t0 t + (t0^2 + p) = 0``.
    """
    r = xp.sqrt(xp.maximum(-p3, 0.0))
    r3 = xp.where(r > 0.0, r * r * r, 1.0)
    theta = xp.arccos(xp.clip(-half_q / r3, -1.0, 1.0)) / 3.0
    largest = 2.0 * r * xp.cos(theta)
    smallest = -0.5 * (largest + xp.sqrt(xp.maximum(-3.0 * largest * largest - 12.0 * p3, 0.0)))
    return smallest - shift, largest - shift
