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
def entry_speed(z_last, v_last, length, min_gap, hdv_brake):
    """The fastest a vehicle may enter a road and still stop its desired gap ``min_gap`` (m) short
    of the rearmost vehicle there, at ``z_last`` (m) and ``v_last`` (m/s), braking at half the
    HDV's bound ``hdv_brake`` (< 0, m/s^2), m/s (floats)."""
    room = max(z_last - length - min_gap, 0.0)
    return math.sqrt(v_last**2 - hdv_brake * room)


@compilable
def entrant(u_cav, u_speed, u_style, penetration, speeds, cap, lows, highs, w3):
    """An arriving vehicle from its uniform draws ``u_cav``, ``u_speed`` and ``u_style`` (three):
    ``(cav, speed, w1, w2, w3, v_ref)``, a CAV with probability ``penetration``, its speed
    drawn from ``speeds`` (low, high; m/s) and at most ``cap``, an HDV's IRL driver from the
    distribution of ``log10 w1, log10 w2, v_ref`` within ``lows`` and ``highs`` (a CAV's all 0).
    ``lo + (hi - lo) u`` is what ``rng.uniform(lo, hi)`` computes from the same draw, bit for bit."""
    cav = u_cav < penetration
    speed = min(speeds[0] + (speeds[1] - speeds[0]) * u_speed, cap)
    if cav:
        return cav, speed, 0.0, 0.0, 0.0, 0.0
    log_w1 = lows[0] + (highs[0] - lows[0]) * u_style[0]
    log_w2 = lows[1] + (highs[1] - lows[1]) * u_style[1]
    v_ref = lows[2] + (highs[2] - lows[2]) * u_style[2]
    return cav, speed, 10.0**log_w1, 10.0**log_w2, w3, v_ref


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
