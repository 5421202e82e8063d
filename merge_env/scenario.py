"""The scenario's step: dynamics, the HDV's driver, metrics and reward composed once.

:class:`Scenario` holds no episode state; both :class:`~merge_env.env.MergeRampEnv` (floats) and
:class:`~merge_env.vector_env.MergeRampVectorEnv` (arrays) keep their own and call it, so the two
produce the same trajectories bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from merge_env.backend import NUMPY, compilable
from merge_env.config import MergeRampConfig
from merge_env.driver import Driver, DriverModel
from merge_env.dynamics import bounded_step
from merge_env.metrics import EpisodeStats, conflict_distance, initial_stats, update_stats
from merge_env.responsibility import RuleArgs
from merge_env.reward import reward_terms

STATE_FIELDS = ("z1", "v1", "u1_prev", "z2", "v2", "u2_prev")
"""The observation ``y_t``: CAV position, speed, previous acceleration, then the HDV's."""

RESET_OPTIONS = ("state", "driver")


class StepOutcome(NamedTuple):
    """What one step of the scenario produced (floats, or arrays over a batch)."""

    state: tuple | np.ndarray
    """``y_t`` after the step: its six entries, or over a batch six rows (a tuple, or a (6, N) array)."""
    stats: EpisodeStats
    reward_terms: dict
    collision: Any
    reached_end: Any
    speed_limited: Any
    hdv_requested: Any = None
    """The HDV's acceleration before the env limited it (m/s^2); the applied one is ``state[5]``."""


class StepParams(NamedTuple):
    """The config's numbers that one step uses (SI units; a compiled kernel reads it as a struct)."""

    dt: float
    conflict_point: float
    z_end: float
    cav_accel_lo: float
    cav_accel_hi: float
    cav_speed_lo: float
    cav_speed_hi: float
    hdv_accel_lo: float
    hdv_accel_hi: float
    hdv_min_speed: float
    right_of_way: RuleArgs

    @classmethod
    def of(cls, c: MergeRampConfig) -> StepParams:
        bounds = (*c.cav_accel, *c.cav_speed, *c.hdv_accel, c.hdv_min_speed)
        return cls(c.dt, c.conflict_point, c.z_end, *bounds, c.right_of_way_args)


@compilable
def move_hdv(z2, v2, u2, p: StepParams, xp=NUMPY):
    """``(z2', v2', u2_applied)``: the HDV's step with its driver's acceleration ``u2``, limited to
    its bounds (no upper speed bound)."""
    return bounded_step(z2, v2, u2, p.hdv_accel_lo, p.hdv_accel_hi, p.hdv_min_speed, math.inf, p.dt, xp)


@compilable
def move_cav(z1, v1, u1, p: StepParams, xp=NUMPY):
    """``(z1', v1', u1_applied)``: the CAV's step with its acceleration ``u1``, limited to its bounds."""
    return bounded_step(z1, v1, u1, p.cav_accel_lo, p.cav_accel_hi, p.cav_speed_lo, p.cav_speed_hi, p.dt, xp)


@compilable
def advance_pair(state: tuple, stats: EpisodeStats, u1, hdv_next: tuple, p: StepParams, xp=NUMPY):
    """``(state', stats', distance)``: the CAV's step with its box-clipped ``u1`` and the HDV's
    move to ``hdv_next = (z2', v2', u2_applied)``, then the metrics (see :meth:`Scenario.advance`)."""
    z1, v1, u1_prev, z2, v2, _ = state
    z2n, v2n, u2a = hdv_next
    z1n, v1n, u1a = move_cav(z1, v1, u1, p, xp)
    distance = conflict_distance(z1n, z2n, p.conflict_point, xp)
    prev, nxt = (z1, v1, u1a, z2, v2, u2a), (z1n, v1n, z2n)
    stats = update_stats(stats, prev, nxt, distance, u1_prev, p.conflict_point, p.z_end, p.dt, p.right_of_way, xp)
    return (z1n, v1n, u1a, z2n, v2n, u2a), stats, distance


