"""Merging vehicles in NGSIM tracks, with the two main-lane vehicles each one merges between.

On I-80 the on-ramp is lane 7 (docs/specification.md, section 9).  A *merger* is a track that starts in the
ramp lane and ends in the target lane (6).  Its *merge frame* is its first frame in the target
lane; at that frame its *lead* is the nearest target-lane vehicle ahead of it (larger Local_Y)
and its *lag* the nearest one behind.  The sequence is every frame at which all three vehicles
are recorded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train.ngsim.tracks import FRAME_MS, Tracks

RAMP_LANE = 7
TARGET_LANE = 6
MIN_FRAMES = 20  # 2 s: shorter sequences give the GRU nothing to learn from

INPUT_NAMES = ("y_ramp", "v_ramp", "a_ramp", "y_lead", "v_lead", "a_lead", "y_lag", "v_lag", "a_lag")


@dataclass
class Merger:
    """One merging vehicle's synchronised 10 Hz sequence.

    Attributes:
        group: the recording (a name of :attr:`Tracks.group_names`).
        ramp_id, lead_id, lag_id: Vehicle_IDs of the merging vehicle and its neighbours.
        merge_time_ms: Global_Time of the merge frame.
        time_ms: (T,) Global_Time of each frame.
        inputs: (T, 9) longitudinal position (m), speed (m/s) and acceleration (m/s^2) of the ramp
            vehicle, the lead and the lag, in :data:`INPUT_NAMES` order.
        lateral, longitudinal: (T,) the ramp vehicle's Local_X and Local_Y, m.
    """

    group: str
    ramp_id: int
    lead_id: int
    lag_id: int
    merge_time_ms: int
    time_ms: np.ndarray
    inputs: np.ndarray
    lateral: np.ndarray
    longitudinal: np.ndarray

    @property
    def key(self) -> tuple[str, int, int]:
        """Identifies the merger across runs: (group, ramp Vehicle_ID, merge time)."""
        return (self.group, self.ramp_id, self.merge_time_ms)


def find_mergers(
    tracks: Tracks,
    ramp_lane: int = RAMP_LANE,
    target_lane: int = TARGET_LANE,
    min_frames: int = MIN_FRAMES,
    counts: dict | None = None,
) -> list[Merger]:
    """Every merger of ``tracks`` with a lead and a lag and at least ``min_frames`` common frames,
    in the order of (group, merge time, Vehicle_ID).

    ``counts``, if given, receives how many tracks went from ``ramp_lane`` to ``target_lane``
    (``candidates``) and how many of those were left out for want of a lead or a lag
    (``without_neighbours``) or of common frames (``too_short``): on real data, a check that the
    lane numbers and the recorded section suit the search.
    """
    first_lane = tracks.lane[tracks.start]
    last_lane = tracks.lane[tracks.stop - 1]
    candidates = np.flatnonzero((first_lane == ramp_lane) & (last_lane == target_lane))
    in_lane = _FrameIndex(tracks, target_lane)
    found, lonely = [], 0
    for k in candidates:
        rows = tracks.rows(k)
        at = rows.start + int(np.argmax(tracks.lane[rows] == target_lane))
        lead, lag = _neighbours(tracks, k, at, in_lane)
        if lead is None or lag is None:
            lonely += 1
            continue
        merger = _sequence(tracks, k, lead, lag, int(tracks.time_ms[at]))
        if merger is not None and len(merger.time_ms) >= min_frames:
            found.append(merger)
    if counts is not None:
        counts.update(
            candidates=len(candidates), without_neighbours=lonely, too_short=len(candidates) - lonely - len(found)
        )
    return sorted(found, key=lambda m: (m.group, m.merge_time_ms, m.ramp_id))


class _FrameIndex:
    """The rows in one lane, sorted by (recording, Global_Time): a frame's rows in that lane are
    found by binary search instead of a scan of every row."""

    def __init__(self, tracks: Tracks, lane: int):
        self.rows = np.flatnonzero(tracks.lane == lane)
        key = self._key(tracks.group[tracks.track[self.rows]], tracks.time_ms[self.rows])
        order = np.argsort(key, kind="stable")
        self.rows, self.keys = self.rows[order], key[order]

    @staticmethod
    def _key(group, time_ms):
        return np.asarray(group, np.int64) * 10**13 + np.asarray(time_ms, np.int64)  # Global_Time < 1e13 ms

    def at(self, group: int, time_ms: int) -> np.ndarray:
        key = self._key(group, time_ms)
        return self.rows[np.searchsorted(self.keys, key, "left") : np.searchsorted(self.keys, key, "right")]


def _neighbours(tracks: Tracks, k: int, row: int, in_lane: _FrameIndex) -> tuple[int | None, int | None]:
    """Tracks of the nearest vehicles of ``in_lane``'s lane ahead of and behind track ``k`` at ``row``'s frame."""
    others = in_lane.at(tracks.group[k], tracks.time_ms[row])
    others = others[tracks.track[others] != k]
    gap = tracks.y[others] - tracks.y[row]
    ahead, behind = others[gap > 0], others[gap <= 0]
    lead = int(tracks.track[ahead[np.argmin(gap[gap > 0])]]) if len(ahead) else None
    lag = int(tracks.track[behind[np.argmax(gap[gap <= 0])]]) if len(behind) else None
    return lead, lag


def _sequence(tracks: Tracks, ramp: int, lead: int, lag: int, merge_time_ms: int) -> Merger | None:
    """The frames the three tracks share (each track is on the 100 ms grid, so they are an interval)."""
    spans = [tracks.rows(k) for k in (ramp, lead, lag)]
    t0 = max(tracks.time_ms[s.start] for s in spans)
    t1 = min(tracks.time_ms[s.stop - 1] for s in spans)
    if t1 < t0:
        return None
    picks = [s.start + np.searchsorted(tracks.time_ms[s], np.arange(t0, t1 + 1, FRAME_MS)) for s in spans]
    inputs = np.stack([col[p] for p in picks for col in (tracks.y, tracks.v, tracks.a)], axis=1)
    ramp_rows = picks[0]
    return Merger(
        group=tracks.group_names[tracks.group[ramp]],
        ramp_id=int(tracks.vehicle_id[ramp]),
        lead_id=int(tracks.vehicle_id[lead]),
        lag_id=int(tracks.vehicle_id[lag]),
        merge_time_ms=merge_time_ms,
        time_ms=tracks.time_ms[ramp_rows],
        inputs=inputs,
        lateral=tracks.x[ramp_rows],
        longitudinal=tracks.y[ramp_rows],
    )
