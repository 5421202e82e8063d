"""The one validated configuration object of MergeRamp-v0, with its documented defaults."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from merge_env.driver import PRESETS, SPEED_RANGE, WEIGHT_RANGE, Driver, DriverDistribution
from merge_env.human import FAMILY_NAMES, IRL, HumanDriver, family_of, is_driver_object
from merge_env.responsibility import RightOfWay, RuleArgs


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field and the allowed range."""


@dataclass(frozen=True)
class RewardConfig:
    """Per-step reward ``-(omega1 u1^2 + omega2 (v1 - v_max)^2) / scale - unsafe - collision``.

    Attributes:
        omega1: weight of the squared acceleration, s^4/m^2 (the MPC's omega1).
        omega2: weight of the squared speed deficit, s^2/m^2 (the MPC's omega2).
        v_max: target speed, m/s; ``None`` means the CAV's speed bound.
        scale: divisor of the two quadratic terms.
        unsafe_penalty: subtracted at each step with ``d_t < r_safe``.
        collision_penalty: subtracted once, at the step that collides.
    """

    omega1: float = 1.0
    omega2: float = 10.0
    v_max: float | None = None
    scale: float = 100.0
    unsafe_penalty: float = 1.0
    collision_penalty: float = 100.0


DriverSpec = str | Mapping[str, float] | Driver | HumanDriver | None


@dataclass(frozen=True)
class MergeRampConfig:
    """Everything that defines a MergeRamp-v0 scenario (docs/specification.md, section 1; SI units).

    Pass any field to ``gymnasium.make("MergeRamp-v0", field=value)``; nested ``driver_distribution``
    and ``reward`` also accept dicts of their own fields.

    Attributes:
        dt: time step, s.
        conflict_point: ``z_c = L_c``, the conflict point on both roads, m.
        exit_distance: the episode ends when the CAV reaches ``z_c + exit_distance``, m.
        max_episode_steps: time limit, steps (truncation).
        cav_accel: CAV acceleration bounds, m/s^2; also the action space.
        cav_speed: CAV speed bounds, m/s.
        hdv_accel: HDV acceleration bounds, m/s^2.
        hdv_min_speed: HDV speed lower bound, m/s (it has no upper bound).
        init_z1, init_v1, init_z2, init_v2: uniform ranges of the initial CAV/HDV position (m) and
            speed (m/s).
        driver: the HDV's driver. The IRL driver: ``None`` or ``"irl"`` samples one from
            ``driver_distribution`` each episode, a preset name (``aggressive``, ``neutral``,
            ``conservative``) or a ``Driver``/dict of weights fixes it. Another family:
            ``"idm"``, ``"replay"``, ``"replay-reactive"``, or any object with the
            :class:`~merge_env.human.HumanDriver` protocol (docs/env.md, "Human drivers").
        driver_distribution: the IRL style distribution sampled when ``driver`` is ``None``.
        eps: regulariser in the driver's log feature, m^2.
        r_safe: an episode is unsafe when the conflict distance falls below this, m.
        r_collision: a collision (terminal) when it falls below this, m.
        reward: the reward's weights.
        right_of_way: the rule that decides whether the CAV was responsible for an unsafe
            episode (:mod:`merge_env.responsibility`).
    """

    dt: float = 0.2
    conflict_point: float = 70.0
    exit_distance: float = 30.0
    max_episode_steps: int = 200
    cav_accel: tuple[float, float] = (-3.0, 2.0)
    cav_speed: tuple[float, float] = (0.0, 14.0)
    hdv_accel: tuple[float, float] = (-5.0, 3.0)
    hdv_min_speed: float = 0.0
    init_z1: tuple[float, float] = (0.0, 5.0)
    init_v1: tuple[float, float] = (8.0, 14.0)
    init_z2: tuple[float, float] = (0.0, 20.0)
    init_v2: tuple[float, float] = (5.0, 14.0)
    driver: DriverSpec = None
    driver_distribution: DriverDistribution = field(default_factory=DriverDistribution)
    eps: float = 1e-3
    r_safe: float = 10.0
    r_collision: float = 5.0
    reward: RewardConfig = field(default_factory=RewardConfig)
    right_of_way: RightOfWay = field(default_factory=RightOfWay)

    def __post_init__(self) -> None:
        _coerce_nested(self, "driver_distribution", DriverDistribution)
        _coerce_nested(self, "reward", RewardConfig)
        _coerce_nested(self, "right_of_way", RightOfWay)
        _validate(self)

    @property
    def z_end(self) -> float:
        """Position at which the CAV's episode ends, m."""
        return self.conflict_point + self.exit_distance

    @property
    def driver_family(self) -> str:
        """``irl``, ``idm``, ``replay``, ``replay-reactive``, or a driver object's ``name``
        (``custom`` without one)."""
        return family_of(self.driver)

    @property
    def fixed_driver(self) -> Driver | None:
        """The IRL driver fixed by ``driver``, or ``None`` when it is sampled or of another family."""
        if self.driver is None or isinstance(self.driver, Driver):
            return self.driver
        if self.driver_family != IRL or self.driver == IRL:
            return None
        if isinstance(self.driver, str):
            return PRESETS[self.driver]
        return Driver.from_dict(self.driver)

    @property
    def right_of_way_args(self) -> RuleArgs:
        """The responsibility rule in this scenario's numbers (:class:`~merge_env.responsibility.RuleArgs`)."""
        r = self.right_of_way
        zone = self.r_safe if r.zone is None else r.zone
        accel = self.hdv_accel[1] if r.accel is None else r.accel
        z_c = self.conflict_point
        return RuleArgs(z_c - zone, z_c + zone, r.response_time, accel, r.brake, self.cav_accel[0], self.dt)

    @property
    def hdv_start_speed_max(self) -> float:
        """Highest HDV speed a replayed initial state may have, m/s (twice the CAV's bound)."""
        return max(self.init_v2[1], 2.0 * self.cav_speed[1])

    @property
    def reward_v_max(self) -> float:
        """The reward's target speed, m/s."""
        return self.cav_speed[1] if self.reward.v_max is None else self.reward.v_max


