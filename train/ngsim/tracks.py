"""NGSIM rows turned into clean vehicle tracks: SI units, sorted, de-duplicated, on a 10 Hz grid, smoothed.

A *track* is one vehicle in one recording period: rows of the same group and Vehicle_ID, cut
wherever Global_Time jumps by more than :data:`MAX_GAP_MS` (the CSV reuses Vehicle_IDs in
every period).  Rows with the same (group, Vehicle_ID, Global_Time) are duplicates: the first is
kept.  Shorter gaps are filled by linear interpolation so that every track is on the 100 ms grid.

Smoothing follows the symmetric exponential moving average of Thiemann, Treiber and Kesting
("Estimating acceleration and lane-changing dynamics from NGSIM trajectory data", TRR 2088, 2008):
positions are smoothed over ``T_x = 0.5 s``; speed is the central difference of the smoothed
longitudinal position, smoothed over ``T_v = 1 s``; acceleration is the central difference of that
speed, smoothed over ``T_a = 1 s``.  The recorded ``v_Vel`` and ``v_Acc`` columns, which are
known to be inconsistent with the positions, are kept only for reference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from train.ngsim.format import COLUMN, RawTable, read_ngsim

FOOT = 0.3048  # m
FRAME_MS = 100  # NGSIM's 10 Hz
MAX_GAP_MS = 1000  # a longer gap in a vehicle's rows starts a new track
SMOOTHING = {"position": 0.5, "speed": 1.0, "acceleration": 1.0}  # T_x, T_v, T_a of Thiemann et al., s


@dataclass
class Tracks:
    """Cleaned NGSIM data, one row per (track, 100 ms frame), sorted by track then time.

    Per row: ``track`` (index into the per-track arrays), ``time_ms`` (Global_Time), ``lane``
    (Lane_ID), ``x`` lateral and ``y`` longitudinal position (m, smoothed; Local_X, Local_Y),
    ``v`` speed (m/s) and ``a`` acceleration (m/s^2), both from the smoothed positions, and the
    recorded ``v_recorded`` (m/s) and ``a_recorded`` (m/s^2).

    Per track: ``vehicle_id``, ``group`` (index into ``group_names``) and ``start``/``stop``
    (its rows are ``start[k]:stop[k]``).

    ``report`` counts what cleaning did: rows read, duplicates dropped, frames filled.
    """

    track: np.ndarray
    time_ms: np.ndarray
    lane: np.ndarray
    x: np.ndarray
    y: np.ndarray
    v: np.ndarray
    a: np.ndarray
    v_recorded: np.ndarray
    a_recorded: np.ndarray
    vehicle_id: np.ndarray
    group: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    group_names: list[str]
    report: dict

    def __len__(self) -> int:
        return len(self.vehicle_id)

    def rows(self, k: int) -> slice:
        """The rows of track ``k``."""
        return slice(int(self.start[k]), int(self.stop[k]))


def load_tracks(paths: Sequence[str | Path], location: str | None = "i-80") -> Tracks:
    """Read NGSIM files of either form (see :func:`train.ngsim.format.read_ngsim`) and clean them."""
    if not paths:
        raise ValueError("no NGSIM files given")
    return clean(RawTable.concatenate([read_ngsim(p, location) for p in paths]))


def clean(table: RawTable) -> Tracks:
    """SI units, sorting, de-duplication, gap filling and smoothing of ``table``'s rows."""
    v = table.values
    if len(v) == 0:
        raise ValueError(f"no NGSIM rows in {', '.join(table.group_names) or 'the input'} (wrong --location?)")
    vehicle = v[:, COLUMN["Vehicle_ID"]].astype(np.int64)
    time_ms = v[:, COLUMN["Global_Time"]].astype(np.int64)
    order = np.lexsort((time_ms, vehicle, table.group))
    group, vehicle, time_ms, v = table.group[order], vehicle[order], time_ms[order], v[order]
    same = (group[1:] == group[:-1]) & (vehicle[1:] == vehicle[:-1])
    duplicate = np.concatenate([[False], same & (time_ms[1:] == time_ms[:-1])])
    keep = ~duplicate
    group, vehicle, time_ms, v = group[keep], vehicle[keep], time_ms[keep], v[keep]
    same = (group[1:] == group[:-1]) & (vehicle[1:] == vehicle[:-1])
    new_track = np.concatenate([[True], ~same | (np.diff(time_ms) > MAX_GAP_MS)])
    track = np.cumsum(new_track) - 1
    columns = {
        "lane": v[:, COLUMN["Lane_ID"]],
        "x": v[:, COLUMN["Local_X"]] * FOOT,
        "y": v[:, COLUMN["Local_Y"]] * FOOT,
        "v_recorded": v[:, COLUMN["v_Vel"]] * FOOT,
        "a_recorded": v[:, COLUMN["v_Acc"]] * FOOT,
    }
    track, time_ms, columns, filled = _fill_gaps(track, time_ms, columns)
    starts = np.flatnonzero(np.concatenate([[True], track[1:] != track[:-1]]))
    dt = FRAME_MS / 1000.0
    x = smooth(columns["x"], track, SMOOTHING["position"] / dt)
    y = smooth(columns["y"], track, SMOOTHING["position"] / dt)
    speed = smooth(central_difference(y, track, dt), track, SMOOTHING["speed"] / dt)
    accel = smooth(central_difference(speed, track, dt), track, SMOOTHING["acceleration"] / dt)
    report = {
        "rows_read": len(table.values),
        "duplicates_dropped": int(duplicate.sum()),
        "frames_filled": int(filled),
        "tracks": len(starts),
        "groups": len(table.group_names),
    }
    return Tracks(
        track=track,
        time_ms=time_ms,
        lane=np.round(columns["lane"]).astype(int),
        x=x,
        y=y,
        v=speed,
        a=accel,
        v_recorded=columns["v_recorded"],
        a_recorded=columns["a_recorded"],
        vehicle_id=vehicle[new_track],
        group=group[new_track],
        start=starts,
        stop=np.append(starts[1:], len(track)),
        group_names=list(table.group_names),
        report=report,
    )


