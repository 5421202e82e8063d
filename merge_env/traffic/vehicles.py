"""The vehicles on the roads: fixed-capacity arrays, a slot per vehicle, the ego CAV in slot 0."""

from __future__ import annotations

import numpy as np

MAIN, RAMP = 0, 1
"""The roads, as ``Vehicles.road`` holds them."""


def vehicle_arrays(shape: tuple, capacity: int) -> dict[str, np.ndarray]:
    """Empty :class:`Vehicles` fields for ``shape`` groups of ``capacity`` slots each (a vector
    env's episodes: ``shape = (num_envs,)``), slots last (``driver``: ``shape + (4, capacity)``)."""
    slots = (*shape, capacity)
    return {
        "alive": np.zeros(slots, bool),
        "road": np.zeros(slots, np.int64),
        "cav": np.zeros(slots, bool),
        "z": np.zeros(slots),
        "v": np.zeros(slots),
        "u": np.zeros(slots),
        "driver": np.zeros((*shape, 4, capacity)),
        "t_enter": np.zeros(slots),
        "z_enter": np.zeros(slots),
        "crossed": np.zeros(slots, bool),
        "ident": np.full(slots, -1, np.int64),
    }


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

    Args:
        capacity: how many slots.
        arrays: the fields' arrays to work in (one group of :func:`vehicle_arrays`, such as a
            row of a vector env's); new empty ones if ``None``.
    """

    def __init__(self, capacity: int, arrays: dict[str, np.ndarray] | None = None):
        self.capacity = capacity
        for name, array in (arrays or vehicle_arrays((), capacity)).items():
            setattr(self, name, array)
        self.count = 0

    def as_rows(self) -> dict[str, np.ndarray]:
        """The fields as one group of :func:`vehicle_arrays` (views with a leading axis of 1)."""
        return {name: getattr(self, name)[None] for name in vehicle_arrays((), 1)}

    def add(self, road: int, cav: bool, z: float, v: float, driver, time: float) -> int | None:
        """Put a vehicle in a free slot; its slot, or ``None`` when every slot is taken."""
        i = int(np.argmin(self.alive))  # the first free slot, if any
        if self.alive[i]:
            return None
        self.alive[i], self.road[i], self.cav[i] = True, road, cav
        self.z[i], self.v[i], self.u[i] = z, v, 0.0
        self.driver[:, i] = driver
        self.t_enter[i], self.z_enter[i] = time, z
        self.crossed[i] = False
        self.ident[i] = self.count
        self.count += 1
        return i

    def rearmost(self, road: int) -> int | None:
        """The slot of the rearmost vehicle on ``road`` (the first of equals; ``None``: it is empty)."""
        on = np.flatnonzero(self.alive & (self.road == road))
        return int(on[np.argmin(self.z[on])]) if len(on) else None

    def last_on(self, road: int) -> float:
        """Position of the rearmost vehicle on ``road``, m (``inf`` on an empty road)."""
        last = self.rearmost(road)
        return np.inf if last is None else float(self.z[last])