def make_config(config: MergeRampConfig | Mapping[str, Any] | None = None, **overrides: Any) -> MergeRampConfig:
    """A validated config from an existing one or a dict, with keyword overrides applied."""
    if config is None:
        config = MergeRampConfig()
    elif isinstance(config, Mapping):
        config = _construct(MergeRampConfig, dict(config))
    elif not isinstance(config, MergeRampConfig):
        raise ConfigError(f"config must be a MergeRampConfig or a dict, got {type(config).__name__}")
    if not overrides:
        return config
    return _construct(MergeRampConfig, {**_shallow_fields(config), **overrides})


def default_config() -> MergeRampConfig:
    """The paper's scenario (docs/specification.md, section 1)."""
    return MergeRampConfig()


def _shallow_fields(obj) -> dict[str, Any]:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}


def _construct(cls, values: dict[str, Any]):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} field(s) {unknown}; valid fields are {sorted(names)}")
    return cls(**values)


def _coerce_nested(obj, name: str, cls) -> None:
    value = getattr(obj, name)
    if isinstance(value, Mapping):
        object.__setattr__(obj, name, _construct(cls, dict(value)))
    elif not isinstance(value, cls):
        raise ConfigError(f"{name} must be a {cls.__name__} or a dict, got {type(value).__name__}")


