"""The traffic's step, shared by MergeRampTraffic-v0 (one controlled CAV) and the PettingZoo env
(every CAV controlled): vehicles, arrivals, the drivers, and each controlled CAV's MergeRamp-v0
statistics against its conflict partner.

A *controlled* CAV takes its acceleration from outside; every other vehicle drives itself (HDVs
by the IRL driver with a leader, other CAVs by IDM). Each controlled CAV's step with its conflict
partner is MergeRamp-v0's (:meth:`Scenario.advance`), so that with one vehicle a road the episode
is MergeRamp-v0's bit for bit.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from merge_env.backend import NUMPY, SCALAR
from merge_env.driver import following_action
from merge_env.env import checked_compiled
from merge_env.metrics import EpisodeStats, conflict_distance, episode_metrics
from merge_env.scenario import Scenario, StepOutcome, move_cav, move_hdv
from merge_env.traffic.arrivals import Arrivals, departure_delay, entrant, entry_speed
from merge_env.traffic.config import SECONDS_PER_HOUR, TrafficConfig
from merge_env.traffic.following import cav_following_accel, leader_slack, no_overlap_cap
from merge_env.traffic.neighbours import NONE, leaders, nearest, partners
from merge_env.traffic.vehicles import MAIN, RAMP, Vehicles, vehicle_arrays

EGO, FIRST_HDV = 0, 1  # slots
FEATURES = ("presence", "road", "z", "v", "u_prev", "cav")
"""Columns of an observation: the CAV's own row absolute, the others' ``z`` and ``v`` relative."""
FAR = -1e4  # m: where a CAV's pair statistics put a ramp partner when there is none
LOOKED_AT = 30.0  # m: pairs of the two roads this close to meeting count as conflict pairs
ENTRANT_DRAWS = 5  # uniforms an arriving vehicle takes from the episode's generator


class CavStep(NamedTuple):
    """What one step did to a controlled CAV."""

    outcome: StepOutcome  # MergeRamp-v0's step with its conflict partner
    rear_end: bool  # it ended the step touching its leader
    left: bool  # it passed the end of the road
    metrics: dict | None = None  # its MergeRamp-v0 metrics, once it has collided or left

    @property
    def collided(self) -> bool:
        return bool(self.outcome.collision) or self.rear_end


class TrafficSim:
    """The vehicles of one episode and their step (see the module's docstring).

    Args:
        config: the traffic's settings.
        control_all_cavs: every CAV is controlled (the PettingZoo env); else only the ego.
        compiled: find the neighbours, drive and keep the lanes' order with the numba kernels of
            :mod:`merge_env.traffic.kernel` (compiled, or loaded from numba's disk cache, on the
            first step); the numpy methods (``False``) are their reference, and both give the
            same episodes bit for bit.
    """

    def __init__(self, config: TrafficConfig, control_all_cavs: bool = False, compiled: bool = True):
        self.config = config
        self.scenario = Scenario(config.scenario)
        self.control_all_cavs = control_all_cavs
        self.compiled = checked_compiled(compiled)
        self._kernel = None  # merge_env.traffic.kernel and its packed numbers, on the first step
        self._arrivals = streams(config)
        self.vehicles: Vehicles | None = None

    def reset(self, rng: np.random.Generator, options: dict | None = None) -> None:
        """Start an episode: the ego and the first HDV as MergeRamp-v0 draws them with ``rng``."""
        self.rng = rng
        self.vehicles = Vehicles(self.config.max_vehicles)
        one = self.vehicles.as_rows()
        start = start_episodes(self.scenario, one, np.array([0]), [self._arrivals], [rng], options)[:, 0]
        self.vehicles.count = 2
        self.time, self.steps = 0.0, 0
        self.stats: dict[int, EpisodeStats] = {EGO: self.scenario.initial_stats(tuple(map(float, start)), SCALAR)}
        self.partner: dict[int, int | None] = {EGO: FIRST_HDV}
        self.traffic = TrafficStats()

    @property
    def controlled(self) -> list[int]:
        """The slots of the controlled CAVs on the roads."""
        return sorted(self.stats)

    def step(self, actions: dict[int, float]) -> tuple[dict[int, CavStep], list[int]]:
        """Move every vehicle one step, the controlled CAVs by ``actions`` (slot: box-clipped
        acceleration, m/s^2); each controlled CAV's :class:`CavStep`, and the CAVs that arrived
        and are now controlled."""
        veh = self.vehicles
        partner, leader = self._neighbours()
        before = {i: self.pair_state(i, _slot(partner[i])) for i in self.controlled}
        self._drive(partner, leader, actions)
        outcomes = {i: self._pair_step(i, before[i], _slot(partner[i]), actions[i]) for i in self.controlled}
        rear_end = self._keep_order(leader)
        self.time += self.config.scenario.dt
        self.steps += 1
        self._account(rear_end)
        left = veh.alive & (veh.z >= self.config.scenario.z_end)
        steps = {i: CavStep(outcomes[i], bool(rear_end[i]), bool(left[i])) for i in outcomes}
        for i, s in steps.items():
            if s.collided or s.left:
                steps[i] = s._replace(metrics=self.metrics(i))
                self._release(i)
        return steps, self._leave_and_arrive()

    def pair_state(self, slot: int, partner: int | None) -> tuple:
        """``y_t`` of the CAV in ``slot`` and its conflict partner (``None``: there is none), in
        Python floats: MergeRamp-v0's observation."""
        veh = self.vehicles
        hdv = (FAR, 0.0, 0.0) if partner is None else (veh.z[partner], veh.v[partner], veh.u[partner])
        return tuple(float(x) for x in (veh.z[slot], veh.v[slot], veh.u[slot], *hdv))

    def metrics(self, slot: int) -> dict:
        """The CAV in ``slot``'s MergeRamp-v0 metrics against its conflict partners."""
        c = self.config.scenario
        return episode_metrics(self.stats[slot], c.r_safe, c.r_collision, SCALAR)

    def observation(self, slot: int) -> np.ndarray:
        """The CAV in ``slot``'s observation: its row of :data:`FEATURES`, then its ``k_nearest``
        nearest vehicles' (``z``, ``v`` relative to it; absent ones zeros), flattened."""
        veh, k = self.vehicles, self.config.k_nearest
        obs = np.zeros((1 + k, len(FEATURES)), np.float32)
        if self.compiled:
            kernel, _ = self._compiled()
            kernel.observation(veh.z, veh.v, veh.u, veh.road, veh.cav, veh.alive, slot, obs)
            return obs.reshape(-1)
        obs[0] = (1.0, veh.road[slot], veh.z[slot], veh.v[slot], veh.u[slot], 1.0)
        near = nearest(veh.z, veh.alive, slot, k)
        rows = near[near != NONE]
        relative = (veh.road[rows], veh.z[rows] - veh.z[slot], veh.v[rows] - veh.v[slot], veh.u[rows], veh.cav[rows])
        obs[1 : 1 + len(rows)] = np.stack([np.ones(len(rows)), *relative], axis=1)
        return obs.reshape(-1)

    def traffic_metrics(self) -> dict[str, float]:
        """``throughput`` (vehicles an hour past the conflict point), ``mean_delay`` (s, over the
        vehicles that left: their time beyond driving their way at their desired speed),
        ``energy`` (the mean over vehicles of the sum of ``u^2 dt``), ``conflict_pairs`` (pairs
        of vehicles of the two roads, not both past the conflict point, that came within
        :data:`LOOKED_AT` of meeting there), ``unsafe_pairs`` and ``collision_pairs`` (those
        within ``r_safe`` and ``r_collision`` of it, and collisions on a lane), and
        ``min_conflict_distance`` over the conflict pairs, m."""
        t = self.traffic
        counts = (len(t.pairs), len(t.unsafe), len(t.collisions))
        return traffic_figures(
            self.config, self.time, t.crossed, t.delays, t.energy, self.vehicles.count, counts, t.closest
        )

    # -- one step ------------------------------------------------------------------------------
    def _neighbours(self) -> tuple[np.ndarray, np.ndarray]:
        """Each vehicle's conflict partner and leader (slots, or ``NONE``), (n,) each."""
        veh, z_c = self.vehicles, self.config.scenario.conflict_point
        if self.compiled:
            kernel, _ = self._compiled()
            partner, leader = np.empty(veh.capacity, np.int64), np.empty(veh.capacity, np.int64)
            kernel.neighbours(veh.z, veh.road, veh.alive, z_c, partner, leader)
            return partner, leader
        partner = partners(veh.z, veh.road, veh.alive, z_c)
        return partner, leaders(veh.z, veh.road, veh.alive, partner, z_c)

    def _drive(self, partner: np.ndarray, leader: np.ndarray, actions: dict[int, float]) -> None:
        """Move every vehicle one step: the controlled CAVs by ``actions``, the others as
        :meth:`_accelerations` asks."""
        veh = self.vehicles
        if self.compiled:
            kernel, numbers = self._compiled()
            controlled, u = np.zeros(veh.capacity, bool), np.zeros(veh.capacity)
            for i, a in actions.items():
                controlled[i], u[i] = True, a
            vehicles = (veh.z, veh.v, veh.u, veh.cav, veh.alive, veh.driver)
            kernel.drive(*vehicles, controlled, u, partner, leader, numbers, FAR)
            return
        accel = self._accelerations(partner, leader)
        for i, a in actions.items():
            accel[i] = a
        self._move(accel)

    def _compiled(self):
        """:mod:`merge_env.traffic.kernel` and its packed numbers (imported on first use: numba)."""
        if self._kernel is None:
            from merge_env import step_kernel
            from merge_env.traffic import kernel

            step = step_kernel.packed(self.scenario.params, self.scenario.hdv)
            self._kernel = kernel, kernel.packed(step, self.config.follow, self.config.scenario.cav_speed[1])
        return self._kernel

    def _accelerations(self, partner: np.ndarray, leader: np.ndarray) -> np.ndarray:
        """The accelerations the vehicles that drive themselves ask for (m/s^2, before their
        bounds): the IRL driver with a leader for HDVs, IDM for uncontrolled CAVs, each capped
        to keep clear of where its leader could end the step."""
        veh, f, c = self.vehicles, self.config.follow, self.config.scenario
        has_partner, has_leader = partner != NONE, leader != NONE
        p, lead = np.where(has_partner, partner, EGO), np.where(has_leader, leader, EGO)
        w1, w2, w3, v_ref = veh.driver
        slack = leader_slack(veh.z, veh.v, veh.z[lead], veh.v[lead], f.vehicle_length, f.min_gap, f.time_headway, c.dt)
        slack = np.where(has_leader, slack, np.inf)
        accel = np.zeros(veh.capacity)
        hdv = veh.alive & ~veh.cav
        if hdv.any():
            z_o, v_o = np.where(has_partner, veh.z[p], FAR)[hdv], np.where(has_partner, veh.v[p], 0.0)[hdv]
            w3_used = np.where(has_partner, w3, 0.0)[hdv]  # no partner: no conflict term
            args = (veh.z[hdv], veh.v[hdv], z_o, v_o, w1[hdv], w2[hdv], w3_used, v_ref[hdv], slack[hdv], f.weight)
            accel[hdv] = following_action(self.scenario.hdv, *args)
        cav = veh.alive & veh.cav
        cav[self.controlled] = False
        if cav.any():
            lead_gap = np.where(has_leader, veh.z[lead] - veh.z - f.vehicle_length, np.inf)
            virtual = has_partner & (veh.z[p] > veh.z)  # the partner, ahead, mapped onto the CAV's road
            partner_gap = np.where(virtual, veh.z[p] - veh.z - f.vehicle_length, np.inf)
            gaps = (lead_gap[cav], veh.v[lead][cav], partner_gap[cav], veh.v[p][cav])
            accel[cav] = cav_following_accel(veh.v[cav], *gaps, c.cav_speed[1], f.min_gap, c.cav_accel[1])
        brake = np.where(veh.cav[lead], c.cav_accel[0], c.hdv_accel[0])
        cap = no_overlap_cap(veh.z, veh.v, veh.z[lead], veh.v[lead], brake, f.vehicle_length, c.dt)
        return np.minimum(accel, np.where(has_leader, cap, np.inf))

    def _move(self, accel: np.ndarray) -> None:
        veh, p = self.vehicles, self.scenario.params
        for rows, move in ((veh.alive & veh.cav, move_cav), (veh.alive & ~veh.cav, move_hdv)):
            if rows.any():
                veh.z[rows], veh.v[rows], veh.u[rows] = move(veh.z[rows], veh.v[rows], accel[rows], p, NUMPY)

    def _pair_step(self, slot: int, before: tuple, partner: int | None, u: float) -> StepOutcome:
        """MergeRamp-v0's step of a controlled CAV with its conflict partner (the CAV's move, its
        statistics and reward), in Python floats."""
        veh = self.vehicles
        hdv_next = (FAR, 0.0, 0.0) if partner is None else (veh.z[partner], veh.v[partner], veh.u[partner])
        out = self.scenario.advance(before, self.stats[slot], u, tuple(float(x) for x in hdv_next), SCALAR)
        veh.z[slot], veh.v[slot], veh.u[slot] = out.state[0], out.state[1], out.state[2]
        self.stats[slot], self.partner[slot] = out.stats, partner
        return out

    def _keep_order(self, leader: np.ndarray) -> np.ndarray:
        """Put back a length behind its leader any vehicle that ended the step closer (a collision
        on the lane: it takes its leader's speed); which did, (n,). Each pass puts every such
        vehicle back at once; a vehicle put back can only move back, so the passes end, at the
        positions a front-to-back sweep would give, within as many passes as the longest chain."""
        veh, length = self.vehicles, self.config.follow.vehicle_length
        if self.compiled:
            kernel, _ = self._compiled()
            touched = np.zeros(veh.capacity, bool)
            kernel.keep_order(veh.z, veh.v, leader, length, touched)
            return touched
        led = leader != NONE
        j = np.where(led, leader, 0)
        touched = np.zeros(veh.capacity, bool)
        while True:
            close = led & (veh.z > veh.z[j] - length)
            if not close.any():
                return touched
            veh.z[close], veh.v[close] = veh.z[j][close] - length, np.minimum(veh.v[close], veh.v[j][close])
            touched |= close

    def _account(self, rear_end: np.ndarray) -> None:
        """The traffic's statistics of the step that has just moved the vehicles."""
        veh, c, t = self.vehicles, self.config.scenario, self.traffic
        alive = veh.alive
        newly = alive & ~veh.crossed & (veh.z >= c.conflict_point)
        veh.crossed |= newly
        t.crossed += int(newly.sum())
        limit = max(c.r_safe, LOOKED_AT)
        if self.compiled:
            kernel, _ = self._compiled()
            t.energy += kernel.squared_accelerations(veh.u, alive) * c.dt
            close = zip(*kernel.close_pairs(veh.z, veh.road, alive, veh.crossed, c.conflict_point, limit))
        else:
            t.energy += float(np.sum(veh.u[alive] ** 2)) * c.dt
            main, ramp = np.flatnonzero(alive & (veh.road == MAIN)), np.flatnonzero(alive & (veh.road == RAMP))
            d = conflict_distance(veh.z[main][:, None], veh.z[ramp][None, :], c.conflict_point)
            merging = ~(veh.crossed[main][:, None] & veh.crossed[ramp][None, :])  # else one lane: rear-ends
            close = ((main[a], ramp[b], d[a, b]) for a, b in zip(*np.nonzero(merging & (d < limit))))
        for i, j, distance in close:
            pair = (int(veh.ident[i]), int(veh.ident[j]))
            t.pairs.add(pair)
            t.closest = min(t.closest, float(distance))
            if distance < c.r_safe:
                t.unsafe.add(pair)
            if distance < c.r_collision:
                t.collisions.add(pair)
        for i in np.flatnonzero(rear_end):
            t.collisions.add((int(veh.ident[i]), -1))

    def _release(self, slot: int) -> None:
        """A controlled CAV that collided or left is no longer controlled (it drives on by IDM,
        or leaves); with one controlled CAV, the ego, it stays: its episode is over."""
        if self.control_all_cavs:
            del self.stats[slot], self.partner[slot]

    def _leave_and_arrive(self) -> list[int]:
        """Vehicles past the end of the road leave (but the controlled CAVs, whose leaving the
        step has reported, and their partners, whose distance their statistics still weigh); new
        ones arrive. The slots of arriving CAVs that are controlled."""
        veh, c, t = self.vehicles, self.config.scenario, self.traffic
        gone = veh.alive & (veh.z >= c.z_end)
        gone[self.controlled] = False
        gone[[p for p in self.partner.values() if p is not None]] = False
        for i in np.flatnonzero(gone):
            free_speed = c.reward_v_max if veh.cav[i] else veh.driver[3, i]
            t.delays.append(departure_delay(self.time, veh.t_enter[i], veh.z_enter[i], c.z_end, free_speed))
        veh.alive &= ~gone
        new = []
        for slot in admit(self.config, veh, self._arrivals, self.rng, self.time):
            if slot is not None and veh.cav[slot] and self.control_all_cavs:
                self._control(slot)
                new.append(slot)
        return new

    def _control(self, slot: int) -> None:
        """Start the statistics of an arriving controlled CAV against its partner."""
        veh = self.vehicles
        partner = _slot(partners(veh.z, veh.road, veh.alive, self.config.scenario.conflict_point)[slot])
        z1, v1, _, z2, v2, _ = self.pair_state(slot, partner)
        self.stats[slot] = self.scenario.initial_stats((z1, v1, z2, v2), SCALAR)
        self.partner[slot] = partner


def streams(config: TrafficConfig) -> list[Arrivals]:
    """The arrivals of the main road and the ramp, in the order of :data:`MAIN` and :data:`RAMP`."""
    return [Arrivals(q, config.min_headway) for q in (config.q_main, config.q_ramp)]


def start_episodes(
    scenario: Scenario,
    fleet: dict[str, np.ndarray],
    rows: np.ndarray,
    arrivals: list[list[Arrivals]],
    rngs: list[np.random.Generator],
    options: dict | None,
) -> np.ndarray:
    """Start the episodes of ``rows`` (indices) of the vehicle arrays ``fleet`` (rows of
    :func:`~merge_env.traffic.vehicles.vehicle_arrays`): empty them, put in each the ego (slot
    :data:`EGO`) and the first HDV (:data:`FIRST_HDV`) as MergeRamp-v0 draws them with the
    row's generator in ``rngs`` (``options``: its reset options, for every row) and start the
    row's ``arrivals``. Their ``(z1, v1, z2, v2)``, (4, m); each row now holds two vehicles."""
    state, driver = scenario.initial_conditions(scenario.draw(rngs), options)
    z1, v1, z2, v2 = state
    for name, empty in vehicle_arrays((), fleet["alive"].shape[1]).items():
        fleet[name][rows] = empty
    for slot, (road, cav, z, v) in ((EGO, (MAIN, True, z1, v1)), (FIRST_HDV, (RAMP, False, z2, v2))):
        fleet["alive"][rows, slot], fleet["road"][rows, slot], fleet["cav"][rows, slot] = True, road, cav
        fleet["z"][rows, slot], fleet["v"][rows, slot], fleet["z_enter"][rows, slot] = z, v, z
        fleet["ident"][rows, slot] = slot
    fleet["driver"][rows, :, FIRST_HDV] = driver.T
    for streams_of_row, rng in zip(arrivals, rngs):
        for stream in streams_of_row:
            stream.start(rng)
    return state


def admit(
    config: TrafficConfig, vehicles: Vehicles, arrivals: list[Arrivals], rng: np.random.Generator, time: float
) -> list[int | None]:
    """Let in, at the start of each road, the vehicles its stream has due by ``time`` (s) while the
    rearmost vehicle there has left room for one; their slots (``None``: every slot was taken)."""
    f, new = config.follow, []
    for road, stream in enumerate(arrivals):
        while stream.due(time) and vehicles.last_on(road) >= f.vehicle_length + f.min_gap:
            new.append(_enter(config, vehicles, road, rng, time))
            stream.arrived(rng)
    return new


def _enter(config: TrafficConfig, vehicles: Vehicles, road: int, rng: np.random.Generator, time: float) -> int | None:
    """A vehicle enters ``road`` at its start (:func:`~merge_env.traffic.arrivals.entrant` of its
    :data:`ENTRANT_DRAWS` draws: first the CAV's, then the speed's, then the driver's three)."""
    c = config.scenario
    u = rng.random(ENTRANT_DRAWS)
    u_cav, u_speed, u_style = u[0], u[1], u[2:]
    last = vehicles.rearmost(road)
    cap = math.inf if last is None else entry_speed(vehicles.z[last], vehicles.v[last], *_entry_gaps(config))
    d = c.driver_distribution
    speeds = (c.init_v1, c.init_v2)[road]
    cav, speed, *driver = entrant(u_cav, u_speed, u_style, config.penetration, speeds, cap, d.lows, d.highs, d.w3)
    return vehicles.add(road, bool(cav), 0.0, speed, np.array(driver), time)


def _entry_gaps(config: TrafficConfig) -> tuple[float, float, float]:
    """The ``length``, ``min_gap`` and ``hdv_brake`` of :func:`~merge_env.traffic.arrivals.entry_speed`."""
    return config.follow.vehicle_length, config.follow.min_gap, config.scenario.hdv_accel[0]


def traffic_figures(
    config: TrafficConfig, time: float, crossed: int, delays, energy: float, vehicles: int, pairs: tuple, closest: float
) -> dict[str, float]:
    """:meth:`TrafficSim.traffic_metrics` of an episode at ``time`` (s) in which ``crossed``
    vehicles passed the conflict point, those that left were ``delays`` late (s), the squared
    accelerations summed to ``energy`` over ``vehicles`` vehicles, ``pairs`` counts the conflict,
    unsafe and collision pairs and ``closest`` is the least conflict distance (m)."""
    hours = max(time, config.scenario.dt) / SECONDS_PER_HOUR
    return {
        "throughput": crossed / hours,
        "mean_delay": float(np.mean(delays)) if len(delays) else math.nan,
        "energy": energy / max(vehicles, 1),
        "conflict_pairs": pairs[0],
        "unsafe_pairs": pairs[1],
        "collision_pairs": pairs[2],
        "min_conflict_distance": closest,
    }


class TrafficStats:
    """Running figures of the traffic over an episode."""

    def __init__(self):
        self.crossed = 0
        self.energy = 0.0
        self.delays: list[float] = []
        self.pairs: set = set()
        self.unsafe: set = set()
        self.collisions: set = set()
        self.closest = math.inf


def _slot(index) -> int | None:
    return None if index == NONE else int(index)
