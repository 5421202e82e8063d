"""The traffic's step compiled with numba: who reacts to whom, every vehicle's acceleration and
move, and the order on each lane, one vehicle at a time on the same equations as the numpy step
of :mod:`merge_env.traffic.sim` (:mod:`merge_env.traffic.following`, the IRL driver's
:func:`~merge_env.driver.following_action`, :func:`~merge_env.scenario.move_cav`,
:func:`~merge_env.scenario.move_hdv`), so that both give the same episodes bit for bit
(tests/test_traffic_kernel.py). The numpy step stays the reference (``compiled=False``).

Arrays are the :class:`~merge_env.traffic.vehicles.Vehicles` fields, one entry per slot.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

import merge_env.human.idm
import merge_env.traffic.arrivals
import merge_env.traffic.following
import merge_env.traffic.neighbours
from merge_env import backend, compiled, cubic, driver, dynamics, metrics, scenario, step_kernel
from merge_env.compiled import numba_backend, numpy_sum
from merge_env.metrics import EpisodeStats
from merge_env.traffic.arrivals import departure_delay, entrant, entry_speed
from merge_env.traffic.following import cav_following_accel, leader_slack, no_overlap_cap

compiled.drop_stale_cache(
    __file__,
    compiled.sources_of(
        backend,
        compiled,
        cubic,
        driver,
        dynamics,
        metrics,
        scenario,
        step_kernel,
        merge_env.human.idm,
        merge_env.traffic.arrivals,
        merge_env.traffic.following,
        merge_env.traffic.neighbours,
    ),
)

_JIT = dict(cache=True, error_model="numpy")
NONE = -1  # as merge_env.traffic.neighbours.NONE


def packed(step_params: np.ndarray, follow, cav_speed_max: float) -> np.ndarray:
    """The numbers :func:`drive` takes: :func:`merge_env.step_kernel.packed` (the step and the HDV's
    driver model), then the car-following's ``weight``, ``time_headway``, ``min_gap`` and
    ``vehicle_length`` and the CAVs' top speed."""
    extra = (follow.weight, follow.time_headway, follow.min_gap, follow.vehicle_length, cav_speed_max)
    return np.concatenate([step_params, np.array(extra, float)])


@njit(**_JIT)
def neighbours(z, road, alive, z_c, partner, leader):
    """Each vehicle's conflict partner and leader into ``partner`` and ``leader`` (slot, or
    :data:`NONE`): :func:`~merge_env.traffic.neighbours.partners` and
    :func:`~merge_env.traffic.neighbours.leaders`, the first of equals as ``argmin`` takes it."""
    xp = numba_backend()
    n = z.shape[0]
    for i in range(n):
        partner[i] = NONE
        if not alive[i]:
            continue
        best = math.inf
        for j in range(n):
            if alive[j] and road[j] != road[i]:
                rank = merge_env.traffic.neighbours.partner_rank(z[j], z_c, xp)
                if rank < best:
                    best, partner[i] = rank, j
    for i in range(n):
        leader[i] = NONE
        if not alive[i]:
            continue
        best = math.inf
        for j in range(n):
            same_lane = road[j] == road[i] or z[j] >= z_c
            if j != partner[i] and alive[j] and same_lane and z[j] > z[i] and z[j] - z[i] < best:
                best, leader[i] = z[j] - z[i], j


