"""The vehicles on the roads: fixed-capacity arrays, a slot per vehicle, the ego CAV in slot 0."""

from __future__ import annotations

import numpy as np

MAIN, RAMP = 0, 1
"""The roads, as ``Vehicles.road`` holds them."""


class Vehicles:
    """State of up to ``capacity`` vehicles (float64 arrays unless stated; SI units).

    Attributes:
        alive: bool, the slot holds a vehicle on the roads.
        road: :data:`MAIN` or :data:`RAMP`.
        cav: bool, a CAV (else an HDV).
        z, v, u: position (m from the start of the control zone), speed, and the acceleration
            applied in the last step (0 on arrival).
        driver: (4, capacity) IRL weights ``w1, w2, w3, v_ref`` of each HDV.
        t_enter, z_enter: when and where each vehicle entered, s and m.
        crossed: bool, past the conflict point.
        ident: int, a number per vehicle of the episode, in order of arrival.
    """

    def __init__(self, capacity: int):
        self.capacity = capacity
        self.alive = np.zeros(capacity, bool)
        self.road = np.zeros(capacity, np.int64)
        self.cav = np.zeros(capacity, bool)
        self.z, self.v, self.u = np.zeros(capacity), np.zeros(capacity), np.zeros(capacity)
        self.driver = np.zeros((4, capacity))
        self.t_enter, self.z_enter = np.zeros(capacity), np.zeros(capacity)
        self.crossed = np.zeros(capacity, bool)
        self.ident = np.full(capacity, -1, np.int64)
        self.count = 0

    def add(self, road: int, cav: bool, z: float, v: float, driver, time: float) -> int | None:
        """Put a vehicle in a free slot; its slot, or ``None`` when every slot is taken."""
        free = np.flatnonzero(~self.alive)
        if len(free) == 0:
            return None
        i = int(free[0])
        self.alive[i], self.road[i], self.cav[i] = True, road, cav
        self.z[i], self.v[i], self.u[i] = z, v, 0.0
        self.driver[:, i] = driver
        self.t_enter[i], self.z_enter[i] = time, z
        self.crossed[i] = False
        self.ident[i] = self.count
        self.count += 1
        return i

    def last_on(self, road: int) -> float:
        """Position of the rearmost vehicle on ``road``, m (``inf`` on an empty road)."""
        on = self.alive & (self.road == road)
        return float(self.z[on].min()) if on.any() else np.inf
