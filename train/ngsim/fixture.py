"""A small NGSIM I-80 fixture generated from the project's own scenario, in both distributed forms.

The real NGSIM files cannot be fetched at run time, so the tests and the default of
``merge-ramp ngsim`` use this fixture.  Each episode of MergeRamp-v0 (at 10 Hz, the CAV driven by
IDM, the HDV by the IRL driver) becomes one merge on an I-80-like section:

* the HDV is a ramp vehicle (lane 7) that changes into lane 6 over the last 25-45 m before the
  conflict point, then drives on in lane 6: a *merger*;
* the CAV drives in lane 6; it is the merger's lead or lag, whichever side it is on at the merge
  frame, and a third lane-6 vehicle (IDM-free, smooth random acceleration) is put 12-25 m away
  on the other side, so that the merger has both neighbours;
* distractors that must not be taken for mergers or neighbours: a lane-5 vehicle beside the
  merger, in every other episode a lane-6 vehicle 60+ m ahead and, once a period, a ramp vehicle
  that never leaves lane 7.

Positions get white noise (0.3 m longitudinal, 0.15 m lateral) and the recorded speed and
acceleration columns get the larger noise and the +-11.2 ft/s^2 clipping of the real data.  The
episodes are split over two recording periods whose Vehicle_IDs both start at 1, as in the real
data.  Outputs: the two raw files, the CSV with both periods (rows shuffled, a few duplicated,
and some rows of another location, as in the public CSV) and ``fixture.json``, the mergers the
extraction must find.

Regenerate with ``python -m train.ngsim.fixture`` (the shipped files come from its defaults).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import numpy as np

from agents import load_agent
from train.jobs.files import write_json, write_text
from train.ngsim.format import COLUMN, RAW_COLUMNS, format_csv, format_raw
from train.ngsim.tracks import FOOT, FRAME_MS
from train.rollouts import run_episode

FIXTURE_DIR = Path(__file__).parent / "data"
PERIODS = (("trajectories-0400-0415.txt", 1113433135300), ("trajectories-0500-0515.txt", 1113436735300))
CONFLICT_Y = 600 * FOOT  # Local_Y of the scenario's conflict point, m
LANE_WIDTH = 12 * FOOT
GAP_FRAMES = 50  # frames between one episode's end and the next one's start


def lane_centre(lane: int) -> float:
    """Local_X of a lane's centre line, m (lanes 12 ft wide, lane 1 leftmost)."""
    return (lane - 0.5) * LANE_WIDTH


def fixture_files(form: str = "raw") -> list[str]:
    """The shipped fixture's files: the two raw period files (``raw``) or the CSV (``csv``)."""
    if form == "csv":
        return [str(FIXTURE_DIR / "ngsim-fixture.csv")]
    return [str(FIXTURE_DIR / name) for name, _ in PERIODS]


def generate_fixture(out: str | Path = FIXTURE_DIR, mergers_per_period: int = 8, seed: int = 0) -> dict:
    """Write the fixture into ``out`` and return its manifest (also ``out/fixture.json``)."""

    out = Path(out)
    rng = np.random.default_rng(seed)
    env = gym.make("merge_env:MergeRamp-v0", dt=FRAME_MS / 1000.0, max_episode_steps=400)
    cav = load_agent("idm", env=env)
    z_c = env.unwrapped.config.conflict_point
    manifest = {"seed": seed, "periods": [], "mergers": [], "command": "python -m train.ngsim.fixture"}
    tables, episode_seed = [], 0
    for name, t0 in PERIODS:
        vehicles, slot, start, next_id = [], 0, 10, 1
        while slot < mergers_per_period:
            record = run_episode(env, cav, seed=episode_seed)
            episode_seed += 1
            if record.metrics["collision"] or record.states[-1, 3] < z_c + 5.0:
                continue  # a collision, or the HDV still on the ramp at the end: not a merge
            merge, made = _episode_vehicles(
                record.states, z_c, start, next_id, rng, with_stayer=slot == 0, with_far=slot % 2 == 1
            )
            vehicles += made
            next_id = max(v["id"] for v in made) + 1
            manifest["mergers"].append(
                {
                    "period": name,
                    "merge_time_ms": t0 + (start + merge["frame"] - 1) * FRAME_MS,
                    **{k: merge[k] for k in ("ramp_id", "lead_id", "lag_id")},
                    "episode_seed": episode_seed - 1,
                }
            )
            slot += 1
            start += len(record.states) + GAP_FRAMES
        table = _rows(vehicles, t0, rng)
        tables.append(table)
        write_text(out / name, format_raw(table))
        manifest["periods"].append({"file": name, "rows": len(table), "vehicles": len(vehicles)})
    write_text(out / "ngsim-fixture.csv", _csv_text(tables, rng))
    write_json(out / "fixture.json", manifest)
    return manifest