@njit(**_JIT)
def drive(z, v, u, cav, alive, drivers, controlled, actions, partner, leader, q, far):
    """Every vehicle's acceleration (the controlled CAVs' ``actions``, m/s^2; the others' own, as
    :meth:`TrafficSim._accelerations` asks) and its move, ``z``, ``v`` and ``u`` updated in
    place. ``q`` is :func:`packed`; ``far`` where a driver without a partner puts it, m."""
    xp = numba_backend()
    p, m = step_kernel.unpack(q)
    weight, headway, min_gap, length, v_max = q[24], q[25], q[26], q[27], q[28]
    dt = p.dt
    n = z.shape[0]
    accel = np.zeros(n)
    for i in range(n):
        if not alive[i]:
            continue
        a, l, has_partner, has_leader = partner[i], leader[i], partner[i] != NONE, leader[i] != NONE
        a, l = (a if has_partner else 0), (l if has_leader else 0)
        if controlled[i]:
            accel[i] = actions[i]
            continue
        if cav[i]:
            lead_gap = z[l] - z[i] - length if has_leader else math.inf
            partner_gap = z[a] - z[i] - length if has_partner and z[a] > z[i] else math.inf
            wanted = cav_following_accel(v[i], lead_gap, v[l], partner_gap, v[a], v_max, min_gap, p.cav_accel_hi, xp)
        else:
            slack = leader_slack(z[i], v[i], z[l], v[l], length, min_gap, headway, dt) if has_leader else math.inf
            z_o, v_o = (z[a], v[a]) if has_partner else (far, 0.0)
            w1, w2, w3, v_ref = drivers[0, i], drivers[1, i], drivers[2, i], drivers[3, i]
            w3 = w3 if has_partner else 0.0  # no partner: no conflict term
            wanted = driver.following_action(m, z[i], v[i], z_o, v_o, w1, w2, w3, v_ref, slack, weight, xp)
        if has_leader:
            brake = p.cav_accel_lo if cav[l] else p.hdv_accel_lo
            wanted = min(wanted, no_overlap_cap(z[i], v[i], z[l], v[l], brake, length, dt, xp))
        accel[i] = wanted
    for i in range(n):
        if alive[i] and cav[i]:
            z[i], v[i], u[i] = scenario.move_cav(z[i], v[i], accel[i], p, xp)
        elif alive[i]:
            z[i], v[i], u[i] = scenario.move_hdv(z[i], v[i], accel[i], p, xp)


@njit(**_JIT)
def keep_order(z, v, leader, length, touched):
    """:meth:`TrafficSim._keep_order`: each pass puts every vehicle closer than ``length`` to its
    leader back a length behind it at once (at most its leader's speed); ``touched`` marks them."""
    n = z.shape[0]
    close = np.zeros(n, np.bool_)
    new_z, new_v = np.empty(n), np.empty(n)
    while True:
        found = False
        for i in range(n):
            j = leader[i]
            close[i] = j != NONE and z[i] > z[j] - length
            if close[i]:
                found = True
                new_z[i], new_v[i] = z[j] - length, min(v[i], v[j])
        if not found:
            return
        for i in range(n):
            if close[i]:
                z[i], v[i] = new_z[i], new_v[i]
                touched[i] = True


@njit(**_JIT)
def close_pairs(z, road, alive, crossed, z_c, limit):
    """The pairs of a main-road and a ramp vehicle, not both past the conflict point, whose
    conflict distance is under ``limit`` (m), in the numpy step's order (main road slot, then
    ramp slot): their main-road slots, ramp slots and distances, (m,) each."""
    xp = numba_backend()
    n = z.shape[0]
    most = int((alive & (road == 0)).sum()) * int((alive & (road == 1)).sum())
    main, ramp, distance = np.empty(most, np.int64), np.empty(most, np.int64), np.empty(most)
    count = 0
    for i in range(n):
        if not (alive[i] and road[i] == 0):
            continue
        for j in range(n):
            if not (alive[j] and road[j] == 1) or (crossed[i] and crossed[j]):
                continue
            d = metrics.conflict_distance(z[i], z[j], z_c, xp)
            if d < limit:
                main[count], ramp[count], distance[count] = i, j, d
                count += 1
    return main[:count], ramp[:count], distance[:count]


@njit(**_JIT)
def squared_accelerations(u, alive):
    """The sum over the vehicles on the roads of ``u^2``, in numpy's order of ``np.sum``."""
    squares = np.empty(int(alive.sum()))
    k = 0
    for i in range(u.shape[0]):
        if alive[i]:
            squares[k] = u[i] * u[i]
            k += 1
    return numpy_sum(squares)