class Scenario:
    """The equations of MergeRamp-v0 for a given config (docs/specification.md, section 1)."""

    def __init__(self, config: MergeRampConfig):
        self.config = config
        self.hdv = DriverModel.for_hdv(config)
        self.params = StepParams.of(config)
        c = config
        d = c.driver_distribution
        self._lows = np.array([c.init_z1[0], c.init_v1[0], c.init_z2[0], c.init_v2[0], *d.lows])
        highs = np.array([c.init_z1[1], c.init_v1[1], c.init_z2[1], c.init_v2[1], *d.highs])
        self._spans = highs - self._lows

    def draw(self, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """The seven uniforms that define a new episode, one row per generator: (n, 7).

        Columns: initial ``z1, v1, z2, v2``, then ``log10 w1, log10 w2, v_ref``.  They are always
        drawn, whatever reset options fix, so that a seed names the same episodes with or
        without a replayed state or driver.  (The same values as ``rng.uniform(lows, highs)``,
        without its per-call argument checks.)
        """
        unit = np.empty((len(rngs), len(self._lows)))
        for row, rng in zip(unit, rngs):
            rng.random(out=row)
        return self._lows + self._spans * unit

    def initial_conditions(self, draws: np.ndarray, options: Mapping[str, Any] | None = None):
        """Initial ``(z1, v1, z2, v2)`` and driver ``(w1, w2, w3, v_ref)`` for a batch of episodes.

        Args:
            draws: (n, 7) rows of :meth:`draw`.
            options: reset options applied to every row: ``"state"`` and/or ``"driver"``.

        Returns:
            ``(state, driver)``, float64 arrays of shape (4, n) each.  Single and vector envs both
            come through here, so their episodes agree to the last bit.
        """
        n = len(draws)
        state = draws[:, :4].T.copy()
        fixed = self.config.fixed_driver
        if fixed is not None:
            driver = np.tile([[fixed.w1], [fixed.w2], [fixed.w3], [fixed.v_ref]], (1, n))
        else:
            w3 = np.full(n, self.config.driver_distribution.w3)
            driver = np.stack([10.0 ** draws[:, 4], 10.0 ** draws[:, 5], w3, draws[:, 6]])
        if options:
            unknown = set(options) - set(RESET_OPTIONS)
            if unknown:
                raise ValueError(f"unknown reset option(s) {sorted(unknown)}; valid are {list(RESET_OPTIONS)}")
            if options.get("state") is not None:
                state[:] = np.array(self.validate_state(options["state"]))[:, None]
            if options.get("driver") is not None:
                d = _as_driver(options["driver"])
                driver[:] = np.array([d.w1, d.w2, d.w3, d.v_ref])[:, None]
        return state, driver

    def validate_state(self, state) -> tuple[float, float, float, float]:
        """Check a user-given ``(z1, v1, z2, v2)``; raise ``ValueError`` naming what is wrong."""
        arr = np.asarray(state, dtype=np.float64)
        if arr.shape != (4,):
            raise ValueError(f"options['state'] must be (z1, v1, z2, v2), shape (4,), got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"options['state'] must be finite, got {arr.tolist()}")
        z1, v1, z2, v2 = (float(x) for x in arr)
        c = self.config
        if not 0.0 <= z1 < c.z_end:
            raise ValueError(f"options['state'] z1 must be in [0, {c.z_end}) m, got {z1}")
        if not 0.0 <= z2 < c.z_end:
            raise ValueError(f"options['state'] z2 must be in [0, {c.z_end}) m, got {z2}")
        if not c.cav_speed[0] <= v1 <= c.cav_speed[1]:
            raise ValueError(f"options['state'] v1 must be in {list(c.cav_speed)} m/s, got {v1}")
        if not c.hdv_min_speed <= v2 <= c.hdv_start_speed_max:
            raise ValueError(
                f"options['state'] v2 must be in [{c.hdv_min_speed}, {c.hdv_start_speed_max}] m/s, got {v2}"
            )
        return z1, v1, z2, v2

    def initial_stats(self, start: tuple, xp=NUMPY) -> EpisodeStats:
        """Statistics of an episode starting in ``start = (z1, v1, z2, v2)``."""
        return initial_stats(start, self.config.conflict_point, self.params.right_of_way, xp)

    def step(self, state: tuple, stats: EpisodeStats, u1, driver: tuple, xp=NUMPY) -> StepOutcome:
        """Advance one step with the CAV's (already box-clipped) acceleration ``u1``, m/s^2.

        ``state`` is ``(z1, v1, u1_prev, z2, v2, u2_prev)`` and ``driver`` ``(w1, w2, w3, v_ref)``.
        The HDV chooses its acceleration from the same state, simultaneously with the CAV.
        """
        z1, v1, _, z2, v2, _ = state
        return self.move(state, stats, u1, self.hdv.action(z2, v2, z1, v1, *driver, xp=xp), xp)

    def move(self, state: tuple, stats: EpisodeStats, u1, u2, xp=NUMPY) -> StepOutcome:
        """The step in which the CAV applies ``u1`` and the HDV's driver asks for ``u2`` (m/s^2),
        whichever driver that is: ``u2`` is limited to the HDV's bounds as the CAV's is to its own."""
        return self.advance(state, stats, u1, move_hdv(state[3], state[4], u2, self.params, xp), xp, requested=u2)

    def advance(self, state: tuple, stats: EpisodeStats, u1, hdv_next: tuple, xp=NUMPY, requested=None) -> StepOutcome:
        """The step from ``state`` in which the CAV applies ``u1`` (box-clipped, m/s^2) and the HDV
        ends at ``hdv_next = (z2', v2', u2_applied)``, however its move was decided (the IRL
        driver of :meth:`step`, or another simulator's): the CAV's dynamics, the metrics and the
        reward, composed once. ``requested`` is the HDV's acceleration before any limit (default:
        the applied one)."""
        nxt, stats, distance = advance_pair(state, stats, u1, hdv_next, self.params, xp)
        return self.outcome(nxt, stats, distance, u1, hdv_next[2] if requested is None else requested)

    def outcome(self, state: tuple, stats: EpisodeStats, distance, u1, requested) -> StepOutcome:
        """The :class:`StepOutcome` of a step that ended in ``state`` at conflict distance
        ``distance`` (m), the CAV having asked for ``u1`` and the HDV for ``requested`` (m/s^2)."""
        c = self.config
        z1n, v1n, u1a = state[0], state[1], state[2]
        return StepOutcome(
            state=state,
            stats=stats,
            reward_terms=reward_terms(u1a, v1n, distance, c),
            collision=distance < c.r_collision,
            reached_end=z1n >= c.z_end,
            speed_limited=u1a != u1,
            hdv_requested=requested,
        )

    def hdv_rollout(self, z2, v2, cav_z, cav_v, driver: tuple, xp=NUMPY):
        """The HDV's positions and speeds after each of ``H`` steps, (..., H) each, when the CAV is
        at ``(cav_z[..., k], cav_v[..., k])`` at the start of step ``k`` (m, m/s) and the HDV,
        starting at ``(z2, v2)``, drives as ``driver`` ``(w1, w2, w3, v_ref)``: the HDV's part of
        :meth:`step`, against a CAV trajectory given in advance."""
        zs, vs = [], []
        for k in range(np.shape(cav_z)[-1]):
            u2 = self.hdv.action(z2, v2, cav_z[..., k], cav_v[..., k], *driver, xp=xp)
            z2, v2, _ = move_hdv(z2, v2, u2, self.params, xp)
            zs.append(z2)
            vs.append(v2)
        return np.stack(zs, axis=-1), np.stack(vs, axis=-1)

    def cav_rollout(self, z1, v1, plan, xp=NUMPY):
        """The CAV's positions and speeds at the start of each step of ``plan`` (..., H), m/s^2,
        from ``(z1, v1)``, each acceleration limited as :meth:`step` limits it."""
        zs, vs = np.empty(np.shape(plan)), np.empty(np.shape(plan))
        for k in range(np.shape(plan)[-1]):
            zs[..., k], vs[..., k] = z1, v1
            z1, v1, _ = move_cav(z1, v1, plan[..., k], self.params, xp)
        return zs, vs


def _as_driver(value) -> Driver:
    if isinstance(value, Driver):
        return value
    if isinstance(value, Mapping):
        return Driver.from_dict(value)
    raise ValueError(f"options['driver'] must be a dict with w1, w2, w3, v_ref, got {value!r}")
