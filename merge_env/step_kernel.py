"""The envs' step compiled with numba: a loop over the episodes (one in a single env), each
stepped by the scenario's own functions on scalars (:func:`~merge_env.scenario.move_hdv`,
:func:`~merge_env.scenario.advance_pair`, the IRL driver's :func:`~merge_env.driver.action`),
so that every episode is the one the numpy path steps, bit for bit.

Arrays hold one row per quantity and one column per episode: the state ``(6, N)`` as ``y_t``,
the statistics ``(9, N)`` in the fields' order of :class:`~merge_env.metrics.EpisodeStats`.
"""

from __future__ import annotations

import numpy as np
from numba import get_num_threads, njit, prange

from merge_env import backend, compiled, cubic, driver, dynamics, metrics, responsibility, scenario
from merge_env.compiled import DriverParams, driver_params, numba_backend
from merge_env.driver import DriverModel
from merge_env.human import idm
from merge_env.metrics import EpisodeStats
from merge_env.responsibility import RuleArgs
from merge_env.scenario import StepParams

compiled.drop_stale_cache(
    __file__, compiled.sources_of(backend, compiled, cubic, driver, dynamics, idm, metrics, responsibility, scenario)
)

_JIT = dict(cache=True, error_model="numpy")

NO_DRIVERS = np.empty((4, 0))
"""The ``drivers`` of :func:`step` when the HDVs' accelerations are given (no IRL driver)."""


def packed(params: StepParams, model: DriverModel) -> np.ndarray:
    """The scenario's step parameters and the HDV's driver model as one float64 array, the form
    the kernels take (numba reads an array's type at a call far faster than a namedtuple's)."""
    return np.array([*params[:-1], *params.right_of_way, *driver_params(model)], float)


@njit(**_JIT)
def unpack(q):
    """The :class:`StepParams` and :class:`DriverParams` of :func:`packed`'s array (in kernels)."""
    # packed's layout: StepParams' ten numbers, then the rule's seven, then the driver model's seven
    rule = RuleArgs(q[10], q[11], q[12], q[13], q[14], q[15], q[16])
    p = StepParams(q[0], q[1], q[2], q[3], q[4], q[5], q[6], q[7], q[8], q[9], rule)
    return p, DriverParams(q[17], q[18], q[19], q[20], q[21], q[22], q[23])


@njit(**_JIT)
def step(state, stats, u, u2, drivers, q, out_state, out_stats, distance, requested):
    """One step of every episode, written into the ``out_`` arrays: the CAVs apply ``u`` (N,,
    box-clipped, m/s^2) and the HDVs' drivers ask for ``u2`` (N,), or, where ``drivers`` (4, N)
    has columns, the IRL drivers ``(w1, w2, w3, v_ref)`` choose it; ``requested`` gets the HDVs'
    accelerations before their bounds and ``distance`` the conflict distances (m).  ``q`` is
    :func:`packed`."""
    _step_episodes(0, u.shape[0], state, stats, u, u2, drivers, q, out_state, out_stats, distance, requested)


def threads() -> int:
    """numba's threads in this process (one in the benchmark's workers, which step in parallel
    processes instead)."""
    return get_num_threads()


@njit(parallel=True, **_JIT)
def step_parallel(state, stats, u, u2, drivers, q, out_state, out_stats, distance, requested, blocks):
    """:func:`step` with the episodes cut into ``blocks`` contiguous blocks, one a numba thread
    (each episode's numbers are the same as alone: it reads and writes only its own columns)."""
    n = u.shape[0]
    for b in prange(blocks):
        lo, hi = b * n // blocks, (b + 1) * n // blocks
        _step_episodes(lo, hi, state, stats, u, u2, drivers, q, out_state, out_stats, distance, requested)


@njit(**_JIT)
def _step_episodes(lo, hi, state, stats, u, u2, drivers, q, out_state, out_stats, distance, requested):
    """:func:`step` of the episodes ``lo`` to ``hi - 1``."""
    # The episode's body is written in the loop rather than called: a call per episode (its
    # arrays' reference counts, the back-end built again) took half the time of a step.
    xp = numba_backend()
    p, m = unpack(q)
    for i in range(lo, hi):
        s = (state[0, i], state[1, i], state[2, i], state[3, i], state[4, i], state[5, i])
        st = EpisodeStats(
            stats[0, i], stats[1, i], stats[2, i], stats[3, i], stats[4, i], stats[5, i], stats[6, i], stats[7, i],
            stats[8, i],
        )  # fmt: skip
        if drivers.shape[1] > 0:
            w = drivers[:, i]
            requested[i] = driver.action(m, s[3], s[4], s[0], s[1], w[0], w[1], w[2], w[3], xp)
        else:
            requested[i] = u2[i]
        hdv_next = scenario.move_hdv(s[3], s[4], requested[i], p, xp)
        nxt, st, distance[i] = scenario.advance_pair(s, st, u[i], hdv_next, p, xp)
        for row in range(6):
            out_state[row, i] = nxt[row]
        for row in range(9):
            out_stats[row, i] = st[row]


@njit(**_JIT)
def begin(idx, start, q, state, stats):
    """Start the episodes of the columns ``idx`` (m,) at ``start`` ``(z1, v1, z2, v2)`` (4, m):
    their ``state`` (6, N) with no previous actions and their statistics ``stats`` (9, N)
    (:func:`~merge_env.metrics.initial_stats`)."""
    xp = numba_backend()
    p, _ = unpack(q)
    for k in range(idx.shape[0]):
        i = idx[k]
        z1, v1, z2, v2 = start[0, k], start[1, k], start[2, k], start[3, k]
        fresh = metrics.initial_stats((z1, v1, z2, v2), p.conflict_point, p.right_of_way, xp)
        state[0, i], state[1, i], state[2, i], state[3, i], state[4, i], state[5, i] = z1, v1, 0.0, z2, v2, 0.0
        for row in range(9):
            stats[row, i] = fresh[row]


@njit(**_JIT)
def idm_accelerations(state, params, geometry):
    """The ``idm`` family's accelerations (N,) in ``state`` (6, N): its parameters ``params``
    (6, N), ``geometry`` (5,) (:func:`~merge_env.human.idm.ramp_idm_accel`)."""
    xp = numba_backend()
    g = (geometry[0], geometry[1], geometry[2], geometry[3], geometry[4])
    out = np.empty(state.shape[1])
    for i in range(state.shape[1]):
        p = (params[0, i], params[1, i], params[2, i], params[3, i], params[4, i], params[5, i])
        out[i] = idm.ramp_idm_accel(state[0, i], state[1, i], state[3, i], state[4, i], p, g, xp)
    return out
