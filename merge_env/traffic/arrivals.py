"""Arrivals on one road: a stream of a given flow with a least headway between vehicles; and
what a vehicle's departure says of its delay.

Headways are ``h_min + Exp(mean 3600 / q - h_min)``, the shifted exponential of traffic-flow
theory for free-flowing arrivals (Poisson arrivals that cannot come closer than ``h_min``), whose
mean is ``3600 / q`` s, so the stream carries ``q`` vehicles an hour.
"""

from __future__ import annotations

import math

import numpy as np

from merge_env.backend import compilable
from merge_env.traffic.config import SECONDS_PER_HOUR


@compilable
def departure_delay(time, t_enter, z_enter, z_end, free_speed):
    """How much longer than at its desired speed ``free_speed`` (m/s) a vehicle that entered at
    ``z_enter`` (m) at ``t_enter`` (s) and leaves past ``z_end`` at ``time`` took, s (floats)."""
    return time - t_enter - (z_end - z_enter) / max(free_speed, 1e-6)


class Arrivals:
    """The arrival times of one road's stream.

    Args:
        flow: vehicles an hour (0: no arrivals).
        min_headway: the least headway, s.
    """

    def __init__(self, flow: float, min_headway: float):
        self.flow, self.min_headway = float(flow), float(min_headway)
        self.next_time = math.inf

    def headways(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` headways, s, drawn with ``rng`` (all infinite for a flow of 0)."""
        if self.flow == 0.0:
            return np.full(n, math.inf)
        return self.min_headway + rng.exponential(SECONDS_PER_HOUR / self.flow - self.min_headway, n)

    def start(self, rng: np.random.Generator) -> None:
        """The first arrival, one headway after time 0."""
        self.next_time = float(self.headways(rng, 1)[0])

    def due(self, time: float) -> bool:
        """Whether a vehicle is due to arrive by ``time`` (s)."""
        return self.next_time <= time

    def arrived(self, rng: np.random.Generator) -> None:
        """The due vehicle has entered: the next one comes a headway after it was due."""
        self.next_time += float(self.headways(rng, 1)[0])
