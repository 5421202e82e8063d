"""MergeRamp-v0: a CAV on the main road and an IRL-driven HDV on the on-ramp."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from merge_env.backend import SCALAR
from merge_env.config import MergeRampConfig, make_config
from merge_env.driver import Driver
from merge_env.human import DriverFamily, checked_accelerations, driver_name, make_human
from merge_env.metrics import EpisodeStats, episode_metrics
from merge_env.reward import total_reward
from merge_env.scenario import Scenario, StepOutcome


def observation_space(config: MergeRampConfig) -> spaces.Box:
    """Box of ``y_t = (z1, v1, u1_prev, z2, v2, u2_prev)``.

    The HDV has no speed bound of its own; its bounds here are what it can reach within the time
    limit from any valid start (see :meth:`Scenario.validate_state`).
    """
    c = config
    horizon = c.dt * c.max_episode_steps
    v2_high = c.hdv_start_speed_max + c.hdv_accel[1] * horizon
    z2_high = c.z_end + c.hdv_start_speed_max * horizon + 0.5 * c.hdv_accel[1] * horizon * horizon
    low = [0.0, c.cav_speed[0], c.cav_accel[0], 0.0, c.hdv_min_speed, c.hdv_accel[0]]
    high = [c.z_end + c.dt * c.cav_speed[1], c.cav_speed[1], c.cav_accel[1], z2_high, v2_high, c.hdv_accel[1]]
    return spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


def action_space(config: MergeRampConfig) -> spaces.Box:
    """Box of the CAV's acceleration, m/s^2."""
    lo, hi = config.cav_accel
    return spaces.Box(np.float32(lo), np.float32(hi), shape=(1,), dtype=np.float32)


def checked_seed(seed: Any, name: str = "seed") -> int | None:
    """``seed`` as an int, or ``None``; a bool, a negative number or a non-integer is refused (numpy
    would take ``True`` as the seed 1)."""
    if seed is None:
        return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{name} must be None or an integer >= 0, got {seed!r}")
    return int(seed)


def scalar_action(action) -> float:
    """The CAV's commanded acceleration from a shape-(1,) array or a scalar.

    Raises:
        ValueError: for any other shape, a non-numeric dtype (complex, bool, object, string), or a NaN or
            infinite value.
    """
    if type(action) is np.ndarray and action.shape == (1,) and action.dtype.kind == "f":
        u = float(action[0])
    else:
        raw = np.asarray(action)
        if raw.dtype.kind not in "iuf":
            raise ValueError(f"action must be a real number (m/s^2), got dtype {raw.dtype}")
        arr = raw.astype(np.float64)
        if arr.shape not in ((1,), ()):
            raise ValueError(f"action must have shape (1,) (the CAV's acceleration), got shape {arr.shape}")
        u = float(arr.reshape(()))
    if not math.isfinite(u):
        raise ValueError(f"action must be finite, got {u}")
    return u


