"""Reading and writing the two forms the public NGSIM trajectory data is distributed in.

The columns are those of docs/specification.md, section 9.

* **raw**: the per-period text files (``trajectories-0400-0415.txt`` ...): whitespace-separated,
  no header, the 18 columns of :data:`RAW_COLUMNS`; one file is one recording period.
* **CSV**: the single ``Next_Generation_Simulation__NGSIM__Vehicle_Trajectories_and_Supporting_Data.csv``:
  a header, the columns of :data:`CSV_COLUMNS` (the raw ones plus zone and location fields), every
  location and period together, so Vehicle_IDs repeat.

Both readers return a :class:`RawTable` in the files' own units (feet, seconds, milliseconds); the
conversion to SI and the cleaning live in :mod:`train.ngsim.tracks`.  A malformed row raises
:class:`NGSIMFormatError` naming the file, the line and what is wrong.
"""

from __future__ import annotations

import csv
from array import array
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from merge_env.files import check_regular_file

RAW_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_Length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
)
CSV_COLUMNS = (
    "Vehicle_ID",
    "Frame_ID",
    "Total_Frames",
    "Global_Time",
    "Local_X",
    "Local_Y",
    "Global_X",
    "Global_Y",
    "v_length",
    "v_Width",
    "v_Class",
    "v_Vel",
    "v_Acc",
    "Lane_ID",
    "O_Zone",
    "D_Zone",
    "Int_ID",
    "Section_ID",
    "Direction",
    "Movement",
    "Preceding",
    "Following",
    "Space_Headway",
    "Time_Headway",
    "Location",
)
COLUMN = {name: i for i, name in enumerate(RAW_COLUMNS)}


class NGSIMFormatError(ValueError):
    """A file is not NGSIM trajectory data, or one of its rows is malformed (the message names both)."""


@dataclass
class RawTable:
    """Rows of one or more NGSIM files, in the files' units.

    Attributes:
        values: (n, 18) float64 in :data:`RAW_COLUMNS` order.
        group: (n,) int, which recording a row belongs to: one per raw file, one per (file,
            location) of a CSV.  Vehicle_IDs and Frame_IDs are only unique within a group (and,
            in the CSV, within a period, told apart by Global_Time).
        group_names: the name of each group (``file`` or ``file:location``).
    """

    values: np.ndarray
    group: np.ndarray
    group_names: list[str]

    def column(self, name: str) -> np.ndarray:
        return self.values[:, COLUMN[name]]

    @staticmethod
    def concatenate(tables: list[RawTable]) -> RawTable:
        offsets = np.cumsum([0] + [len(t.group_names) for t in tables])[:-1]
        return RawTable(
            values=np.concatenate([t.values for t in tables]).reshape(-1, len(RAW_COLUMNS)),
            group=np.concatenate([t.group + o for t, o in zip(tables, offsets)]).astype(int),
            group_names=[name for t in tables for name in t.group_names],
        )


# The Location values of the NGSIM CSV.
NGSIM_LOCATIONS = ("i-80", "us-101", "lankershim", "peachtree")


def read_ngsim(path: str | Path, location: str | None = "i-80") -> RawTable:
    """Read a raw NGSIM file or the NGSIM CSV (told apart by a ``Vehicle_ID`` header line).

    Args:
        path: the file.
        location: for the CSV, keep the rows of this ``Location`` only (case-insensitive;
            ``None`` keeps every location, one group each).  Raw files have no location column.
    """
    path = Path(path)
    check_regular_file(path, NGSIMFormatError)
    try:
        with open(path, newline="") as f:
            first = f.readline(4096)
    except OSError as err:
        raise NGSIMFormatError(f"{path}: cannot read ({err.strerror})") from None
    if first.lstrip().lower().startswith("vehicle_id"):
        return read_csv(path, location)
    return read_raw(path)


def read_raw(path: str | Path) -> RawTable:
    """Read a raw, 18-column NGSIM text file."""
    path = Path(path)
    try:
        values = np.loadtxt(path, dtype=np.float64, ndmin=2)  # the C parser: seconds for a period's file
    except ValueError:
        values = None
    if values is None or values.shape[1] != len(RAW_COLUMNS):
        _raise_first_bad_raw(path)
    group = np.zeros(len(values), int)  # a raw file is one recording
    return _checked(path, RawTable(values, group, [str(path)]), lambda row: _raw_line(path, row))


