"""The shield's check compiled with numba: every candidate plan rolled out against every
hypothesis, one episode, candidate and hypothesis at a time, by the scenario's own functions on
scalars (:func:`~merge_env.scenario.move_cav`, :func:`~merge_env.scenario.move_hdv`, the IRL
driver's :func:`~merge_env.driver.action`, :func:`~merge_env.dynamics.stopping_distance`), so
that it gives what the numpy method :meth:`~agents.shield.SafetyShield.check` gives, bit for bit
(tests/test_shield_kernel.py).  The numpy method stays the reference (``ShieldConfig(compiled=False)``).

The numpy check builds arrays of (episodes, candidates, hypotheses, window) for every step of the
window; the kernel keeps one vehicle pair in registers and ends a hypothesis's rollout once its
remaining steps can change none of the answers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

import merge_env.backend
import merge_env.cubic
import merge_env.dynamics
import merge_env.scenario
from merge_env import compiled, driver, dynamics, scenario, step_kernel
from merge_env.compiled import numba_backend

compiled.drop_stale_cache(
    __file__,
    compiled.sources_of(
        merge_env.backend, merge_env.cubic, merge_env.dynamics, merge_env.scenario, driver, compiled, step_kernel
    ),
)

_JIT = dict(cache=True, error_model="numpy")


def constants(r_safe: float, brake: float, may_stand: bool, live_gap: float, live_speed: float) -> np.ndarray:
    """The check's numbers beside the step's (:func:`check`'s ``k``): ``r_safe`` (m), the CAV's
    hard braking (m/s^2), whether the CAV may stand (else it never stops short of anything), and
    the liveness thresholds ``LIVE_GAP`` (m) and ``LIVE_SPEED`` (m/s)."""
    return np.array([r_safe, brake, 1.0 if may_stand else 0.0, live_gap, live_speed], float)


@njit(parallel=True, **_JIT)
def check(states, drivers, candidates, q, k, worst, live, safe):
    """:meth:`~agents.shield.SafetyShield.check` of ``candidates`` (n, C, W) from ``states``
    (n, 6) against ``drivers`` (4, n, K), written into ``worst``, ``live`` and ``safe`` (n, C),
    the episodes spread over numba's threads (each episode's answer is the same on any number).
    ``q`` is :func:`merge_env.step_kernel.packed`, ``k`` :func:`constants`."""
    for i in prange(candidates.shape[0]):
        _check_episode(i, states, drivers, candidates, q, k, worst, live, safe)


@njit(**_JIT)
def _check_episode(i, states, drivers, candidates, q, k, worst, live, safe):
    xp = numba_backend()
    p, m = step_kernel.unpack(q)
    z_c, r_safe, brake, may_stand, live_gap, live_speed = p.conflict_point, k[0], k[1], k[2] > 0, k[3], k[4]
    n_cand, w = candidates.shape[1], candidates.shape[2]
    cav_z, cav_v = np.empty(w + 1), np.empty(w + 1)
    for c in range(n_cand):
        z1, v1 = states[i, 0], states[i, 1]
        for t in range(w):
            cav_z[t], cav_v[t] = z1, v1
            z1, v1, _ = scenario.move_cav(z1, v1, candidates[i, c, t], p, xp)
        cav_z[w], cav_v[w] = z1, v1
        stoppable = may_stand and z1 + dynamics.stopping_distance(v1, brake, p.dt, xp) <= z_c - r_safe
        cav_past = z1 >= z_c + r_safe
        smallest, all_live, all_safe = math.inf, True, True
        for h in range(drivers.shape[2]):
            w1, w2, w3, v_ref = drivers[0, i, h], drivers[1, i, h], drivers[2, i, h], drivers[3, i, h]
            z2, v2 = states[i, 3], states[i, 4]
            past = cav_past
            for t in range(w):
                u2 = driver.action(m, z2, v2, cav_z[t], cav_v[t], w1, w2, w3, v_ref, xp)
                z2, v2, _ = scenario.move_hdv(z2, v2, u2, p, xp)
                a, b = cav_z[t + 1] - z_c, z2 - z_c
                smallest = min(smallest, math.sqrt(a * a + b * b))
                # Positions never decrease, so once a vehicle is past the conflict point by the
                # smallest distance so far, no later step comes closer; the window then ends in
                # the terminal set when either vehicle is r_safe past the point: nothing to learn.
                if (cav_past and a >= smallest) or (b >= smallest and b >= r_safe):
                    past = True
                    break
            past = past or z2 >= z_c + r_safe
            clear = z2 <= z_c - r_safe - live_gap or v2 >= live_speed
            all_live &= past or (stoppable and clear)
            all_safe &= past or stoppable
        worst[i, c], live[i, c], safe[i, c] = smallest, all_live, all_safe