def _episode_vehicles(
    states: np.ndarray,
    z_c: float,
    start: int,
    first_id: int,
    rng: np.random.Generator,
    with_stayer: bool,
    with_far: bool,
):
    """The vehicles of one episode (``states`` of MergeRamp-v0, conflict point ``z_c``) as dicts of
    per-frame arrays, frames from ``start``; and the merger's ids and merge frame."""
    n = len(states)
    offset = CONFLICT_Y - z_c
    y_hdv, v_hdv = states[:, 3] + offset, states[:, 4]
    y_cav, v_cav = states[:, 0] + offset, states[:, 1]
    x6, x7 = lane_centre(6), lane_centre(7)
    length = rng.uniform(25.0, 45.0)
    end = z_c + rng.uniform(-5.0, 5.0)
    s = np.clip((states[:, 3] - (end - length)) / length, 0.0, 1.0)
    x_hdv = x7 + (x6 - x7) * s * s * (3 - 2 * s)  # smoothstep lane change
    lane_hdv = np.where(x_hdv > 0.5 * (x6 + x7), 7, 6)
    merge_frame = int(np.argmax(lane_hdv == 6))
    ids = iter(range(first_id, first_id + 10))
    hdv = {"id": next(ids), "frames": np.arange(n) + start, "x": x_hdv, "y": y_hdv, "v": v_hdv, "lane": lane_hdv}
    cav = {
        "id": next(ids),
        "frames": np.arange(n) + start,
        "x": x6 + _wander(n, rng, 0.1),
        "y": y_cav,
        "v": v_cav,
        "lane": np.full(n, 6),
    }
    cav_ahead = y_cav[merge_frame] > y_hdv[merge_frame]
    side = -1.0 if cav_ahead else 1.0
    third = _free_vehicle(
        next(ids),
        start,
        n,
        merge_frame,
        y_hdv[merge_frame] + side * rng.uniform(12.0, 25.0),
        v_hdv[merge_frame] + rng.uniform(-1.0, 1.0),
        6,
        rng,
    )
    front = max(y_cav[merge_frame], third["y"][merge_frame])
    far = _free_vehicle(next(ids), start, n, merge_frame, front + rng.uniform(60.0, 80.0), v_cav[merge_frame], 6, rng)
    beside = _free_vehicle(
        next(ids), start, n, merge_frame, y_hdv[merge_frame] + rng.uniform(-3.0, 3.0), v_hdv[merge_frame], 5, rng
    )
    around = slice(max(merge_frame - 25, 0), merge_frame + 25)
    made = [hdv, cav, third, _take(beside, around)] + ([far] if with_far else [])
    if with_stayer:
        stayer = _free_vehicle(next(ids), start, n, merge_frame, y_hdv[merge_frame] - 40.0, v_hdv[merge_frame], 7, rng)
        made.append(_take(stayer, slice(0, min(n, 40))))
    lead, lag = (cav, third) if cav_ahead else (third, cav)
    return {"frame": merge_frame, "ramp_id": hdv["id"], "lead_id": lead["id"], "lag_id": lag["id"]}, made


def _wander(n: int, rng: np.random.Generator, scale: float) -> np.ndarray:
    """A slow random drift (an AR(1) process of standard deviation about ``scale``), m."""
    steps = rng.normal(0.0, scale * np.sqrt(1 - 0.95**2), n)
    out = np.empty(n)
    level = rng.normal(0.0, scale)
    for k in range(n):
        level = 0.95 * level + steps[k]
        out[k] = level
    return out


def _free_vehicle(
    vid: int, start: int, n: int, at: int, y_at: float, v_at: float, lane: int, rng: np.random.Generator
) -> dict:
    """A vehicle with a smooth random acceleration that is at ``y_at`` (m) with speed ``v_at``
    (m/s) at frame ``at`` of the episode."""
    dt = FRAME_MS / 1000.0
    accel = _wander(n, rng, 0.3)
    v = np.maximum(v_at + np.cumsum(accel) * dt - np.cumsum(accel)[at] * dt, 0.5)
    y = np.cumsum(v) * dt
    y += y_at - y[at]
    x = lane_centre(lane) + _wander(n, rng, 0.1)
    return {"id": vid, "frames": np.arange(n) + start, "x": x, "y": y, "v": v, "lane": np.full(n, lane)}


def _take(vehicle: dict, rows: slice) -> dict:
    return {k: (v[rows] if isinstance(v, np.ndarray) else v) for k, v in vehicle.items()}