def _number(name: str, value, lo=-math.inf, hi=math.inf, lo_open=False) -> float:
    ok_type = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok = ok_type and math.isfinite(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bracket = "(" if lo_open else "["
        raise ConfigError(f"{name} must be a finite number in {bracket}{lo}, {hi}], got {value!r}")
    return float(value)


def _interval(name: str, value, lo=-math.inf, hi=math.inf) -> tuple[float, float]:
    if not (isinstance(value, (tuple, list)) and len(value) == 2):
        raise ConfigError(f"{name} must be a (low, high) pair, got {value!r}")
    a = _number(f"{name}[0]", value[0], lo, hi)
    b = _number(f"{name}[1]", value[1], lo, hi)
    if a > b:
        raise ConfigError(f"{name} must have low <= high, got {value!r}")
    return a, b


def _set_interval(obj, name: str, lo=-math.inf, hi=math.inf) -> tuple[float, float]:
    pair = _interval(name, getattr(obj, name), lo, hi)
    object.__setattr__(obj, name, pair)
    return pair


# The ranges within which every quantity of an episode stays finite (a double integrator over at
# most MAX_STEPS steps, and the driver's cubic); far beyond any road scenario, so they only refuse
# values the simulation cannot represent.
MAX_DISTANCE = 1e4  # m
MAX_SPEED = SPEED_RANGE[1]  # m/s
MAX_ACCEL = 100.0  # m/s^2
MAX_STEPS = 10_000_000
MAX_WEIGHT = 1e12  # reward weights and penalties


def _validate(c: MergeRampConfig) -> None:
    _number("dt", c.dt, 0.0, 10.0, lo_open=True)
    _number("conflict_point", c.conflict_point, 0.0, MAX_DISTANCE, lo_open=True)
    _number("exit_distance", c.exit_distance, 0.0, MAX_DISTANCE, lo_open=True)
    steps = c.max_episode_steps
    if isinstance(steps, bool) or not (isinstance(steps, int) and 1 <= steps <= MAX_STEPS):
        raise ConfigError(f"max_episode_steps must be an integer in [1, {MAX_STEPS}], got {c.max_episode_steps!r}")
    u1 = _set_interval(c, "cav_accel", -MAX_ACCEL, MAX_ACCEL)
    v1 = _set_interval(c, "cav_speed", 0.0, MAX_SPEED)
    u2 = _set_interval(c, "hdv_accel", -MAX_ACCEL, MAX_ACCEL)
    if not (u1[0] < 0.0 < u1[1] and u2[0] < 0.0 < u2[1]):
        raise ConfigError(f"cav_accel and hdv_accel must contain 0 strictly inside, got {u1} and {u2}")
    _number("hdv_min_speed", c.hdv_min_speed, 0.0, MAX_SPEED)
    _set_interval(c, "init_z1", 0.0, c.conflict_point)
    _set_interval(c, "init_z2", 0.0, c.conflict_point)
    _set_interval(c, "init_v1", v1[0], v1[1])
    _set_interval(c, "init_v2", c.hdv_min_speed, MAX_SPEED)
    _validate_driver(c)
    _number("eps", c.eps, 0.0, MAX_DISTANCE, lo_open=True)
    _number("r_collision", c.r_collision, 0.0, MAX_DISTANCE)
    _number("r_safe", c.r_safe, c.r_collision, MAX_DISTANCE)
    r = c.reward
    for name in ("omega1", "omega2", "unsafe_penalty", "collision_penalty"):
        _number(f"reward.{name}", getattr(r, name), 0.0, MAX_WEIGHT)
    _number("reward.scale", r.scale, 1.0 / MAX_WEIGHT, MAX_WEIGHT)
    if r.v_max is not None:
        _number("reward.v_max", r.v_max, 0.0, MAX_SPEED)
    w = c.right_of_way
    _number("right_of_way.response_time", w.response_time, 0.0, 10.0)
    _number("right_of_way.brake", w.brake, 0.0, MAX_ACCEL, lo_open=True)
    if w.accel is not None:
        _number("right_of_way.accel", w.accel, 0.0, MAX_ACCEL)
    if w.zone is not None:
        _number("right_of_way.zone", w.zone, 0.0, MAX_DISTANCE)


def _validate_driver(c: MergeRampConfig) -> None:
    d = c.driver_distribution
    lo, hi = (math.log10(w) for w in WEIGHT_RANGE)
    for name in ("log10_w1", "log10_w2"):
        object.__setattr__(d, name, _interval(f"driver_distribution.{name}", getattr(d, name), lo, hi))
    object.__setattr__(d, "v_ref", _interval("driver_distribution.v_ref", d.v_ref, *SPEED_RANGE))
    _number("driver_distribution.w3", d.w3, *WEIGHT_RANGE)
    names = [*FAMILY_NAMES, *sorted(PRESETS)]
    if isinstance(c.driver, str) and c.driver not in names:
        raise ConfigError(
            f"driver must be a family ({', '.join(FAMILY_NAMES)}), an IRL preset ({', '.join(sorted(PRESETS))}), "
            f"a dict of IRL weights or a driver object, got {c.driver!r}"
        )
    if c.driver is not None and not (isinstance(c.driver, (str, Mapping, Driver)) or is_driver_object(c.driver)):
        raise ConfigError(
            f"driver must be a family name, an IRL preset or weights, or an object with act(obs, rng), got {c.driver!r}"
        )
    try:
        _ = c.fixed_driver
    except ValueError as err:
        raise ConfigError(f"driver: {err}") from None
