"""SUMO human drivers: a car-following model, its parameters and the junction behaviour.

A :class:`SumoDriver` is what a SUMO vehicle type says of a driver; a
:class:`SumoDriverDistribution` draws them, uniformly over each range, from an episode's
generator, so that a seed names a driver.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from merge_env.sumo.network import CAR_FOLLOWING_MODELS, GAP_ACCEPTANCE

# Each numeric SUMO driver parameter's range: the HDV's acceleration bounds (3 and 5 m/s^2), and
# SUMO's own limits for the rest.
LIMITS = {
    "accel": (0.1, 3.0),
    "decel": (0.1, 5.0),
    "tau": (0.1, 5.0),
    "sigma": (0.0, 1.0),
    "min_gap": (0.0, 20.0),
    "desired_speed": (1.0, 40.0),
    "impatience": (0.0, 1.0),
}


def _is_real(value: Any) -> bool:
    return (
        isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool) and np.isfinite(value)
    )


@dataclass(frozen=True)
class SumoDriver:
    """One SUMO driver.

    Attributes:
        model: car-following model: ``Krauss``, ``IDM`` or ``EIDM``.
        accel: largest acceleration, m/s^2 (at most the HDV's bound, 3).
        decel: comfortable deceleration, m/s^2 (the HDV brakes at most 5).
        tau: desired time headway, s.
        sigma: driver imperfection in [0, 1] (random deviation from the model's speed).
        min_gap: standstill gap to a leader, m.
        desired_speed: the speed it drives at on a free road, m/s.
        timegap_minor: the time gap, s, it needs to a vehicle on the priority road before entering
            the junction from the ramp (SUMO's ``jmTimegapMinor``: gap acceptance), one of
            :data:`~merge_env.sumo.network.GAP_ACCEPTANCE`.
        impatience: in [0, 1]; how far waiting makes it accept to impede a priority vehicle.
    """

    model: str = "Krauss"
    accel: float = 2.6
    decel: float = 4.5
    tau: float = 1.0
    sigma: float = 0.5
    min_gap: float = 2.5
    desired_speed: float = 13.0
    timegap_minor: float = 1.0
    impatience: float = 0.0

    def __post_init__(self) -> None:
        if self.model not in CAR_FOLLOWING_MODELS:
            raise ValueError(f"SUMO driver model must be one of {list(CAR_FOLLOWING_MODELS)}, got {self.model!r}")
        for name, (lo, hi) in LIMITS.items():
            value = getattr(self, name)
            if not (_is_real(value) and lo <= value <= hi):
                raise ValueError(f"SUMO driver {name} must be in [{lo:g}, {hi:g}], got {value!r}")
        if self.timegap_minor not in GAP_ACCEPTANCE:
            raise ValueError(
                f"SUMO driver timegap_minor must be one of {list(GAP_ACCEPTANCE)} s, got {self.timegap_minor!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, value: dict) -> SumoDriver:
        unknown = set(value) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown SUMO driver field(s) {sorted(unknown)}")
        return cls(**value)


@dataclass(frozen=True)
class SumoDriverDistribution:
    """Uniform ranges of each :class:`SumoDriver` parameter; the model and the gap acceptance are
    drawn uniformly from their lists."""

    models: tuple[str, ...] = CAR_FOLLOWING_MODELS
    timegap_minor: tuple[float, ...] = GAP_ACCEPTANCE
    accel: tuple[float, float] = (1.5, 3.0)
    decel: tuple[float, float] = (3.0, 5.0)
    tau: tuple[float, float] = (0.8, 1.6)
    sigma: tuple[float, float] = (0.0, 0.5)
    min_gap: tuple[float, float] = (1.5, 3.0)
    desired_speed: tuple[float, float] = (10.0, 16.0)
    impatience: tuple[float, float] = (0.0, 0.5)

    def __post_init__(self) -> None:
        for name, allowed in (("models", CAR_FOLLOWING_MODELS), ("timegap_minor", GAP_ACCEPTANCE)):
            values = getattr(self, name)
            if not (isinstance(values, (tuple, list)) and values and all(v in allowed for v in values)):
                raise ValueError(
                    f"SumoDriverDistribution.{name} must be a non-empty tuple of {list(allowed)}, got {values!r}"
                )
        for name, (lo, hi) in LIMITS.items():
            pair = getattr(self, name)
            ok = isinstance(pair, (tuple, list)) and len(pair) == 2 and all(map(_is_real, pair))
            if not (ok and lo <= pair[0] <= pair[1] <= hi):
                raise ValueError(
                    f"SumoDriverDistribution.{name} must be a (low, high) pair with {lo:g} <= low <= high <= {hi:g}, "
                    f"got {pair!r}"
                )

    def sample(self, rng: np.random.Generator) -> SumoDriver:
        """One driver from ``rng``: the model and gap acceptance first, then each range in field order."""
        model = self.models[int(rng.integers(len(self.models)))]
        gap = self.timegap_minor[int(rng.integers(len(self.timegap_minor)))]
        values = {f.name: float(rng.uniform(*getattr(self, f.name))) for f in dataclasses.fields(self)[2:]}
        return SumoDriver(model=model, timegap_minor=gap, **values)