def checked_compiled(value) -> bool:
    """A ``compiled=`` option: ``True`` or ``False``, nothing that merely converts to one."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"compiled must be True or False, got {value!r}")
    return bool(value)


class MergeRampEnv(gym.Env):
    """The on-ramp merging scenario of docs/specification.md, section 1.

    Observation: ``y_t = (z1, v1, u1_prev, z2, v2, u2_prev)``, float32 (m, m/s, m/s^2); the same six
    numbers at float64 are ``info["state"]``.  Action: the CAV's acceleration in
    ``config.cav_accel`` (m/s^2); a finite action outside it is clipped and
    ``info["action_clipped"]`` says so; the applied acceleration is further limited to keep the
    speed in ``config.cav_speed`` (``info["speed_limited"]``).

    The HDV is driven by ``config.driver`` (:mod:`merge_env.human`): the IRL driver by default,
    another family, or any object with ``act(obs, rng)``. Its requested acceleration is
    ``info["hdv_requested"]``; the env limits it to the HDV's bounds (the applied one is
    ``state[5]``, ``info["hdv_clipped"]`` says whether they differ).

    The episode terminates when the CAV reaches ``z_end`` or on a collision, and is truncated
    after ``config.max_episode_steps`` (200, also registered as the spec's ``max_episode_steps``).
    Gymnasium's ``make(..., max_episode_steps=K)`` only adds an outer ``TimeLimit`` the env cannot
    see; to change the limit pass ``config={"max_episode_steps": K}`` as well.  The final step's
    ``info`` holds the episode metrics of :func:`merge_env.metrics.episode_metrics`.

    Args:
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        config: a :class:`~merge_env.config.MergeRampConfig` or a dict of its fields.
        compiled: step the vehicles and the metrics with the numba kernel of
            :mod:`merge_env.step_kernel` (compiled, or loaded from numba's disk cache, on the
            first step of a process), the IRL driver's action too; ``False`` steps in Python
            floats, the reference it equals bit for bit.
        **overrides: fields of the config, applied on top of ``config``.
    """

    metadata: ClassVar[dict] = {"render_modes": ["human", "rgb_array"], "render_fps": 5}

    def __init__(
        self,
        render_mode: str | None = None,
        config: MergeRampConfig | dict | None = None,
        compiled: bool = True,
        **overrides: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = make_config(config, **overrides)
        self.scenario = Scenario(self.config)
        self.render_mode = render_mode
        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        self._u_lo, self._u_hi = self.config.cav_accel
        self.human = make_human(self.config.driver, self.config, 1)
        self._state: tuple | None = None
        self._done = False
        self._renderer = None
        self.compiled = checked_compiled(compiled)
        self._kernel = None  # merge_env.step_kernel, its packed parameters and buffers, on the first step

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode; ``options`` may fix ``"state": (z1, v1, z2, v2)`` and ``"driver"``
        (IRL weights, or the parameters of the driver's family); a driver that places the HDV
        itself (a replayed log) sets ``z2, v2``."""
        super().reset(seed=checked_seed(seed))
        options = dict(options or {})
        fixed = options.pop("driver", None) if self.human is not None else None
        state, driver = self.scenario.initial_conditions(self.scenario.draw([self.np_random]), options)
        if self.human is None:
            self._driver_args = tuple(float(x) for x in driver[:, 0])
            self._driver_column = driver[:, :1].copy()  # (4, 1): the compiled step's form
            self.driver = Driver(*self._driver_args[:2], v_ref=self._driver_args[3], w3=self._driver_args[2])
        else:
            self._driver_args, self.driver = (), self.human
            placed = start_driver(self.human, np.array([0]), self.np_random, fixed)
            if placed is not None:
                state[2:, 0] = placed[0]
        return self._start(*(float(x) for x in state[:, 0]))

    def _start(self, z1: float, v1: float, z2: float, v2: float):
        """Begin the episode at ``(z1, v1, z2, v2)`` with ``self.driver`` set: reset's return value."""
        self._driver_info = describe_driver(self.driver)
        self._state = (z1, v1, 0.0, z2, v2, 0.0)
        self._stats = self.scenario.initial_stats((z1, v1, z2, v2), SCALAR)
        self._done = False
        if self.render_mode == "human":
            self.render()
        return np.array(self._state, dtype=np.float32), {
            "state": np.array(self._state),
            "driver": dict(self._driver_info),
        }

    def step(self, action):
        """Apply the CAV's acceleration for one step of ``config.dt`` seconds."""
        if self._state is None or self._done:
            raise RuntimeError("call reset() before step(): the episode has not started or has ended")
        u = scalar_action(action)
        u_box = self._u_lo if u < self._u_lo else self._u_hi if u > self._u_hi else u
        out = self._advance(u_box)
        self._state, self._stats = out.state, out.stats
        terms = out.reward_terms
        terminated = out.collision or out.reached_end
        truncated = not terminated and self._stats.steps >= self.config.max_episode_steps
        self._done = terminated or truncated
        info = {
            "state": np.array(self._state),
            "driver": dict(self._driver_info),
            "reward_terms": terms,
            "action_clipped": u_box != u,
            "speed_limited": out.speed_limited,
            "hdv_requested": out.hdv_requested,
            "hdv_clipped": out.hdv_requested != out.state[5],
        }
        if self._done:
            info.update(self.episode_metrics())
        if self.render_mode == "human":
            self.render()
        reward = total_reward(terms)
        return np.array(self._state, dtype=np.float32), reward, terminated, truncated, info

    def _advance(self, u: float) -> StepOutcome:
        """The step in which the CAV applies ``u`` (box-clipped, m/s^2) and the driver moves the
        HDV; an env whose HDV comes from another simulator overrides this."""
        human = self.human
        if human is None:
            if self.compiled:
                return self._compiled_step(u)
            return self.scenario.step(self._state, self._stats, u, self._driver_args, SCALAR)
        if isinstance(human, DriverFamily):
            # Python floats: a second kernel call a step would cost what it saves
            u2 = human.acceleration(self._state)
        else:
            u2 = float(checked_accelerations(human.act(np.array([self._state]), self.np_random), 1, human)[0])
        if self.compiled:
            return self._compiled_step(u, u2)
        return self.scenario.move(self._state, self._stats, u, u2, SCALAR)

    def _compiled_step(self, u: float, u2: float | None = None) -> StepOutcome:
        """:meth:`Scenario.step` (the IRL driver; ``u2`` None) or :meth:`Scenario.move` (the HDV
        asks for ``u2``, m/s^2) by the compiled kernel, in and out of Python floats."""
        if self._kernel is None:
            from merge_env import step_kernel  # imports numba: only for a compiled env

            packed = step_kernel.packed(self.scenario.params, self.scenario.hdv)
            # Reused every step, written in place (the kernel reads the pair before it writes
            # it): filling an array costs less than making one.
            state, stats = np.empty(6), np.empty(9)
            buffers = state, stats, state.reshape(6, 1), stats.reshape(9, 1), *(np.empty(1) for _ in range(4))
            self._kernel = step_kernel, packed, buffers
        step_kernel, packed, (state, stats, state_2d, stats_2d, action, hdv, distance, requested) = self._kernel
        state[:], stats[:], action[0] = self._state, self._stats, u
        if u2 is None:
            hdv, drivers = action, self._driver_column
        else:
            hdv[0], drivers = u2, step_kernel.NO_DRIVERS
        step_kernel.step(state_2d, stats_2d, action, hdv, drivers, packed, state_2d, stats_2d, distance, requested)
        nxt, after = tuple(state.tolist()), EpisodeStats(*stats.tolist())
        return self.scenario.outcome(nxt, after, float(distance[0]), u, float(requested[0]))

    def episode_metrics(self) -> dict[str, Any]:
        """The metrics of the episode so far (those of the final ``info`` once it has ended)."""
        if self._state is None:
            raise RuntimeError("call reset() first: no episode has started")
        return episode_metrics(self._stats, self.config.r_safe, self.config.r_collision, SCALAR)

    @property
    def state(self) -> np.ndarray:
        """The current ``y_t`` at float64."""
        return np.array(self._state)

    @property
    def driver_parameters(self) -> np.ndarray:
        """The current HDV driver's ``(w1, w2, w3, v_ref)``: privileged, for oracles and tests."""
        if self.human is not None:
            raise AttributeError(f"a {driver_name(self.human)} driver has no IRL weights; see info['driver']")
        return np.array(self._driver_args, dtype=float)

    def render(self):
        """A top-down frame (``rgb_array``: an ``(H, W, 3)`` uint8 array) or a window (``human``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array' or 'human'")
            return None
        if self._state is None:
            raise RuntimeError("call reset() before render()")
        from merge_env.rendering import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.config, human=self.render_mode == "human")
        frame = self._renderer.draw(self._state, self._stats.steps * self.config.dt)
        return frame if self.render_mode == "rgb_array" else None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def start_driver(human, rows: np.ndarray, rng: np.random.Generator, fixed) -> np.ndarray | None:
    """Start the episodes of ``rows`` for a driver object: a family draws its parameters with
    ``rng`` (and applies ``fixed``, the episodes' ``options["driver"]``); another object's
    ``start`` is called if it has one. Returns the HDV's initial ``(z2, v2)`` rows the driver
    sets, or ``None``."""
    if isinstance(human, DriverFamily):
        placed = human.begin(rows, rng.random((len(rows), human.n_draws)), fixed)
    else:
        if fixed is not None:
            raise ValueError(
                f"options['driver'] fixes a built-in family's parameters; a {driver_name(human)} driver sets its own"
            )
        start = getattr(human, "start", None)
        placed = start(rows, rng) if callable(start) else None
    return checked_placement(human, placed, len(rows))


def checked_placement(human, placed, n: int) -> np.ndarray | None:
    """What a driver's start returned, as ``(n, 2)`` initial ``(z2, v2)`` or ``None``."""
    if placed is None:
        return None
    arr = np.asarray(placed, dtype=np.float64)
    if arr.shape != (n, 2) or not np.all(np.isfinite(arr)) or np.any(arr[:, 1] < 0.0):
        raise ValueError(
            f"driver {driver_name(human)}: start() must return None or finite (z2, v2 >= 0) rows of shape "
            f"({n}, 2), got {arr.shape}"
        )
    return arr


def describe_driver(driver) -> dict[str, Any]:
    """``info["driver"]``: an IRL or SUMO driver's fields, a family's parameters, or a driver
    object's family name."""
    if isinstance(driver, DriverFamily):
        return driver.describe()
    to_dict = getattr(driver, "to_dict", None)
    return to_dict() if callable(to_dict) else {"family": driver_name(driver)}
