"""A natively batched MergeRamp-v0: N episodes stepped together with numpy arrays."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from merge_env.backend import NUMPY
from merge_env.config import MergeRampConfig, make_config
from merge_env.env import (
    action_space,
    checked_compiled,
    checked_placement,
    checked_seed,
    observation_space,
    start_driver,
)
from merge_env.human import DriverFamily, checked_accelerations, driver_name, make_human
from merge_env.metrics import EpisodeStats, episode_metrics
from merge_env.reward import total_reward
from merge_env.scenario import Scenario, StepOutcome

PARALLEL_FROM = 64
"""Episodes from which the compiled step spreads them over numba's threads, where it has more
than one (fewer are stepped on one: starting the threads would cost more than it saves)."""


class MergeRampVectorEnv(VectorEnv):
    """``num_envs`` MergeRamp-v0 episodes in numpy arrays, with no Python loop over episodes per step.

    Sub-env ``i`` seeded with ``seed + i`` (or ``seed[i]``) follows exactly the trajectory of a
    single :class:`~merge_env.env.MergeRampEnv` reset with that seed and the same options,
    including across automatic resets, which draw from each sub-env's own generator.

    Args:
        num_envs: number of parallel episodes.
        config: a :class:`~merge_env.config.MergeRampConfig` or a dict of its fields.
        autoreset_mode: gymnasium's ``AutoresetMode`` (or its value): ``NEXT_STEP`` (default, as
            gymnasium's own vector envs), ``SAME_STEP`` (the final observation goes to
            ``info["final_obs"]``), or ``DISABLED`` (reset finished envs with
            ``reset(options={"reset_mask": mask})``).
        render_mode: accepted for ``make_vec`` compatibility; only ``None`` is supported.
        compiled: step with the numba kernel of :mod:`merge_env.step_kernel` (compiled, or loaded
            from numba's disk cache, on the first step of a process); ``False`` steps with numpy,
            the reference it equals bit for bit.
        **overrides: fields of the config.

    Step ``info`` holds ``state`` (N, 6) float64, ``driver`` and ``reward_terms`` (dicts of
    (N,) arrays), ``action_clipped`` and ``speed_limited`` (N,) bools, ``hdv_requested`` (N,)
    and ``hdv_clipped`` (N,) bools (the HDV driver's acceleration before the env limited it), and
    the episode metrics of the envs that finished in this step, each with its gymnasium ``_name``
    mask.

    The HDVs are driven by ``config.driver`` (:mod:`merge_env.human`), one copy for all
    sub-envs; its ``start`` is called once per starting sub-env with that sub-env's generator,
    so per-episode draws match the single env's. ``act`` sees all N observations with one
    generator seeded from the first sub-env's seed: a driver that draws in ``act`` is
    reproducible from the seed, but equal to single envs only when it draws in ``start``.
    """

    holds_ended = False
    """With autoreset ``DISABLED``: whether ended sub-envs may be stepped on (their outputs masked
    out: no reward, no termination, no metrics) until the next reset, instead of refused."""

    def __init__(
        self,
        num_envs: int,
        config: MergeRampConfig | dict | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        compiled: bool = True,
        **overrides: Any,
    ):
        if render_mode is not None:
            raise ValueError("MergeRampVectorEnv does not render; render a single MergeRampEnv instead")
        self.num_envs = checked_num_envs(num_envs)
        self.config = make_config(config, **overrides)
        self.scenario = Scenario(self.config)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {"autoreset_mode": self.autoreset_mode, "render_modes": []}
        self.render_mode = None
        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space(self.config)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        n = self.num_envs
        self._rngs: list[np.random.Generator] = [seeding.np_random(None)[0] for _ in range(n)]
        self.human = make_human(self.config.driver, self.config, n)
        self._act_rng = seeding.np_random(None)[0]
        self._state = np.zeros((6, n))
        self._driver = np.ones((4, n))
        self._set_stats(np.zeros((len(EpisodeStats._fields), n)))
        self._needs_reset = np.ones(n, dtype=bool)
        self._started = False
        self._driver_view = self._driver_snapshot()
        self.compiled = checked_compiled(compiled)
        self._kernel = None  # merge_env.step_kernel and its packed parameters, on the first step

    # ----------------------------------------------------------------------------------- reset
    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        """Reset all sub-envs, or those in ``options["reset_mask"]``.

        ``options`` may also hold ``"state"`` (shape (4,) or (N, 4)) and ``"driver"`` (a dict of
        scalars or (N,) arrays), applied to every reset sub-env.
        """
        options = dict(options or {})
        mask = reset_mask(options, self.num_envs)
        self._check_batched_options(options)
        seeds = self._seeds(seed)
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or not self._started:
                self._rngs[i] = seeding.np_random(seeds[i])[0]
        if seeds[0] is not None:
            self._act_rng = seeding.np_random(seeds[0])[0]
        self._started = True
        self._reset_envs(mask, options)
        return self._observation(), self._reset_info()

    def _check_batched_options(self, options: dict) -> None:
        """Per-sub-env reset options must have one row per sub-env."""
        n = self.num_envs
        state = options.get("state")
        if state is not None:
            arr = np.asarray(state)
            if arr.dtype.kind not in "iuf" or arr.shape not in ((4,), (n, 4)):
                raise ValueError(
                    f"options['state'] must be numbers of shape (4,) or ({n}, 4), got {arr.dtype} of shape {arr.shape}"
                )
        driver = options.get("driver")
        if isinstance(driver, dict):
            for key, value in driver.items():
                arr = np.asarray(value)
                if arr.dtype.kind not in "iuf" or arr.shape not in ((), (n,)):
                    raise ValueError(
                        f"options['driver'][{key!r}] must be a number or {n} numbers, "
                        f"got {arr.dtype} of shape {arr.shape}"
                    )

    def _seeds(self, seed) -> list:
        return sub_env_seeds(seed, self.num_envs)

    def _reset_envs(self, mask: np.ndarray, options: dict) -> None:
        idx = np.flatnonzero(mask)
        if len(idx) == 0:
            return
        if self.human is None:
            self._start(idx, *self._initial_conditions(idx, options))
            return
        fixed = options.get("driver")
        state, driver = self._initial_conditions(idx, {k: v for k, v in options.items() if k != "driver"})
        human = self.human
        if isinstance(human, DriverFamily):  # one call for all rows, each with its own draws
            unit = np.stack([self._rngs[i].random(human.n_draws) for i in idx])
            if isinstance(fixed, dict):
                fixed = {k: np.asarray(v)[idx] if np.ndim(v) else v for k, v in fixed.items()}
            placed = checked_placement(human, human.begin(idx, unit, fixed), len(idx))
        else:
            rows = [start_driver(human, np.array([i]), self._rngs[i], fixed) for i in idx]
            placed = None if rows[0] is None else np.concatenate(rows)
        if placed is not None:
            state[2:] = placed.T
        self._start(idx, state, driver)

    def _initial_conditions(self, idx: np.ndarray, options: dict) -> tuple[np.ndarray, np.ndarray]:
        """The initial ``(z1, v1, z2, v2)`` (4, m) and drivers (4, m) of the sub-envs ``idx``,
        drawn from their generators unless ``options`` fix them."""
        draws = self.scenario.draw([self._rngs[i] for i in idx])
        if not _is_batched(options):
            return self.scenario.initial_conditions(draws, options)
        pairs = [
            self.scenario.initial_conditions(draws[k : k + 1], _options_for(options, i)) for k, i in enumerate(idx)
        ]
        return np.concatenate([p[0] for p in pairs], axis=1), np.concatenate([p[1] for p in pairs], axis=1)

    def _start(self, idx: np.ndarray, state: np.ndarray, driver: np.ndarray) -> None:
        """Begin the episodes of the sub-envs ``idx`` at ``state`` (4, m) with ``driver`` (4, m)."""
        if self.compiled:
            kernel, packed = self._compiled_kernel()
            stats = self._stats_array()
            kernel.begin(idx, np.ascontiguousarray(state, float), packed, self._state, stats)
            self._set_stats(stats)
        else:
            z1, v1, z2, v2 = state
            zeros = np.zeros(len(idx))
            self._state[:, idx] = np.stack([z1, v1, zeros, z2, v2, zeros])
            for field, value in zip(self._stats, self.scenario.initial_stats((z1, v1, z2, v2), NUMPY)):
                field[idx] = value
        self._driver[:, idx] = driver
        self._needs_reset[idx] = False
        # Drivers change only here; step infos share this snapshot instead of copying each step.
        self._driver_view = self._driver_snapshot()

    def _driver_snapshot(self) -> dict[str, np.ndarray]:
        if self.human is not None:
            return self.human.describe(batched=True) if isinstance(self.human, DriverFamily) else {}
        return {k: self._driver[i].copy() for i, k in enumerate(("w1", "w2", "w3", "v_ref"))}

    # ------------------------------------------------------------------------------------ step
    def step(self, actions):
        """Step every sub-env with its CAV acceleration (shape (N, 1) or (N,), m/s^2)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        u = batched_action(actions, self.num_envs)
        lo, hi = self.config.cav_accel
        u_box = NUMPY.clip(u, lo, hi)
        resetting = self._needs_reset.copy()
        if self.autoreset_mode is AutoresetMode.DISABLED and resetting.any() and not self.holds_ended:
            raise RuntimeError(
                f"sub-envs {np.flatnonzero(resetting).tolist()} have ended; with autoreset DISABLED, "
                "reset them with reset(options={'reset_mask': mask})"
            )
        out = self._advance(u_box)
        live = ~resetting
        # Sub-envs due for a NEXT_STEP reset were stepped along with the rest (cheaper than
        # masking every array); _reset_envs overwrites them below.
        self._state = out.state if isinstance(out.state, np.ndarray) else np.stack(out.state)
        self._stats = out.stats if isinstance(out.stats, EpisodeStats) else EpisodeStats(*out.stats)
        terminated = (out.collision | out.reached_end) & live
        truncated = ~terminated & live & (self._stats.steps >= self.config.max_episode_steps)
        done = terminated | truncated
        terms = {k: v * live for k, v in out.reward_terms.items()}
        reward = total_reward(terms)
        info = {
            "reward_terms": terms,
            "action_clipped": (u_box != u) & live,
            "speed_limited": out.speed_limited & live,
            "hdv_requested": out.hdv_requested,
            "hdv_clipped": (out.hdv_requested != out.state[5]) & live,
        }
        if done.any():
            info.update(self._metrics_info(done))
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            self._reset_envs(resetting, {})
            self._needs_reset = done
        elif self.autoreset_mode is AutoresetMode.SAME_STEP and done.any():
            info["final_obs"], info["_final_obs"] = self._observation(), done
            self._reset_envs(done, {})
        elif self.autoreset_mode is AutoresetMode.DISABLED:
            self._needs_reset = resetting | done
        info["state"] = self._state.T.copy()
        info["driver"] = self._driver_view
        return self._observation(), reward, terminated, truncated, info

    def _advance(self, u: np.ndarray) -> StepOutcome:
        """The step in which each CAV applies ``u`` (N,, box-clipped, m/s^2) and the drivers move
        the HDVs; a vector env whose HDVs come from another simulator overrides this."""
        human, state = self.human, tuple(self._state)
        if human is None:
            if self.compiled:
                return self._compiled_step(u, u, self._driver)
            return self.scenario.step(state, self._stats, u, tuple(self._driver), NUMPY)
        if isinstance(human, DriverFamily):
            fast = human.compiled_accelerations(self._state) if self.compiled else None
            u2 = human.accelerations(state, NUMPY) if fast is None else fast
        else:
            u2 = checked_accelerations(human.act(self._state.T.copy(), self._act_rng), self.num_envs, human)
        if self.compiled:
            return self._compiled_step(u, np.asarray(u2, float), None)
        return self.scenario.move(state, self._stats, u, u2, NUMPY)

    def _compiled_step(self, u: np.ndarray, u2: np.ndarray, drivers: np.ndarray | None) -> StepOutcome:
        """:meth:`Scenario.step` (``drivers`` (4, N): the IRL drivers) or :meth:`Scenario.move`
        (``drivers`` None: the HDVs ask for ``u2``) by the compiled kernel."""
        kernel, packed = self._compiled_kernel()
        n = self.num_envs
        # In place: the kernel reads an episode's columns before it writes them.
        state, stats, distance, requested = self._state, self._stats_array(), np.empty(n), np.empty(n)
        drivers = kernel.NO_DRIVERS if drivers is None else drivers
        args = (state, stats, u, u2, drivers, packed, state, stats, distance, requested)
        threads = kernel.threads() if n >= PARALLEL_FROM else 1
        kernel.step_parallel(*args, threads) if threads > 1 else kernel.step(*args)
        self._set_stats(stats)
        return self.scenario.outcome(state, self._stats, distance, u, requested)

    def _set_stats(self, rows: np.ndarray) -> None:
        """The episodes' statistics: the rows of ``rows`` (9, N), which the kernels update in place."""
        self._stats = EpisodeStats(*rows)
        self._stats_rows = rows, self._stats

    def _stats_array(self) -> np.ndarray:
        """The statistics as one (9, N) array: the one whose rows they are, if they are still
        those :meth:`_set_stats` set (the numpy step makes new ones), else a stacked copy."""
        rows, stats = self._stats_rows
        return rows if self._stats is stats else np.stack(self._stats)

    def _compiled_kernel(self):
        """:mod:`merge_env.step_kernel` and its packed parameters (imported on first use: numba)."""
        if self._kernel is None:
            from merge_env import step_kernel

            self._kernel = step_kernel, step_kernel.packed(self.scenario.params, self.scenario.hdv)
        return self._kernel

    @property
    def state(self) -> np.ndarray:
        """The sub-envs' current ``y_t`` (N, 6) at float64."""
        return self._state.T.copy()

    @property
    def driver_parameters(self) -> np.ndarray:
        """The HDV drivers' ``(w1, w2, w3, v_ref)`` (4, N): privileged, for oracles and tests."""
        if self.human is not None:
            raise AttributeError(f"a {driver_name(self.human)} driver has no IRL weights; see info['driver']")
        return self._driver.copy()

    # ------------------------------------------------------------------------------ helpers
    def _observation(self) -> np.ndarray:
        return self._state.T.astype(np.float32)

    def _reset_info(self) -> dict[str, Any]:
        return {"state": self._state.T.copy(), "driver": self._driver_view}

    def _metrics_info(self, done: np.ndarray) -> dict[str, np.ndarray]:
        """Metrics of the sub-envs in ``done``, as (N,) arrays with their gymnasium ``_name`` masks."""
        idx = np.flatnonzero(done)
        finished = EpisodeStats(*(field[idx] for field in self._stats))
        metrics = episode_metrics(finished, self.config.r_safe, self.config.r_collision, NUMPY)
        info: dict[str, np.ndarray] = {}
        for name, value in metrics.items():
            full = np.zeros(self.num_envs, dtype=value.dtype)
            full[idx] = value
            info[name] = full
            info["_" + name] = done
        return info


def checked_num_envs(num_envs) -> int:
    """A vector env's ``num_envs``: an integer >= 1 (a bool is refused)."""
    if isinstance(num_envs, (bool, np.bool_)) or not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
        raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
    return int(num_envs)


def reset_mask(options: dict, n: int) -> np.ndarray:
    """The sub-envs a vector env's ``reset`` resets: ``options["reset_mask"]`` (n bools, taken
    out of ``options``), or all."""
    mask = np.asarray(options.pop("reset_mask", np.ones(n, bool)))
    if mask.dtype != bool or mask.shape != (n,):
        raise ValueError(f"options['reset_mask'] must be bools of shape ({n},), got {mask.dtype} of shape {mask.shape}")
    return mask


def sub_env_seeds(seed, n: int) -> list:
    """The seeds of ``n`` sub-envs from a vector env's ``seed``: ``seed + i`` for an int, a
    sequence of ``n`` seeds (``None`` keeps that sub-env's generator) as it is, or no seeds."""
    if seed is None:
        return [None] * n
    if isinstance(seed, (int, np.integer)):
        return [checked_seed(seed) + i for i in range(n)]
    seeds = list(seed)
    if len(seeds) != n:
        raise ValueError(f"seed must be an int or a sequence of {n} seeds, got {len(seeds)}")
    return [checked_seed(s, f"seed[{i}]") for i, s in enumerate(seeds)]


def batched_action(actions, n: int) -> np.ndarray:
    """A vector env's ``actions`` as ``n`` finite float64 accelerations (m/s^2), or a ValueError
    that says what is wrong with them."""
    raw = np.asarray(actions)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"actions must be real numbers (m/s^2), got dtype {raw.dtype}")
    arr = raw.astype(np.float64)
    if arr.shape not in ((n, 1), (n,)):
        raise ValueError(f"actions must have shape ({n}, 1) or ({n},), got shape {arr.shape}")
    arr = arr.reshape(n)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"actions must be finite; sub-envs {np.flatnonzero(~np.isfinite(arr)).tolist()} are not")
    return arr


def _is_batched(options: dict) -> bool:
    """Whether ``options`` give per-sub-env values (a (N, 4) state or (N,) driver arrays)."""
    state = options.get("state")
    driver = options.get("driver")
    return (state is not None and np.ndim(state) == 2) or (
        isinstance(driver, dict) and any(np.ndim(v) > 0 for v in driver.values())
    )


def _options_for(options: dict, i: int) -> dict:
    """The reset options of sub-env ``i`` from batched or shared values."""
    out = dict(options)  # unknown keys are rejected by Scenario.initial_conditions
    if options.get("state") is not None and np.ndim(options["state"]) == 2:
        out["state"] = np.asarray(options["state"], dtype=np.float64)[i]
    if isinstance(options.get("driver"), dict):
        out["driver"] = {k: (np.asarray(v).reshape(-1)[i] if np.ndim(v) else v) for k, v in options["driver"].items()}
    return out