def _fill_gaps(track: np.ndarray, time_ms: np.ndarray, columns: dict[str, np.ndarray]):
    """Put every track on the 100 ms grid, interpolating the missing frames linearly (lanes: the
    last seen)."""
    same = track[1:] == track[:-1]
    gap = same & (np.diff(time_ms) != FRAME_MS)
    if not gap.any():
        return track, time_ms, columns, 0
    starts = np.flatnonzero(np.concatenate([[True], ~same]))
    stops = np.append(starts[1:], len(track))
    new_track, new_time, new_columns = [], [], {k: [] for k in columns}
    for _k, (a, b) in enumerate(zip(starts, stops)):
        t = time_ms[a:b]
        grid = np.arange(t[0], t[-1] + 1, FRAME_MS)
        new_track.append(np.full(len(grid), track[a]))
        new_time.append(grid)
        for name, col in columns.items():
            if name == "lane":
                new_columns[name].append(col[a:b][np.searchsorted(t, grid, side="right") - 1])
            else:
                new_columns[name].append(np.interp(grid, t, col[a:b]))
    track = np.concatenate(new_track)
    return (
        track,
        np.concatenate(new_time),
        {k: np.concatenate(v) for k, v in new_columns.items()},
        len(track) - len(time_ms),
    )


def smooth(values: np.ndarray, track: np.ndarray, width: float) -> np.ndarray:
    """The symmetric exponential moving average of ``values`` within each track.

    Row ``i`` becomes ``sum_k values[k] exp(-|i-k|/width) / sum_k exp(-|i-k|/width)`` over
    ``|i-k| <= min(3 width, distance of i to its track's ends)``: the window shrinks towards a
    track's ends so that it stays symmetric, which keeps a trend (a moving car's position)
    unbiased.
    """
    n = len(values)
    if n == 0:
        return values.copy()
    half = int(np.ceil(3 * width))
    index = np.arange(n)
    first = np.flatnonzero(np.concatenate([[True], track[1:] != track[:-1]]))
    start = first[np.searchsorted(first, index, side="right") - 1]
    stop = np.append(first[1:], n)[np.searchsorted(first, index, side="right") - 1] - 1
    reach = np.minimum(half, np.minimum(index - start, stop - index))
    out = np.empty(n)
    offsets = np.arange(-half, half + 1)
    kernel = np.exp(-np.abs(offsets) / width)
    for lo in range(0, n, 65536):  # bounded memory on a full NGSIM file
        rows = index[lo : lo + 65536]
        inside = np.abs(offsets) <= reach[rows, None]
        cols = np.clip(rows[:, None] + offsets, 0, n - 1)
        weight = kernel * inside
        out[rows] = (values[cols] * weight).sum(1) / weight.sum(1)
    return out


def central_difference(values: np.ndarray, track: np.ndarray, dt: float) -> np.ndarray:
    """d values / dt within each track: central differences, one-sided at a track's ends (zero for
    a track of one row)."""
    n = len(values)
    prev = np.arange(n) - 1
    nxt = np.arange(n) + 1
    prev_ok = np.concatenate([[False], track[1:] == track[:-1]])
    next_ok = np.concatenate([track[1:] == track[:-1], [False]])
    lo = np.where(prev_ok, prev, np.arange(n))
    hi = np.where(next_ok, np.minimum(nxt, n - 1), np.arange(n))
    span = (hi - lo) * dt
    return np.divide(values[hi] - values[lo], span, out=np.zeros(n), where=span > 0)