@njit(**_JIT)
def observation(z, v, u, road, cav, alive, slot, out):
    """The CAV in ``slot``'s observation into ``out`` ((1 + K, 6) float32, zeros where absent):
    :meth:`TrafficSim.observation`, the K nearest taken as a stable sort takes them."""
    out[:] = 0.0
    out[0, 0], out[0, 1], out[0, 2], out[0, 3], out[0, 4], out[0, 5] = 1.0, road[slot], z[slot], v[slot], u[slot], 1.0
    n = z.shape[0]
    distance = np.empty(n)
    for j in range(n):
        distance[j] = abs(z[j] - z[slot]) if alive[j] and j != slot else math.inf
    for row in range(1, out.shape[0]):
        best, nearest = math.inf, NONE
        for j in range(n):
            if distance[j] < best:
                best, nearest = distance[j], j
        if nearest == NONE:
            return
        distance[nearest] = math.inf
        j = nearest
        out[row, 0], out[row, 1], out[row, 2] = 1.0, road[j], z[j] - z[slot]
        out[row, 3], out[row, 4], out[row, 5] = v[j] - v[slot], u[j], cav[j]


# -- a vector env's episodes, all in one call ----------------------------------------------------
# What MergeRampTrafficEnv's step does to its sim (TrafficSim.step with the ego alone controlled),
# for every episode of a vector env: the functions above, the pair's step of MergeRamp-v0
# (scenario.advance_pair) and the traffic's statistics kept in arrays instead of sets. The
# arrivals, which draw from each episode's generator, are left to the env (``due``).
# Each episode's loops stop at its last occupied slot: vehicles take the first free one.

MAIN_ROAD, RAMP_ROAD = 0, 1  # as merge_env.traffic.vehicles
EGO = 0  # as merge_env.traffic.sim


@njit(**_JIT)
def occupied(alive):
    """One past the last slot on the roads (slots beyond it are empty)."""
    for j in range(alive.shape[0] - 1, -1, -1):
        if alive[j]:
            return j + 1
    return 0


@njit(**_JIT)
def rearmost(z, road, alive, r):
    """Position of the rearmost vehicle on road ``r``, m (``inf`` on an empty road)."""
    last = math.inf
    for j in range(z.shape[0]):
        if alive[j] and road[j] == r and z[j] < last:
            last = z[j]
    return last


@njit(parallel=True, **_JIT)
def vector_step(fleet, episode, pairs, delays, actions, q, figures, far, ego_next, out_state, distance, rear_end, due):
    """One step of every episode of a traffic vector env, the ego of episode ``i`` applying
    ``actions[i]`` (box-clipped, m/s^2); the episodes spread over numba's threads.

    ``fleet`` is the :func:`~merge_env.traffic.vehicles.vehicle_arrays` of the episodes (``alive,
    road, cav, z, v, u, driver, t_enter, z_enter, crossed, ident``); ``episode`` their running figures
    ``(stats (N, 9) of the ego against its partner, time (N,), steps (N,), next arrival times
    (N, 2), vehicles crossed (N,), energy (N,), closest conflict distance (N,))``; ``pairs`` the
    ``(seen, unsafe, collided)`` flags (N, C, C) by main-road and ramp slot, the rear-ended flags
    (N, C) and the counts (N, 3) of the three sets of pairs; ``delays`` the departures' delays
    (N, D) and their count (N,), all updated in place. ``q`` is :func:`packed`, ``figures``
    ``(r_safe, r_collision, the distance under which a pair is looked at, the CAVs' free speed)``.
    Written out: the ego's ``(z1', v1', u1_applied)`` of its pair's step (N, 3), the ego's and its
    partner's ``y_t`` at the step's end (N, 6), the pair's conflict distance (m), whether the ego
    touched its leader, and whether an arrival is due on each road (N, 2)."""
    for i in prange(actions.shape[0]):
        _step_episode(
            i, fleet, episode, pairs, delays, actions, q, figures, far, ego_next, out_state, distance, rear_end, due
        )


