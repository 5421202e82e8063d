"""MergeRampTraffic-v0's settings: the pair scenario's config plus the streams and their drivers."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from merge_env.config import ConfigError, MergeRampConfig, _construct, _number, make_config

SECONDS_PER_HOUR = 3600.0


@dataclass(frozen=True)
class FollowConfig:
    """The car-following feature of the IRL driver with a leader (docs/specification.md, "Traffic").

    Attributes:
        weight: ``w4``, the feature's weight at the paper's ``w3 = 1e3``; m^-2.
        time_headway: ``T``, s: the desired gap grows by ``T v``.
        min_gap: ``s0``, m: the desired gap at a standstill.
        vehicle_length: ``L``, m: bumper to bumper, and the least spacing before vehicles touch.
    """

    weight: float = 1e4
    time_headway: float = 1.0
    min_gap: float = 2.0
    vehicle_length: float = 5.0


@dataclass(frozen=True)
class TrafficConfig:
    """Streams of vehicles on both roads of the scenario ``scenario``.

    Attributes:
        scenario: the roads, bounds, metrics and reward of MergeRamp-v0 (a config or its fields);
            its ``max_episode_steps`` is the episode's duration.
        q_main: arrivals on the main road, vehicles an hour (0: none but the ego CAV).
        q_ramp: arrivals on the ramp, vehicles an hour (0: none but the first HDV).
        min_headway: the least time between two arrivals on one road, s; headways are that plus
            an exponential wait (a shifted exponential), so arrivals average ``q``.
        penetration: the share of arriving vehicles that are CAVs, in [0, 1].
        k_nearest: how many of the other vehicles the observation describes.
        max_vehicles: how many may be on the roads at once, the ego included.
        follow: the IRL driver's car-following feature.
    """

    scenario: MergeRampConfig | Mapping[str, Any] = field(default_factory=MergeRampConfig)
    q_main: float = 1200.0
    q_ramp: float = 600.0
    min_headway: float = 1.0
    penetration: float = 0.0
    k_nearest: int = 6
    max_vehicles: int = 64
    follow: FollowConfig | Mapping[str, Any] = field(default_factory=FollowConfig)

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenario", make_config(self.scenario))
        if isinstance(self.follow, Mapping):
            object.__setattr__(self, "follow", _construct(FollowConfig, dict(self.follow)))
        elif not isinstance(self.follow, FollowConfig):
            raise ConfigError(f"follow must be a FollowConfig or a dict, got {type(self.follow).__name__}")
        _number("min_headway", self.min_headway, 0.0, 3600.0, lo_open=True)
        for name in ("q_main", "q_ramp"):
            q = _number(name, getattr(self, name), 0.0, 36000.0)
            if q > 0.0 and SECONDS_PER_HOUR / q <= self.min_headway:
                raise ConfigError(
                    f"{name} = {q:g} vehicles an hour leaves a mean headway of {SECONDS_PER_HOUR / q:g} s, "
                    f"not above min_headway = {self.min_headway:g} s"
                )
        _number("penetration", self.penetration, 0.0, 1.0)
        for name, lo in (("k_nearest", 0), ("max_vehicles", 2)):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and lo <= value <= 10_000):
                raise ConfigError(f"{name} must be an integer in [{lo}, 10000], got {value!r}")
        f = self.follow
        _number("follow.weight", f.weight, 0.0, 1e12)
        _number("follow.time_headway", f.time_headway, 0.0, 100.0)
        _number("follow.min_gap", f.min_gap, 0.0, 1e3)
        _number("follow.vehicle_length", f.vehicle_length, 0.0, 1e3)

    @property
    def duration(self) -> float:
        """The episode's length, s."""
        return self.scenario.max_episode_steps * self.scenario.dt


def make_traffic_config(config: TrafficConfig | Mapping[str, Any] | None = None, **overrides: Any) -> TrafficConfig:
    """A validated traffic config from an existing one or a dict, with keyword overrides."""
    if config is None:
        config = TrafficConfig()
    elif isinstance(config, Mapping):
        config = _construct(TrafficConfig, dict(config))
    elif not isinstance(config, TrafficConfig):
        raise ConfigError(f"config must be a TrafficConfig or a dict, got {type(config).__name__}")
    return dataclasses.replace(config, **overrides) if overrides else config
