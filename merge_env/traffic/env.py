"""MergeRampTraffic-v0: MergeRamp-v0's roads with streams of vehicles on both, one ego CAV.

The ego CAV starts on the main road with the first ramp HDV as MergeRamp-v0 draws them (the same
seven uniforms of the same seed); more vehicles then arrive at the start of each road
(:mod:`merge_env.traffic.arrivals`), HDVs driven by IRL drivers drawn from the scenario's
distribution, each following its leader and weighing its conflict partner
(:mod:`merge_env.traffic.neighbours`; the driver with a leader: docs/specification.md,
"Traffic"), and leave past the end of the main road's zone. The episode ends when the ego CAV
leaves or collides, or after the scenario's ``max_episode_steps``. With no arrivals (``q_main =
q_ramp = 0``) it is MergeRamp-v0's episode, bit for bit.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from merge_env.backend import NUMPY, SCALAR
from merge_env.driver import following_action
from merge_env.env import action_space, checked_seed, scalar_action
from merge_env.human.idm import idm_accel
from merge_env.metrics import conflict_distance, episode_metrics
from merge_env.reward import total_reward
from merge_env.scenario import Scenario, move_cav, move_hdv
from merge_env.traffic.arrivals import Arrivals
from merge_env.traffic.config import SECONDS_PER_HOUR, TrafficConfig, make_traffic_config
from merge_env.traffic.neighbours import NONE, leaders, nearest, partners
from merge_env.traffic.vehicles import MAIN, RAMP, Vehicles

EGO, FIRST_HDV = 0, 1  # slots
FEATURES = ("presence", "road", "z", "v", "u_prev", "cav")
"""Columns of the observation: the ego's row absolute, the others' ``z`` and ``v`` relative to it."""
FAR = -1e4  # m: where the ego's pair statistics put a ramp partner when the ramp is empty
OBS_BOUND = 1e5  # beyond any position, speed or acceleration an episode reaches


class MergeRampTrafficEnv(gym.Env):
    """Streams of vehicles on both roads of the merge, the ego CAV on the main road controlled.

    Observation: ``(1 + k_nearest) * 6`` float32, rows of :data:`FEATURES` one after another
    (``obs.reshape(1 + k_nearest, 6)``): the ego's row, then its
    ``k_nearest`` nearest vehicles (by distance along the roads, which both measure to the
    conflict point), nearest first, with ``z`` and ``v`` relative to the ego; absent ones all 0.
    Action: the ego's acceleration, m/s^2 (MergeRamp-v0's). Reward: MergeRamp-v0's, its
    conflict terms against the ego's conflict partner (and the collision penalty on a collision
    with its leader too). The last step's ``info`` holds the ego's MergeRamp-v0 metrics against
    its partners, and under ``"traffic"`` the traffic's (:meth:`traffic_metrics`).

    Args:
        render_mode: ``None`` or ``"rgb_array"``.
        config: a :class:`~merge_env.traffic.config.TrafficConfig` or a dict of its fields.
        **overrides: fields of the config, applied on top of ``config``.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 5}

    def __init__(self, render_mode: str | None = None, config: TrafficConfig | dict | None = None, **overrides: Any):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = make_traffic_config(config, **overrides)
        self.render_mode = render_mode
        self.scenario = Scenario(self.config.scenario)
        c = self.config.scenario
        self.action_space = action_space(c)
        size = (1 + self.config.k_nearest) * len(FEATURES)
        self.observation_space = spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(size,), dtype=np.float32)
        self._arrivals = [Arrivals(q, self.config.min_headway) for q in (self.config.q_main, self.config.q_ramp)]
        self._speeds = (c.init_v1, c.init_v2)
        self._vehicles: Vehicles | None = None
        self._done = False
        self._renderer = None

    # -- the Gymnasium API -----------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options`` are MergeRamp-v0's (``"state"`` of the ego and the first
        HDV, ``"driver"`` of that HDV)."""
        super().reset(seed=checked_seed(seed))
        state, driver = self.scenario.initial_conditions(self.scenario.draw([self.np_random]), options)
        z1, v1, z2, v2 = (float(x) for x in state[:, 0])
        self._vehicles = Vehicles(self.config.max_vehicles)
        self._vehicles.add(MAIN, True, z1, v1, np.zeros(4), 0.0)
        self._vehicles.add(RAMP, False, z2, v2, driver[:, 0], 0.0)
        for arrivals in self._arrivals:
            arrivals.start(self.np_random)
        self._time, self._steps = 0.0, 0
        self._stats = self.scenario.initial_stats((z1, v1, z2, v2), SCALAR)
        self._partner = FIRST_HDV
        self._traffic = _TrafficStats()
        self._done = False
        return self._observation(), {"state": np.array(self._pair_state(FIRST_HDV)), "vehicles": 2}

    def step(self, action):
        """Apply the ego's acceleration for one step of ``dt`` seconds; every other vehicle moves."""
        if self._vehicles is None or self._done:
            raise RuntimeError("call reset() before step(): the episode has not started or has ended")
        c = self.config.scenario
        u = scalar_action(action)
        u_box = min(max(u, c.cav_accel[0]), c.cav_accel[1])
        veh = self._vehicles
        partner, leader = self._neighbours()
        ego_partner = int(partner[EGO]) if partner[EGO] != NONE else None
        before = self._pair_state(ego_partner)
        accel = self._accelerations(u_box, partner, leader)
        z_old = veh.z.copy()
        self._move(accel)
        out = self._ego_outcome(before, ego_partner, u_box)
        rear_end = self._keep_order(leader)
        self._stats = out.stats
        self._time += c.dt
        self._steps += 1
        self._account(z_old, partner, rear_end)
        self._leave_and_arrive()
        terms = dict(out.reward_terms)
        ego_collided = bool(out.collision) or bool(rear_end[EGO])
        if rear_end[EGO] and not out.collision:
            terms["collision"] = -c.reward.collision_penalty
        terminated = ego_collided or bool(out.reached_end)
        truncated = not terminated and self._steps >= c.max_episode_steps
        self._done = terminated or truncated
        info = {
            "state": np.array(self._pair_state(self._partner)),
            "reward_terms": terms,
            "action_clipped": u_box != u,
            "vehicles": int(veh.alive.sum()),
        }
        if self._done:
            info.update(self.episode_metrics())
            info["collision"] = info["collision"] or ego_collided
            info["traffic"] = self.traffic_metrics()
        return self._observation(), float(total_reward(terms)), terminated, truncated, info

    def episode_metrics(self) -> dict[str, Any]:
        """The ego's MergeRamp-v0 metrics against its conflict partners so far."""
        c = self.config.scenario
        return episode_metrics(self._stats, c.r_safe, c.r_collision, SCALAR)

    def traffic_metrics(self) -> dict[str, float]:
        """The traffic's figures so far: ``throughput`` (vehicles an hour past the conflict point),
        ``mean_delay`` (s, over the vehicles that left: their time beyond driving their way at
        their desired speed), ``energy`` (the mean over vehicles of the sum of ``u^2 dt``),
        ``conflict_pairs``, ``unsafe_pairs`` and ``collision_pairs`` (pairs of vehicles of the two
        roads that were each other's partners; those within ``r_safe``, ``r_collision``, or
        touching on one lane), and ``min_conflict_distance`` over them, m."""
        t = self._traffic
        hours = max(self._time, self.config.scenario.dt) / SECONDS_PER_HOUR
        return {
            "throughput": t.crossed / hours,
            "mean_delay": float(np.mean(t.delays)) if t.delays else math.nan,
            "energy": t.energy / max(self._vehicles.count, 1),
            "conflict_pairs": len(t.pairs),
            "unsafe_pairs": len(t.unsafe),
            "collision_pairs": len(t.collisions),
            "min_conflict_distance": t.closest,
        }

    def render(self):
        """A top-down ``(H, W, 3)`` uint8 frame of the roads and every vehicle."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if self._vehicles is None:
            raise RuntimeError("call reset() before render()")
        from merge_env.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.config.scenario)
        veh = self._vehicles
        alive = veh.alive
        ego = 0 if alive[EGO] else None
        return self._renderer.draw_traffic(veh.z[alive], veh.road[alive] == RAMP, veh.cav[alive], ego, self._time)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- one step ------------------------------------------------------------------------------
    def _neighbours(self) -> tuple[np.ndarray, np.ndarray]:
        veh, z_c = self._vehicles, self.config.scenario.conflict_point
        partner = partners(veh.z, veh.road, veh.alive, z_c)
        return partner, leaders(veh.z, veh.road, veh.alive, partner, z_c)

    def _accelerations(self, u_ego: float, partner: np.ndarray, leader: np.ndarray) -> np.ndarray:
        """Every vehicle's acceleration for this step (m/s^2, before its bounds): the ego's
        action, the IRL driver's for the HDVs, IDM car-following for the other CAVs."""
        veh, f, c = self._vehicles, self.config.follow, self.config.scenario
        has_partner, has_leader = partner != NONE, leader != NONE
        p, lead = np.where(has_partner, partner, EGO), np.where(has_leader, leader, EGO)
        z_o = np.where(has_partner, veh.z[p], FAR)
        v_o = np.where(has_partner, veh.v[p], 0.0)
        w1, w2, w3, v_ref = veh.driver
        slack = np.where(
            has_leader,
            veh.z[lead]
            + c.dt * veh.v[lead]
            - f.vehicle_length
            - (f.min_gap + f.time_headway * veh.v)
            - (veh.z + c.dt * veh.v),
            np.inf,
        )
        hdv = ~veh.cav & veh.alive
        accel = np.zeros(veh.capacity)
        if hdv.any():
            w3_used = np.where(has_partner, w3, 0.0)[hdv]
            accel[hdv] = following_action(
                self.scenario.hdv, veh.z[hdv], veh.v[hdv], z_o[hdv], v_o[hdv],
                w1[hdv], w2[hdv], w3_used, v_ref[hdv], slack[hdv], f.weight,
            )  # fmt: skip
        others = veh.cav & veh.alive
        others[EGO] = False
        if others.any():
            accel[others] = self._cav_idm(others, has_leader, lead, has_partner, p)
        accel = np.minimum(accel, self._no_overlap_cap(has_leader, lead))
        accel[EGO] = u_ego  # the agent's: only the order of the lane is kept for it (_keep_order)
        return accel

    def _cav_idm(self, rows, has_leader, lead, has_partner, p) -> np.ndarray:
        """IDM car-following for the CAVs other than the ego: the leader, and the conflict partner
        mapped onto the CAV's road when it is ahead (the ``idm`` CAV's rule)."""
        veh, f, c = self._vehicles, self.config.follow, self.config.scenario
        z, v = veh.z[rows], veh.v[rows]
        lead_gap = np.where(has_leader[rows], veh.z[lead[rows]] - z - f.vehicle_length, np.inf)
        virtual = has_partner[rows] & (veh.z[p[rows]] > z)
        partner_gap = np.where(virtual, veh.z[p[rows]] - z - f.vehicle_length, np.inf)
        use_partner = partner_gap < lead_gap
        gap = np.where(use_partner, partner_gap, lead_gap)
        v_lead = np.where(use_partner, veh.v[p[rows]], veh.v[lead[rows]])
        dv = np.where(np.isfinite(gap), v - v_lead, 0.0)
        return idm_accel(v, gap, dv, c.cav_speed[1], 1.5, f.min_gap, c.cav_accel[1], 2.0)

    def _no_overlap_cap(self, has_leader: np.ndarray, lead: np.ndarray) -> np.ndarray:
        """The most a vehicle may accelerate and still end the step a length behind where its
        leader ends braking as hard as it can (m/s^2, ``inf`` without a leader)."""
        veh, c, length = self._vehicles, self.config.scenario, self.config.follow.vehicle_length
        z, v, dt = veh.z[lead], veh.v[lead], c.dt
        brake = np.where(veh.cav[lead], c.cav_accel[0], c.hdv_accel[0])
        stops = v + brake * dt < 0.0
        lead_z = np.where(stops, z + v * v / (-2.0 * brake), z + v * dt + 0.5 * brake * dt * dt)
        room = lead_z - length - veh.z - dt * veh.v
        return np.where(has_leader, room / (0.5 * dt * dt), np.inf)

    def _move(self, accel: np.ndarray) -> None:
        veh, p = self._vehicles, self.scenario.params
        cav, hdv = veh.alive & veh.cav, veh.alive & ~veh.cav
        for rows, move in ((cav, move_cav), (hdv, move_hdv)):
            if rows.any():
                veh.z[rows], veh.v[rows], veh.u[rows] = move(veh.z[rows], veh.v[rows], accel[rows], p, NUMPY)

    def _keep_order(self, leader: np.ndarray) -> np.ndarray:
        """Put back a length behind its leader any vehicle that ended the step closer (a
        collision on the lane: it takes its leader's speed), front to back; which did, (n,)."""
        veh, length = self._vehicles, self.config.follow.vehicle_length
        touched = np.zeros(veh.capacity, bool)
        led = np.flatnonzero(leader != NONE)
        for i in led[np.argsort(-veh.z[leader[led]], kind="stable")]:
            j = leader[i]
            if veh.z[i] > veh.z[j] - length:
                veh.z[i], veh.v[i] = veh.z[j] - length, min(veh.v[i], veh.v[j])
                touched[i] = True
        return touched

    def _ego_outcome(self, before: tuple, partner: int | None, u_ego: float):
        """MergeRamp-v0's step of the ego and its conflict partner (statistics, reward, ends)."""
        veh = self._vehicles
        hdv_next = (veh.z[partner], veh.v[partner], veh.u[partner]) if partner is not None else (FAR, 0.0, 0.0)
        out = self.scenario.advance(before, self._stats, u_ego, tuple(float(x) for x in hdv_next), SCALAR)
        veh.z[EGO], veh.v[EGO], veh.u[EGO] = out.state[0], out.state[1], out.state[2]
        self._partner = partner
        return out

    def _pair_state(self, partner: int | None) -> tuple:
        """``y_t`` of the ego and its conflict partner ``partner`` (a slot, or ``None``: the ramp
        is empty), MergeRamp-v0's observation in Python floats."""
        veh = self._vehicles
        hdv = (FAR, 0.0, 0.0) if partner is None else (veh.z[partner], veh.v[partner], veh.u[partner])
        return tuple(float(x) for x in (veh.z[EGO], veh.v[EGO], veh.u[EGO], *hdv))

    def _account(self, z_old: np.ndarray, partner: np.ndarray, rear_end: np.ndarray) -> None:
        """The traffic's statistics of the step that has just moved the vehicles."""
        veh, c, t = self._vehicles, self.config.scenario, self._traffic
        alive = veh.alive
        newly = alive & ~veh.crossed & (veh.z >= c.conflict_point)
        veh.crossed |= newly
        t.crossed += int(newly.sum())
        t.energy += float(np.sum(veh.u[alive] ** 2)) * c.dt
        for i in np.flatnonzero(alive & (partner != NONE) & (veh.road == MAIN)):
            j = partner[i]
            pair = (int(veh.ident[i]), int(veh.ident[j]))
            d = float(conflict_distance(veh.z[i], veh.z[j], c.conflict_point))
            t.pairs.add(pair)
            t.closest = min(t.closest, d)
            if d < c.r_safe:
                t.unsafe.add(pair)
            if d < c.r_collision:
                t.collisions.add(pair)
        for i in np.flatnonzero(rear_end):
            t.collisions.add((int(veh.ident[i]), -1))

    def _leave_and_arrive(self) -> None:
        veh, c, t = self._vehicles, self.config.scenario, self._traffic
        gone = veh.alive & (veh.z >= c.z_end)
        gone[EGO] = False  # the ego's leaving ends the episode
        if self._partner is not None:  # the ego's metrics still weigh it (as MergeRamp-v0 does)
            gone[self._partner] = False
        for i in np.flatnonzero(gone):
            free_speed = c.reward_v_max if veh.cav[i] else veh.driver[3, i]
            t.delays.append(self._time - veh.t_enter[i] - (c.z_end - veh.z_enter[i]) / max(free_speed, 1e-6))
        veh.alive &= ~gone
        f = self.config.follow
        for road, arrivals in enumerate(self._arrivals):
            while arrivals.due(self._time) and veh.last_on(road) >= f.vehicle_length + f.min_gap:
                self._arrive(road)
                arrivals.arrived(self.np_random)

    def _arrive(self, road: int) -> None:
        """A vehicle enters ``road`` at its start: a CAV with the penetration's probability, its
        speed drawn from the road's initial range, an HDV's driver from the distribution."""
        rng, c = self.np_random, self.config.scenario
        cav = bool(rng.random() < self.config.penetration)
        speed = min(float(rng.uniform(*self._speeds[road])), self._entry_speed(road))
        d = c.driver_distribution
        draws = rng.uniform(d.lows, d.highs)
        driver = np.zeros(4) if cav else np.array([10.0 ** draws[0], 10.0 ** draws[1], d.w3, draws[2]])
        self._vehicles.add(road, cav, 0.0, speed, driver, self._time)

    def _entry_speed(self, road: int) -> float:
        """The fastest an arrival may enter ``road`` and still stop its desired gap short of the
        vehicle ahead, braking at half the HDV's bound (m/s)."""
        veh, f, c = self._vehicles, self.config.follow, self.config.scenario
        on = veh.alive & (veh.road == road)
        if not on.any():
            return math.inf
        last = np.flatnonzero(on)[np.argmin(veh.z[on])]
        room = max(veh.z[last] - f.vehicle_length - f.min_gap, 0.0)
        return math.sqrt(veh.v[last] ** 2 - c.hdv_accel[0] * room)

    # -- the observation -------------------------------------------------------------------------
    def _observation(self) -> np.ndarray:
        veh, k = self._vehicles, self.config.k_nearest
        obs = np.zeros((1 + k, len(FEATURES)), np.float32)
        obs[0] = (1.0, MAIN, veh.z[EGO], veh.v[EGO], veh.u[EGO], 1.0)
        near = nearest(veh.z, veh.alive, EGO, k)
        shown = near != NONE
        rows = near[shown]
        obs[1:][shown] = np.stack(
            [
                np.ones(len(rows)),
                veh.road[rows],
                veh.z[rows] - veh.z[EGO],
                veh.v[rows] - veh.v[EGO],
                veh.u[rows],
                veh.cav[rows],
            ],
            axis=1,
        )
        return obs.reshape(-1)


class _TrafficStats:
    """Running figures of the traffic over an episode."""

    def __init__(self):
        self.crossed = 0
        self.energy = 0.0
        self.delays: list[float] = []
        self.pairs: set = set()
        self.unsafe: set = set()
        self.collisions: set = set()
        self.closest = math.inf
