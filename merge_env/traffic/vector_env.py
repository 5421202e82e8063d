"""A natively batched MergeRampTraffic-v0: every episode stepped by one compiled call."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from merge_env.backend import NUMPY
from merge_env.env import action_space
from merge_env.metrics import EpisodeStats, episode_metrics
from merge_env.reward import reward_terms, total_reward
from merge_env.scenario import Scenario
from merge_env.traffic.config import TrafficConfig, make_traffic_config
from merge_env.traffic.env import observation_space
from merge_env.traffic.sim import (
    EGO,
    ENTRANT_DRAWS,
    FAR,
    FEATURES,
    FIRST_HDV,
    LOOKED_AT,
    admit,
    start_episodes,
    streams,
    traffic_figures,
)
from merge_env.traffic.vehicles import MAIN, RAMP, Vehicles, vehicle_arrays
from merge_env.vector_env import batched_action, checked_num_envs, reset_mask, sub_env_seeds

STATS = len(EpisodeStats._fields)
FLEET = ("alive", "road", "cav", "z", "v", "u", "driver", "t_enter", "z_enter", "crossed", "ident")
"""The vehicle arrays, in the order the kernels take them."""


class MergeRampTrafficVectorEnv(VectorEnv):
    """``num_envs`` MergeRampTraffic-v0 episodes, stepped together by the numba kernel of
    :mod:`merge_env.traffic.kernel` (``vector_step``), with no Python loop over episodes but for
    the few in which a vehicle arrives or an episode starts.

    Sub-env ``i`` seeded with ``seed + i`` (or ``seed[i]``) is the episode of a single
    :class:`~merge_env.traffic.env.MergeRampTrafficEnv` reset with that seed, bit for bit,
    including across automatic resets (each sub-env draws from its own generator): the single
    env is the reference it is tested against (tests/test_traffic_vector_env.py).

    Args:
        num_envs: number of parallel episodes.
        config: a :class:`~merge_env.traffic.config.TrafficConfig` or a dict of its fields.
        autoreset_mode: gymnasium's ``AutoresetMode`` (or its value): ``NEXT_STEP`` (default),
            ``SAME_STEP`` (the final observation goes to ``info["final_obs"]``) or ``DISABLED``
            (reset finished envs with ``reset(options={"reset_mask": mask})``).
        render_mode: accepted for ``make_vec`` compatibility; only ``None`` is supported.
        max_episode_steps: a time limit over the scenario's own, as gymnasium's ``TimeLimit``
            puts one on the single env (``make_vec`` passes the registered one); the episodes
            end at the smaller.
        **overrides: fields of the config.

    Observations are MergeRampTraffic-v0's, one row per sub-env; actions the egos' accelerations
    (N,) or (N, 1), m/s^2. Step ``info`` holds ``state`` (N, 6), the ``y_t`` of each ego and its
    conflict partner, ``reward_terms`` (a dict of (N,) arrays), ``action_clipped`` and
    ``vehicles`` (N,), and for the sub-envs that ended in the step the ego's metrics and, under
    ``"traffic"``, the traffic's (dicts of (N,) arrays), each with its gymnasium ``_name`` mask.
    The kernel compiles on the first step of a process (or loads from numba's disk cache).
    """

    def __init__(
        self,
        num_envs: int,
        config: TrafficConfig | dict | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        **overrides: Any,
    ):
        if render_mode is not None:
            raise ValueError("MergeRampTrafficVectorEnv does not render; render a single MergeRampTrafficEnv instead")
        self.num_envs = n = checked_num_envs(num_envs)
        self.config = make_traffic_config(config, **overrides)
        self.scenario = Scenario(self.config.scenario)
        self.max_episode_steps = self.config.scenario.max_episode_steps
        if max_episode_steps is not None:
            if isinstance(max_episode_steps, bool) or not (
                isinstance(max_episode_steps, int) and max_episode_steps >= 1
            ):
                raise ValueError(f"max_episode_steps must be an integer >= 1 or None, got {max_episode_steps!r}")
            self.max_episode_steps = min(self.max_episode_steps, max_episode_steps)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.render_mode = None
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space(self.config.scenario)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        capacity = self.config.max_vehicles
        self._fleet = vehicle_arrays((n,), capacity)
        self._vehicles = [Vehicles(capacity, {k: a[i] for k, a in self._fleet.items()}) for i in range(n)]
        self._arrivals = [streams(self.config) for _ in range(n)]
        self._rngs = [seeding.np_random(None)[0] for _ in range(n)]
        self._stats = np.zeros((n, STATS))
        self._time, self._steps, self._next = np.zeros(n), np.zeros(n, np.int64), np.zeros((n, 2))
        self._crossings, self._energy, self._closest = np.zeros(n, np.int64), np.zeros(n), np.full(n, np.inf)
        self._flags = np.zeros((3, n, capacity, capacity), bool)  # seen, unsafe, collided: by main and ramp slot
        self._rear, self._counts = np.zeros((n, capacity), bool), np.zeros((n, 3), np.int64)
        self._late, self._departed = np.zeros((n, 4 * capacity)), np.zeros(n, np.int64)
        self._count = np.zeros(n, np.int64)  # vehicles of each episode so far
        self._obs = np.zeros((n, 1 + self.config.k_nearest, len(FEATURES)), np.float32)
        self._needs_reset = np.ones(n, bool)
        self._started = False
        self._kernel = None  # merge_env.traffic.kernel and its packed numbers, on the first step
        c = self.config.scenario
        self._figures = np.array([c.r_safe, c.r_collision, max(c.r_safe, LOOKED_AT), c.reward_v_max])

    # ----------------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        """Reset all sub-envs, or those in ``options["reset_mask"]``; ``options`` may also hold
        MergeRamp-v0's ``"state"`` and ``"driver"`` (of each ego and first HDV), applied to every
        reset sub-env."""
        options = dict(options or {})
        mask = reset_mask(options, self.num_envs)
        seeds = sub_env_seeds(seed, self.num_envs)
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or not self._started:
                self._rngs[i] = seeding.np_random(seeds[i])[0]
        self._start(np.flatnonzero(mask), options)
        self._started = True
        self._needs_reset &= ~mask
        return self._observation(), {"state": self._pair_states(), "vehicles": self._fleet["alive"].sum(axis=1)}

    def _start(self, rows: np.ndarray, options: dict | None) -> None:
        """Begin the episodes of the sub-envs ``rows``, drawn with their generators."""
        if len(rows) == 0:
            return
        streams_of = [self._arrivals[i] for i in rows]
        start = start_episodes(self.scenario, self._fleet, rows, streams_of, [self._rngs[i] for i in rows], options)
        self._stats[rows] = np.stack(self.scenario.initial_stats(tuple(start), NUMPY), axis=1)
        self._time[rows], self._steps[rows], self._crossings[rows], self._energy[rows] = 0.0, 0, 0, 0.0
        self._closest[rows], self._departed[rows], self._counts[rows], self._count[rows] = np.inf, 0, 0, 2
        self._flags[:, rows], self._rear[rows] = False, False
        self._next[rows] = [[stream.next_time for stream in streams] for streams in streams_of]

    # ------------------------------------------------------------------------------------ step
    def step(self, actions):
        """Step every sub-env with its ego's acceleration (shape (N, 1) or (N,), m/s^2)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        c = self.config.scenario
        u = batched_action(actions, self.num_envs)
        u_box = np.clip(u, *c.cav_accel)
        resetting = self._needs_reset.copy()
        if self.autoreset_mode is AutoresetMode.DISABLED and resetting.any():
            raise RuntimeError(
                f"sub-envs {np.flatnonzero(resetting).tolist()} have ended; with autoreset DISABLED, "
                "reset them with reset(options={'reset_mask': mask})"
            )
        ego, state, distance, rear_end, due = self._advance(u_box)
        live = ~resetting
        self._arrive(due & live[:, None])
        collision = distance < c.r_collision
        terms = reward_terms(ego[:, 2], ego[:, 1], distance, c)
        terms["collision"] = np.where(rear_end & ~collision, -c.reward.collision_penalty, terms["collision"])
        terms = {k: v * live for k, v in terms.items()}
        terminated = (collision | rear_end | (ego[:, 0] >= c.z_end)) & live
        truncated = ~terminated & live & (self._steps >= self.max_episode_steps)
        done = terminated | truncated
        info = {"reward_terms": terms, "action_clipped": (u_box != u) & live}
        if done.any():
            info.update(self._metrics_info(done, collision | rear_end))
        started = np.zeros(self.num_envs, bool)
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            started = resetting
            self._needs_reset = done
        elif self.autoreset_mode is AutoresetMode.SAME_STEP and done.any():
            info["final_obs"], info["_final_obs"] = self._observation(), done
            started = done
        elif self.autoreset_mode is AutoresetMode.DISABLED:
            self._needs_reset = done
        self._start(np.flatnonzero(started), None)
        # a sub-env that started this step reports its start, as the single env's reset does
        info["state"] = np.where(started[:, None], self._pair_states(), state)
        info["vehicles"] = self._fleet["alive"].sum(axis=1)
        return self._observation(), total_reward(terms), terminated, truncated, info

    def _compiled(self):
        if self._kernel is None:
            from merge_env import step_kernel
            from merge_env.traffic import kernel  # imports numba: on the first step

            step = step_kernel.packed(self.scenario.params, self.scenario.hdv)
            c = self.config
            self._kernel = kernel, kernel.packed(step, c.follow, c.scenario.cav_speed[1])
            self._arrival_numbers = kernel.arrival_numbers(c)
        return self._kernel

    def _advance(self, u: np.ndarray):
        """Every sub-env's step but its arrivals: each ego's ``(z1', v1', u1_applied)`` (N, 3) of
        its pair's step, the ``y_t`` of the ego and its partner at the step's end (N, 6), the
        pair's conflict distance (m), whether the ego touched its leader, and whether an arrival
        is due."""
        kernel, numbers = self._compiled()
        fleet = tuple(self._fleet[k] for k in FLEET)
        episode = (self._stats, self._time, self._steps, self._next, self._crossings, self._energy, self._closest)
        pairs = (*self._flags, self._rear, self._counts)
        n = self.num_envs
        ego, state, distance = np.empty((n, 3)), np.empty((n, 6)), np.empty(n)
        rear_end, due = np.empty(n, bool), np.empty((n, 2), bool)
        kernel.vector_step(
            fleet, episode, pairs, (self._late, self._departed), u, numbers, self._figures, FAR,
            ego, state, distance, rear_end, due,
        )  # fmt: skip
        return ego, state, distance, rear_end, due

    def _arrive(self, due: np.ndarray) -> None:
        """Let in the vehicles due on each road (N, 2): their draws from each sub-env's generator,
        in :func:`~merge_env.traffic.sim.admit`'s order, then the compiled :func:`admit` (a
        sub-env with fewer free slots than vehicles due, whose ``admit`` draws again for a vehicle
        left out, or with no room between vehicles, where more than one may enter a road, by
        ``admit`` itself)."""
        rows = np.flatnonzero(due.any(axis=1))
        if len(rows) == 0:
            return
        f = self.config.follow
        free = (~self._fleet["alive"][rows]).sum(axis=1)
        by_hand = (free < due[rows].sum(axis=1)) | (f.vehicle_length + f.min_gap <= 0.0)
        for i in rows[by_hand]:
            self._admit_by_hand(i)
        due[rows[by_hand]] = False
        draws = np.empty((self.num_envs, 2, ENTRANT_DRAWS))
        rows = rows[~by_hand]
        for i, roads in zip(rows.tolist(), due[rows].tolist()):
            rng, streams_i = self._rngs[i], self._arrivals[i]
            for r in (MAIN, RAMP):
                if roads[r]:
                    draws[i, r] = rng.random(ENTRANT_DRAWS)
                    streams_i[r].arrived(rng)
            self._next[i] = streams_i[MAIN].next_time, streams_i[RAMP].next_time
        kernel, _ = self._compiled()
        pairs = (*self._flags, self._rear)
        fleet = tuple(self._fleet[k] for k in FLEET)
        kernel.admit(fleet, self._count, pairs, due, draws, self._time, self._arrival_numbers)
        self._grow_delays()

    def _admit_by_hand(self, i: int) -> None:
        """:func:`~merge_env.traffic.sim.admit` on sub-env ``i``'s vehicles."""
        vehicles = self._vehicles[i]
        vehicles.count = int(self._count[i])
        for slot in admit(self.config, vehicles, self._arrivals[i], self._rngs[i], float(self._time[i])):
            if slot is not None:  # a new vehicle in the slot: no pair of it seen yet
                self._flags[:, i, slot, :] = False
                self._flags[:, i, :, slot] = False
                self._rear[i, slot] = False
        self._count[i] = vehicles.count
        self._next[i] = [stream.next_time for stream in self._arrivals[i]]

    def _grow_delays(self) -> None:
        if self._count.max() > self._late.shape[1]:  # as many departures as vehicles, at most
            self._late = np.concatenate([self._late, np.zeros_like(self._late)], axis=1)

    # ------------------------------------------------------------------------------ helpers
    def _observation(self) -> np.ndarray:
        kernel, _ = self._compiled()
        f = self._fleet
        kernel.observations(f["z"], f["v"], f["u"], f["road"], f["cav"], f["alive"], self._obs)
        return self._obs.reshape(self.num_envs, -1).copy()

    def _pair_states(self) -> np.ndarray:
        """``y_t`` of each ego and the first HDV (N, 6), as the single env's reset ``info["state"]``."""
        f = self._fleet
        return np.stack([f[k][:, slot] for slot in (EGO, FIRST_HDV) for k in ("z", "v", "u")], axis=1)

    def _metrics_info(self, done: np.ndarray, collided: np.ndarray) -> dict[str, Any]:
        """The egos' metrics and the traffic's of the sub-envs in ``done``, as (N,) arrays with
        their gymnasium ``_name`` masks."""
        idx = np.flatnonzero(done)
        c = self.config.scenario
        metrics = episode_metrics(EpisodeStats(*self._stats[idx].T), c.r_safe, c.r_collision, NUMPY)
        metrics["collision"] = metrics["collision"] | collided[idx]
        info: dict[str, Any] = {}
        for name, value in metrics.items():
            info[name], info["_" + name] = _spread(value, idx, self.num_envs), done
        rows = [self._traffic_figures(i) for i in idx]
        info["traffic"] = {k: _spread(np.array([r[k] for r in rows]), idx, self.num_envs) for k in rows[0]}
        info["_traffic"] = done
        return info

    def _traffic_figures(self, i: int) -> dict[str, float]:
        counts = tuple(int(x) for x in self._counts[i])
        delays = self._late[i, : self._departed[i]]
        figures = (int(self._crossings[i]), delays, float(self._energy[i]), int(self._count[i]))
        return traffic_figures(self.config, float(self._time[i]), *figures, counts, float(self._closest[i]))


def _spread(value: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    full = np.zeros(n, dtype=value.dtype)
    full[idx] = value
    return full