def _rows(vehicles: list[dict], t0: int, rng: np.random.Generator) -> np.ndarray:
    """The raw rows (feet, NGSIM column order) of a period's vehicles, with measurement noise."""
    dt = FRAME_MS / 1000.0
    blocks = []
    for veh in vehicles:
        n = len(veh["frames"])
        accel = np.gradient(veh["v"], dt) if n > 1 else np.zeros(n)
        block = np.zeros((n, len(RAW_COLUMNS)))
        block[:, COLUMN["Vehicle_ID"]] = veh["id"]
        block[:, COLUMN["Frame_ID"]] = veh["frames"]
        block[:, COLUMN["Total_Frames"]] = n
        block[:, COLUMN["Global_Time"]] = t0 + (veh["frames"] - 1) * FRAME_MS
        block[:, COLUMN["Local_X"]] = (veh["x"] + rng.normal(0.0, 0.15, n)) / FOOT
        block[:, COLUMN["Local_Y"]] = (veh["y"] + rng.normal(0.0, 0.3, n)) / FOOT
        block[:, COLUMN["v_Length"]] = round(rng.uniform(13.0, 17.0), 1)
        block[:, COLUMN["v_Width"]] = round(rng.uniform(5.5, 7.0), 1)
        block[:, COLUMN["v_Class"]] = 2
        block[:, COLUMN["v_Vel"]] = np.maximum(veh["v"] / FOOT + rng.normal(0.0, 1.5, n), 0.0)
        block[:, COLUMN["v_Acc"]] = np.clip(accel / FOOT + rng.normal(0.0, 4.0, n), -11.2, 11.2)
        block[:, COLUMN["Lane_ID"]] = veh["lane"]
        blocks.append(block)
    rows = np.concatenate(blocks)
    rows[:, COLUMN["Global_X"]] = 6042000.0 + 0.8 * rows[:, COLUMN["Local_X"]] - 0.6 * rows[:, COLUMN["Local_Y"]]
    rows[:, COLUMN["Global_Y"]] = 2133000.0 + 0.6 * rows[:, COLUMN["Local_X"]] + 0.8 * rows[:, COLUMN["Local_Y"]]
    _set_neighbours(rows)
    return rows[np.lexsort((rows[:, COLUMN["Frame_ID"]], rows[:, COLUMN["Vehicle_ID"]]))]


def _set_neighbours(rows: np.ndarray) -> None:
    """Fill Preceding, Following, Space_Headway (ft) and Time_Headway (s) as NGSIM does: per frame
    and lane, by Local_Y."""
    c = COLUMN
    order = np.lexsort((rows[:, c["Local_Y"]], rows[:, c["Lane_ID"]], rows[:, c["Frame_ID"]]))
    r = rows[order]
    same = (r[1:, c["Frame_ID"]] == r[:-1, c["Frame_ID"]]) & (r[1:, c["Lane_ID"]] == r[:-1, c["Lane_ID"]])
    ahead = np.concatenate([same, [False]])
    behind = np.concatenate([[False], same])
    r[:, c["Preceding"]] = np.where(ahead, np.roll(r[:, c["Vehicle_ID"]], -1), 0)
    r[:, c["Following"]] = np.where(behind, np.roll(r[:, c["Vehicle_ID"]], 1), 0)
    space = np.where(ahead, np.roll(r[:, c["Local_Y"]], -1) - r[:, c["Local_Y"]], 0.0)
    r[:, c["Space_Headway"]] = space
    speed = r[:, c["v_Vel"]]
    r[:, c["Time_Headway"]] = np.where(
        ahead, np.divide(space, speed, out=np.full(len(r), 9999.99), where=speed > 0), 0.0
    )
    rows[order] = r


def _csv_text(tables: list[np.ndarray], rng: np.random.Generator) -> str:
    """Both periods as the public CSV has them: one file, rows out of order, a few duplicated, and
    rows of another location that reuse the same Vehicle_IDs."""
    rows = np.concatenate(tables)
    locations = ["i-80"] * len(rows)
    other = tables[0][tables[0][:, COLUMN["Vehicle_ID"]] == 1][:30]
    duplicates = rows[rng.choice(len(rows), 3, replace=False)]
    rows = np.concatenate([rows, other, duplicates])
    locations += ["us-101"] * len(other) + ["i-80"] * len(duplicates)
    order = rng.permutation(len(rows))
    return format_csv(rows[order], [locations[i] for i in order])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(FIXTURE_DIR), help=f"output directory (default: {FIXTURE_DIR})")
    parser.add_argument(
        "--mergers-per-period", type=int, default=8, help="merges in each of the two periods (default: 8)"
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    manifest = generate_fixture(args.out, args.mergers_per_period, args.seed)
    print(f"{len(manifest['mergers'])} mergers in {len(manifest['periods'])} periods written to {args.out}")


if __name__ == "__main__":
    main()
