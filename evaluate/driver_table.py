"""The README's table of agents against driver families, from a benchmark matrix's ``table.csv``.

    python -m evaluate.driver_table docs/results/drivers/table.csv [--check README.md]

prints the Markdown table (safe %, CAV-responsible % where any, and the % of episodes the CAV
finished where under ``ARRIVED_SHOWN``, per family), or with
``--check`` exits 1 when the page's copy of it differs, so that the page and its results file
cannot drift apart.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

BEGIN, END = "<!-- driver-table:begin -->", "<!-- driver-table:end -->"
ARRIVED_SHOWN = 95.0  # %: below this a cell says how many episodes the CAV finished


def driver_table(csv_path: str | Path) -> str:
    """The Markdown table of a matrix's ``table.csv``: a row per agent, a column per family with
    its safe % (and CAV-responsible % where it is not 0), ``-`` where the agent did not run."""
    with open(csv_path, newline="") as f:
        rows = list(csv.DictReader(f))
    families = [k[: -len("_safe_pct")] for k in rows[0] if k.endswith("_safe_pct")]
    lines = ["| agent | " + " | ".join(families) + " |", "|---|" + "---|" * len(families)]
    for r in rows:
        label = f"`{r['agent']}`" + (f" ρ = {float(r['rho']):.1f}" if r["rho"] else "")
        lines.append(f"| {label} | " + " | ".join(_cell(r, f) for f in families) + " |")
    return "\n".join(lines) + "\n"


def _cell(row: dict, family: str) -> str:
    safe = row[f"{family}_safe_pct"]
    if safe == "":
        return "-"
    responsible = float(row[f"{family}_cav_responsible_pct"] or 0.0)
    arrived = float(row.get(f"{family}_arrived_pct") or 100.0)
    text = f"{float(safe):.1f}" + (f" ({responsible:.1f})" if responsible > 0 else "")
    return text + (f" [{arrived:.0f}]" if arrived < ARRIVED_SHOWN else "")


def page_table(page: str | Path) -> str:
    """The table between the page's ``driver-table`` markers."""
    text = Path(page).read_text()
    if BEGIN not in text or END not in text:
        raise ValueError(f"{page}: no {BEGIN} ... {END} markers")
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evaluate.driver_table", description=__doc__.splitlines()[0])
    parser.add_argument("csv", help="a benchmark matrix's table.csv (merge-ramp benchmark --drivers ...)")
    parser.add_argument("--check", metavar="PAGE", help="exit 1 if PAGE's table differs from the CSV's")
    args = parser.parse_args(argv)
    table = driver_table(args.csv)
    if args.check is None:
        print(table, end="")
        return 0
    if page_table(args.check) != table:
        print(f"{args.check}: its driver table differs from {args.csv}; regenerate it with this command")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
