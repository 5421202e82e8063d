"""NGSIM loading speed, side by side in one process: numpy's parser alone, then reading and cleaning.

    python benchmarks/ngsim_loading.py [--rows 1200000]

Builds a raw file of about ``--rows`` rows (the shipped fixture's first period, tiled with fresh
Vehicle_IDs; a real I-80 period file has about 1.2 M) and its CSV form in a temporary directory,
then times ``np.loadtxt`` on the raw file (the reference: parsing only), :func:`read_raw`,
:func:`read_csv`, and :func:`load_tracks` (reading plus sorting, de-duplication, gap filling
and smoothing) with :func:`find_mergers`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from train.ngsim.fixture import fixture_files
from train.ngsim.format import COLUMN, format_csv, format_raw, read_csv, read_raw
from train.ngsim.mergers import find_mergers
from train.ngsim.tracks import load_tracks


def timed(fn) -> tuple[float, object]:
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1_200_000, help="rows of the tiled raw file (default: 1200000)")
    args = parser.parse_args()
    period = read_raw(fixture_files("raw")[0]).values
    copies = max(1, args.rows // len(period))
    blocks = []
    for k in range(copies):
        block = period.copy()
        block[:, COLUMN["Vehicle_ID"]] += k * 10_000
        block[:, COLUMN["Global_Time"]] += k * 3_600_000  # a period of its own, so merges do not overlap
        blocks.append(block)
    rows = np.concatenate(blocks)
    with tempfile.TemporaryDirectory() as tmp:
        raw, csv = Path(tmp) / "big.txt", Path(tmp) / "big.csv"
        raw.write_text(format_raw(rows))
        csv.write_text(format_csv(rows, ["i-80"] * len(rows)))
        ref, _ = timed(lambda: np.loadtxt(raw, ndmin=2))
        t_raw, _ = timed(lambda: read_raw(raw))
        t_csv, _ = timed(lambda: read_csv(csv))
        t_tracks, tracks = timed(lambda: load_tracks([raw]))
        t_find, mergers = timed(lambda: find_mergers(tracks))
    print(f"{len(rows)} rows, {len(tracks)} tracks, {len(mergers)} mergers")
    print(f"{'step':34s} {'seconds':>8s} {'x np.loadtxt':>13s}")
    for name, t in (
        ("np.loadtxt (reference)", ref),
        ("read_raw", t_raw),
        ("read_csv", t_csv),
        ("load_tracks (read + clean)", t_tracks),
        ("find_mergers", t_find),
    ):
        print(f"{name:34s} {t:8.2f} {t / ref:13.2f}")


if __name__ == "__main__":
    main()