def read_csv(path: str | Path, location: str | None = "i-80") -> RawTable:
    """Read the NGSIM CSV, keeping the rows of ``location`` (``None``: all, one group per location)."""
    path = Path(path)
    wanted = None if location is None else location.strip().lower()
    values, lines, locations = array("d"), array("q"), []
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = [h.strip().lower() for h in next(reader, [])]
        missing = [c for c in _CSV_REQUIRED if c.lower() not in header]
        if missing:
            raise NGSIMFormatError(f"{path}:1: not the NGSIM CSV, missing columns {missing}")
        take = [header.index(_CSV_NAME.get(c, c).lower()) for c in RAW_COLUMNS]
        where = header.index("location")
        rows = tqdm(reader, desc=f"reading {path.name}", unit=" rows", unit_scale=True, disable=None, mininterval=1.0)
        for number, fields in enumerate(rows, start=2):  # the full CSV: about 11.8 M rows, a minute or two
            if not fields:
                continue
            if len(fields) != len(header):
                raise NGSIMFormatError(f"{path}:{number}: expected {len(header)} fields, found {len(fields)}")
            loc = fields[where].strip().lower()
            if wanted is not None and loc != wanted:
                continue
            values.extend(_numbers(path, number, [fields[i] for i in take]))
            lines.append(number)
            locations.append(loc)
    names = sorted(set(locations))
    group = np.searchsorted(np.array(names, dtype=object), np.array(locations, dtype=object)).astype(int)
    table = RawTable(
        np.frombuffer(values, dtype=np.float64).reshape(-1, len(RAW_COLUMNS)).copy(),
        group,
        [f"{path}:{n}" for n in names],
    )
    return _checked(path, table, lambda row: int(lines[row]))


_ZONE_COLUMNS = ("O_Zone", "D_Zone", "Int_ID", "Section_ID", "Direction", "Movement")
_CSV_REQUIRED = [c for c in CSV_COLUMNS if c not in _ZONE_COLUMNS]
_CSV_NAME = {"v_Length": "v_length"}  # the CSV spells this one column differently


def _numbers(path: Path, number: int, fields: list[str]) -> list[float]:
    try:
        return [float(x.replace(",", "")) for x in fields]  # some exports write thousands separators
    except ValueError:
        for name, text in zip(RAW_COLUMNS, fields):
            try:
                float(text.replace(",", ""))
            except ValueError:
                raise NGSIMFormatError(f"{path}:{number}: {name} is not a number: {text!r}") from None
        raise


def _raise_first_bad_raw(path: Path) -> None:
    with open(path) as f:
        for number, line in enumerate(f, start=1):
            fields = line.split()
            if not fields:
                continue
            if len(fields) != len(RAW_COLUMNS):
                raise NGSIMFormatError(
                    f"{path}:{number}: expected {len(RAW_COLUMNS)} columns, found {len(fields)}: {line.strip()[:80]!r}"
                )
            _numbers(path, number, fields)
    raise NGSIMFormatError(f"{path}: no rows")


def _raw_line(path: Path, row: int) -> int:
    """The line number of the ``row``-th non-blank line (only looked up to report an error)."""
    with open(path) as f:
        seen = -1
        for number, line in enumerate(f, start=1):
            seen += bool(line.strip())
            if seen == row:
                return number
    return -1


def _checked(path: Path, table: RawTable, line_of) -> RawTable:
    """Reject values no NGSIM row has: non-finite numbers, non-integer identifiers or lanes."""
    v = table.values
    ids = v[:, [COLUMN["Vehicle_ID"], COLUMN["Frame_ID"], COLUMN["Global_Time"], COLUMN["Lane_ID"]]]
    checks = (
        (~np.isfinite(v).all(axis=1), "a value is not finite"),
        (
            (ids != np.round(ids)).any(axis=1) | (ids <= 0).any(axis=1),
            "Vehicle_ID, Frame_ID, Global_Time and Lane_ID must be positive integers",
        ),
    )
    for bad, what in checks:
        if bad.any():
            raise NGSIMFormatError(f"{path}:{line_of(int(np.argmax(bad)))}: {what}")
    return table


# -- writing (the fixture generator) --------------------------------------------------------------
_RAW_FORMATS = (
    "%d",
    "%d",
    "%d",
    "%d",
    "%.3f",
    "%.3f",
    "%.3f",
    "%.3f",
    "%.1f",
    "%.1f",
    "%d",
    "%.2f",
    "%.2f",
    "%d",
    "%d",
    "%d",
    "%.2f",
    "%.2f",
)


def format_raw(values: np.ndarray) -> str:
    """Rows (n, 18) as the raw files write them."""
    return "".join(" ".join(f % x for f, x in zip(_RAW_FORMATS, row)) + "\n" for row in values)


def format_csv(values: np.ndarray, locations: list[str]) -> str:
    """Rows (n, 18) with their locations as the NGSIM CSV writes them (zone fields left empty)."""
    lines = [",".join(CSV_COLUMNS)]
    for row, loc in zip(values, locations):
        raw = [f % x for f, x in zip(_RAW_FORMATS, row)]
        lines.append(",".join(raw[:14] + [""] * 6 + raw[14:] + [loc]))
    return "\n".join(lines) + "\n"
