"""The README's table of agents against driver families, from a benchmark matrix's ``table.csv``:
safe %, CAV-responsible % where any, and the % of episodes the CAV finished where under
``ARRIVED_SHOWN``, per family. :mod:`evaluate.pages` writes it into the README and checks it.
"""

from __future__ import annotations

import csv
from pathlib import Path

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