@njit(**_JIT)
def _step_episode(
    i, fleet, episode, pairs, delays, actions, q, figures, far, ego_next, out_state, distance, rear_end, due
):
    """:func:`vector_step` of episode ``i``."""
    alive, road, cav, z, v, u, drivers, t_enter, z_enter, crossed, _ = fleet
    stats, time, steps, next_arrival, crossings, energy, closest = episode
    seen, unsafe, collided, rear, counts = pairs
    late, departed = delays
    xp = numba_backend()
    p, _ = step_kernel.unpack(q)
    min_gap, length = q[26], q[27]
    r_safe, r_collision, limit, cav_free_speed = figures[0], figures[1], figures[2], figures[3]
    n = occupied(alive[i])
    al, rd, cv, zi, vi, ui, cr = alive[i, :n], road[i, :n], cav[i, :n], z[i, :n], v[i, :n], u[i, :n], crossed[i, :n]
    partner, leader = np.empty(n, np.int64), np.empty(n, np.int64)
    neighbours(zi, rd, al, p.conflict_point, partner, leader)
    a = partner[EGO]
    before = (
        (zi[EGO], vi[EGO], ui[EGO], zi[a], vi[a], ui[a]) if a != NONE else (zi[EGO], vi[EGO], ui[EGO], far, 0.0, 0.0)
    )
    controlled, wanted = np.zeros(n, np.bool_), np.zeros(n)
    controlled[EGO], wanted[EGO] = True, actions[i]
    drive(zi, vi, ui, cv, al, drivers[i, :, :n], controlled, wanted, partner, leader, q, far)
    hdv_next = (zi[a], vi[a], ui[a]) if a != NONE else (far, 0.0, 0.0)
    st = stats[i]
    old = EpisodeStats(st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7], st[8])
    nxt, new, distance[i] = scenario.advance_pair(before, old, actions[i], hdv_next, p, xp)
    zi[EGO], vi[EGO], ui[EGO] = nxt[0], nxt[1], nxt[2]
    ego_next[i, 0], ego_next[i, 1], ego_next[i, 2] = nxt[0], nxt[1], nxt[2]
    for k in range(9):
        st[k] = new[k]
    touched = np.zeros(n, np.bool_)
    keep_order(zi, vi, leader, length, touched)
    time[i] += p.dt
    steps[i] += 1
    # the traffic's statistics (TrafficSim._account)
    for j in range(n):
        if al[j] and not cr[j] and zi[j] >= p.conflict_point:
            cr[j] = True
            crossings[i] += 1
    energy[i] += squared_accelerations(ui, al) * p.dt
    mains, ramps, ds = close_pairs(zi, rd, al, cr, p.conflict_point, limit)
    for k in range(ds.shape[0]):
        m, r, d = mains[k], ramps[k], ds[k]
        closest[i] = min(closest[i], d)
        for flags, bound, count in ((seen, math.inf, 0), (unsafe, r_safe, 1), (collided, r_collision, 2)):
            if d < bound and not flags[i, m, r]:
                flags[i, m, r] = True
                counts[i, count] += 1
    for j in range(n):
        if touched[j] and not rear[i, j]:
            rear[i, j] = True
            counts[i, 2] += 1
    rear_end[i] = touched[EGO]
    # departures (TrafficSim._leave_and_arrive): not the ego, whose leaving ends its episode, nor its partner
    for j in range(n):
        if j != EGO and j != a and al[j] and zi[j] >= p.z_end:
            free = cav_free_speed if cv[j] else drivers[i, 3, j]
            late[i, departed[i]] = departure_delay(time[i], t_enter[i, j], z_enter[i, j], p.z_end, free)
            departed[i] += 1
            al[j] = False
    for r in range(2):  # a vehicle due where the rearmost one has left room for it (sim.admit)
        due[i, r] = next_arrival[i, r] <= time[i] and rearmost(zi, rd, al, r) >= length + min_gap
    out_state[i, 0], out_state[i, 1], out_state[i, 2] = zi[EGO], vi[EGO], ui[EGO]
    out_state[i, 3], out_state[i, 4], out_state[i, 5] = hdv_next if a == NONE else (zi[a], vi[a], ui[a])


