"""The figures and tables the pages quote, each made from its file in ``docs/results/``.

    python -m evaluate.pages           # rewrite every quoted figure and table from its file
    python -m evaluate.pages --check   # list each one that differs, and exit 1 if any does

A figure quoted in a page (``README.md``, ``docs/**/*.md``) is written as::

    <!-- fig FILE KEY FORMAT -->VALUE<!-- /fig -->

with ``FILE`` a JSON file under ``docs/results/``, ``KEY`` the dotted path of a number in it (list
items by their index, or ``name=value`` for the first item whose ``name`` is ``value``, with
``&`` between several such; ``_``
for a space in a name), or ``KEY/KEY`` for the ratio of two, and ``FORMAT`` one of
:data:`FORMATS`. A table is written as ``<!-- table NAME -->`` ... ``<!-- /table
-->`` around the output of ``TABLES[NAME]``. Markdown shows neither marker. Each benchmark's
``table.md`` is likewise made again from its ``summary.json``. ``tests/test_pages.py``
runs the check, so a page cannot drift from its results file; after measuring again, this
command updates every page that quotes the figure.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from evaluate.driver_table import driver_table, family_rows_table
from evaluate.report import format_rho, markdown_table
from evaluate.traffic_benchmark import markdown as traffic_markdown
from merge_env.registration import ENV_ID, TRAFFIC_ENV_ID
from train.jobs.files import write_text

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results"
FIGURE = re.compile(r"<!-- fig (?P<file>\S+) (?P<key>\S+) (?P<format>\S+) -->(?P<value>.*?)<!-- /fig -->", re.S)
TABLE = re.compile(r"(?P<open><!-- table (?P<name>\S+) -->\n)(?P<body>.*?)(?P<close><!-- /table -->)", re.S)


def _minutes_seconds(s: float) -> str:
    m, s = divmod(round(s), 60)
    return f"{m} min {s} s" if m else f"{s} s"


FORMATS: dict[str, Callable[[float], str]] = {
    "min_s": _minutes_seconds,  # 2 min 31 s
    "s": lambda s: f"{round(s)} s",
    "min": lambda s: f"{s / 60:.1f} minutes",
    "f1": lambda x: f"{x:.1f}",
    "f2": lambda x: f"{x:.2f}",
    "f3": lambda x: f"{x:.3f}",
    "e1": lambda x: f"{x:.0e}",  # 7e-08
    "int": lambda x: f"{round(x)}",
    "ratio": lambda x: f"{x:.1f} times",
    "ratio2": lambda x: f"{x:.2f} times",
    "thousands": lambda x: f"{round(x, -2):,.0f}".replace(",", " "),  # 59 200
    "mb": lambda x: f"{x:.0f} MB",
}


def lookup(data: Any, key: str) -> Any:
    """The item of ``data`` at the dotted ``key`` (see the module's docstring)."""
    for part in key.split("."):
        if isinstance(data, list) and "=" in part:
            pairs = [term.split("=", 1) for term in part.split("&")]
            data = next(item for item in data if all(str(item.get(n)) == v for n, v in pairs))
        elif isinstance(data, list):
            data = data[int(part)]
        elif part in data:
            data = data[part]
        else:
            named = [v for k, v in data.items() if k.replace(" ", "_") == part]
            if not named:
                raise KeyError(part)
            data = named[0]
    return data


def figure(file: str, key: str, fmt: str) -> str:
    """The text of the figure at ``key`` of results file ``file``, in format ``fmt``."""
    path = RESULTS / file
    try:
        data = json.loads(path.read_text())
        parts = [float(lookup(data, k)) for k in key.split("/")]
        value = parts[0] / parts[1] if len(parts) == 2 else parts[0]
    except (OSError, ValueError, KeyError, IndexError, StopIteration, TypeError) as err:
        raise ValueError(f"{path}: no figure {key!r} ({type(err).__name__}: {err})") from None
    return FORMATS[fmt](float(value))


def _table_i() -> str:
    """The README's Table I: each agent's safe episodes of 5000 and its means, plain and shielded,
    beside the paper's counts."""
    rows = {}
    for file in ("benchmark_paper/summary.json", "shield/benchmark_paper_shielded/summary.json"):
        summary = json.loads((RESULTS / file).read_text())
        for r in summary["rows"]:
            rows.setdefault(r["agent"], {})[r["rho"]] = r
        paper = summary["paper_table_i"]
    order = [
        ("impc-ais-safe", None),
        ("impc-ais-safe-shielded", None),
        ("paper, safe-data model", "impc-ais-safe"),
        ("impc-ais-exploratory", None),
        ("impc-ais-exploratory-shielded", None),
        ("paper, exploratory-data model", "impc-ais-exploratory"),
        ("mpc-oracle", None),
        ("mpc-oracle-shielded", None),
    ]
    rhos = (0.6, 0.8, 1.0)
    head = "| agent | " + " | ".join(f"ρ = {format_rho(r)}" for r in rhos) + " | travel time (s) | energy (m²/s³) |"
    lines = [head, "|---|---|---|---|---|---|"]
    for label, paper_of in order:
        if paper_of is not None:
            counts = [paper[f"{paper_of} rho={format_rho(r)}"] for r in rhos]
            lines.append(f"| {label} | " + " | ".join(_count(c, 5000) for c in counts) + " | | |")
            continue
        cells = [rows[label][r] for r in rhos]
        name = f"`{label}`" + (" (privileged)" if label == "mpc-oracle" else "")
        counts = " | ".join(_count(c["safe"], c["episodes"]) for c in cells)
        travel = " / ".join(f"{c['mean_travel_time']:.2f}" for c in cells)
        energy = " / ".join(f"{c['mean_energy']:.2f}" for c in cells)
        lines.append(f"| {name} | {counts} | {travel} | {energy} |")
    return "\n".join(lines) + "\n"


def _traffic_sweep(path: Path) -> str:
    summary = json.loads(path.read_text())
    return traffic_markdown(summary["rows"], summary["episodes"], summary["q_main"])


def _count(safe: int, episodes: int) -> str:
    pct = 100.0 * safe / episodes
    return f"{safe} ({pct:.0f} %)" if safe == episodes else f"{safe} ({pct:.1f} %)"


TABLES: dict[str, Callable[[], str]] = {
    "drivers": lambda: driver_table(
        RESULTS / "drivers" / "matrix_1000" / "table.csv", RESULTS / "robust" / "families_1000" / "table.csv"
    ),
    "table-i": _table_i,
    "robust-families": lambda: family_rows_table(RESULTS / "robust" / "families_200" / "summary.json"),
    "robust-paper-irl": lambda: family_rows_table(RESULTS / "robust" / "paper_irl" / "summary.json"),
    "robust-paper": lambda: family_rows_table(RESULTS / "robust" / "paper_families" / "summary.json"),
    "robust-paced": lambda: family_rows_table(RESULTS / "robust" / "paced_1000" / "summary.json"),
    "robust-paced-paper": lambda: family_rows_table(RESULTS / "robust" / "paced_paper" / "summary.json"),
    "traffic-sweep": lambda: _traffic_sweep(RESULTS / "traffic" / "flow_200" / "summary.json"),
}


def results_tables() -> dict[Path, str]:
    """Each benchmark's ``table.md`` under docs/results/ (the single-family ones, whose summary
    holds its rows), as :func:`evaluate.report.markdown_table` makes it from ``summary.json``."""
    out = {}
    for summary_path in sorted(RESULTS.rglob("summary.json")):
        table = summary_path.with_name("table.md")
        summary = json.loads(summary_path.read_text())
        if not (table.exists() and isinstance(summary.get("rows"), list) and "drivers" not in summary):
            continue
        if summary.get("env") == TRAFFIC_ENV_ID:
            out[table] = traffic_markdown(summary["rows"], summary["episodes"], summary["q_main"])
        else:
            out[table] = markdown_table(summary["rows"], paper_column=summary.get("env", ENV_ID) == ENV_ID)
    return out


def pages() -> list[Path]:
    """The pages that may quote figures: the README and every Markdown page under docs/."""
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def rendered(text: str) -> str:
    """``text`` with every quoted figure and table made again from its file."""

    def fig(m: re.Match) -> str:
        value = figure(m["file"], m["key"], m["format"])
        return m[0].replace(f"-->{m['value']}<!--", f"-->{value}<!--", 1)

    def table(m: re.Match) -> str:
        if m["name"] not in TABLES:
            raise ValueError(f"no table {m['name']!r}; the tables are {sorted(TABLES)}")
        return m["open"] + TABLES[m["name"]]() + m["close"]

    return TABLE.sub(table, FIGURE.sub(fig, text))


def differences() -> list[str]:
    """Each page whose quoted figures or tables differ from their files, with the first difference."""
    out = []
    for page in pages():
        text = page.read_text()
        new = rendered(text)
        if new != text:
            pairs = enumerate(zip(text.splitlines(), new.splitlines()), 1)
            line = next((i for i, (a, b) in pairs if a != b), len(text.splitlines()))
            out.append(f"{page.relative_to(ROOT)}:{line}: differs from its results file")
    for table, text in results_tables().items():
        if table.read_text() != text:
            out.append(f"{table.relative_to(ROOT)}: differs from its summary.json")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluate.pages", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only list the pages that differ; exit 1 if any")
    args = parser.parse_args(argv)
    if args.check:
        found = differences()
        print("\n".join(found) if found else "every quoted figure and table matches its results file")
        return 1 if found else 0
    for page in pages():
        text = page.read_text()
        new = rendered(text)
        if new != text:
            write_text(page, new)
            print(f"updated {page.relative_to(ROOT)}")
    for table, text in results_tables().items():
        if table.read_text() != text:
            write_text(table, text)
            print(f"updated {table.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
