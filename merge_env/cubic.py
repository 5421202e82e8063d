"""Closed-form real roots of a cubic, vectorised through an array back-end."""

from __future__ import annotations

import math

from merge_env.backend import NUMPY

_TWO_PI_3 = 2.0 * math.pi / 3.0


def extreme_real_roots(a3, a2, a1, a0, xp=NUMPY):
    """Smallest and largest real root of ``a3 u^3 + a2 u^2 + a1 u + a0`` with ``a3 > 0``.

    Cardano's formula (one real root) or the trigonometric form (three real roots), each in
    the variant that avoids cancellation; where there is one real root both outputs hold it.
    One Newton step on the original polynomial then removes the rounding that the reduction
    to the depressed cubic introduces when ``a3`` is small against the other coefficients.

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

    # One real root (disc > 0): m is the larger-magnitude cube root, n = -p / (3 m).
    sign_q = xp.where(q >= 0.0, 1.0, -1.0)
    m = xp.cbrt(-half_q - sign_q * xp.sqrt(xp.maximum(disc, 0.0)))
    m_safe = xp.where(m == 0.0, 1.0, m)
    single = m + xp.where(m == 0.0, 0.0, -p / (3.0 * m_safe))

    # Three real roots (disc <= 0, hence p <= 0): t_k = 2 r cos(theta - 2 pi k / 3).
    r = xp.sqrt(xp.maximum(-p3, 0.0))
    r3 = xp.where(r > 0.0, r * r * r, 1.0)
    theta = xp.arccos(xp.clip(-half_q / r3, -1.0, 1.0)) / 3.0
    largest3 = 2.0 * r * xp.cos(theta)
    smallest3 = 2.0 * r * xp.cos(theta + _TWO_PI_3)

    three = disc <= 0.0
    lo = xp.where(three, smallest3, single) - shift
    hi = xp.where(three, largest3, single) - shift
    return _newton_step(a3, a2, a1, a0, lo, xp), _newton_step(a3, a2, a1, a0, hi, xp)


def _newton_step(a3, a2, a1, a0, u, xp):
    f = ((a3 * u + a2) * u + a1) * u + a0
    df = (3.0 * a3 * u + 2.0 * a2) * u + a1
    df_safe = xp.where(df == 0.0, 1.0, df)
    return u - xp.where(df == 0.0, 0.0, f / df_safe)