def arrival_numbers(config) -> np.ndarray:
    """The numbers :func:`admit` takes, of a :class:`~merge_env.traffic.config.TrafficConfig`:
    the penetration, each road's entry speeds (low, high), the driver distribution's lows and
    highs of ``log10 w1, log10 w2, v_ref`` and its ``w3``, then the vehicle length, the least
    gap and the HDV's braking bound (:func:`~merge_env.traffic.arrivals.entry_speed`)."""
    c, f = config.scenario, config.follow
    d = c.driver_distribution
    numbers = (config.penetration, *c.init_v1, *c.init_v2, *d.lows, *d.highs, d.w3)
    return np.array([*numbers, f.vehicle_length, f.min_gap, c.hdv_accel[0]], float)


@njit(**_JIT)
def admit(fleet, count, pairs, due, draws, time, a):
    """The vehicles that arrive, at most one a road (``due`` (N, 2)), into each episode's first
    free slot, as :func:`merge_env.traffic.sim.admit` lets them in: :func:`entrant` of their
    ``draws`` (N, 2, 5), capped by :func:`entry_speed` behind the rearmost vehicle of their road;
    ``count`` (N,) numbers them; their pairs' flags are cleared. ``a`` is :func:`arrival_numbers`."""
    alive, road, cav, z, v, u, drivers, t_enter, z_enter, crossed, ident = fleet
    seen, unsafe, collided, rear = pairs
    for i in range(due.shape[0]):
        for r in range(2):
            if not due[i, r]:
                continue
            last, cap = NONE, math.inf
            for j in range(alive.shape[1]):
                if alive[i, j] and road[i, j] == r and (last == NONE or z[i, j] < z[i, last]):
                    last = j
            if last != NONE:
                cap = entry_speed(z[i, last], v[i, last], a[12], a[13], a[14])
            style = (draws[i, r, 2], draws[i, r, 3], draws[i, r, 4])
            speeds = (a[1 + 2 * r], a[2 + 2 * r])
            is_cav, speed, w1, w2, w3, v_ref = entrant(
                draws[i, r, 0], draws[i, r, 1], style, a[0], speeds, cap, a[5:8], a[8:11], a[11]
            )
            slot = NONE
            for j in range(alive.shape[1]):  # the first free slot (Vehicles.add)
                if not alive[i, j]:
                    slot = j
                    break
            if slot == NONE:
                continue
            alive[i, slot], road[i, slot], cav[i, slot] = True, r, is_cav
            z[i, slot], v[i, slot], u[i, slot] = 0.0, speed, 0.0
            drivers[i, 0, slot], drivers[i, 1, slot], drivers[i, 2, slot], drivers[i, 3, slot] = w1, w2, w3, v_ref
            t_enter[i, slot], z_enter[i, slot], crossed[i, slot] = time[i], 0.0, False
            ident[i, slot] = count[i]
            count[i] += 1
            for flags in (seen, unsafe, collided):
                flags[i, slot, :] = False
                flags[i, :, slot] = False
            rear[i, slot] = False


@njit(**_JIT)
def observations(z, v, u, road, cav, alive, out):
    """Every episode's ego observation into ``out`` (N, 1 + K, 6) float32 (:func:`observation`)."""
    for i in range(out.shape[0]):
        n = occupied(alive[i])
        observation(z[i, :n], v[i, :n], u[i, :n], road[i, :n], cav[i, :n], alive[i, :n], EGO, out[i])
