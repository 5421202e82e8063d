"""Tables of agents against driver families, which :mod:`evaluate.pages` writes into the pages
and checks: the README's matrix from a benchmark's ``table.csv`` (safe %, CAV-responsible % where
any, and the % of episodes the CAV finished where under ``ARRIVED_SHOWN``, per family), and the
long form of a benchmark's ``summary.json``, a line per family, agent and ρ.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

ARRIVED_SHOWN = 95.0  # %: below this a cell says how many episodes the CAV finished


def driver_table(*csv_paths: str | Path) -> str:
    """The Markdown table of matrices' ``table.csv`` files, their rows one after another: a row
    per agent, a column per family with its safe % (and CAV-responsible % where it is not 0),
    ``-`` where the agent did not run."""
    rows = []
    for path in csv_paths:
        with open(path, newline="") as f:
            rows += list(csv.DictReader(f))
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


def family_rows_table(summary_path: str | Path) -> str:
    """The Markdown table of a benchmark's ``summary.json``: a line per family, agent and ρ with
    its safe episodes, collision %, CAV-responsible %, mean travel time (over the episodes the CAV
    finished), arrived %, travel time against the ``idm`` CAV's over the seeds both finished (how
    many, in brackets) and median decision time."""
    rows = json.loads(Path(summary_path).read_text())["rows"]
    columns = ("family", "agent", "safe", "collision %", "CAV-responsible %", "travel time (s)", "arrived %")
    columns += ("x `idm`", "decision ms")
    lines = ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    for r in rows:
        label = f"`{r['agent']}`" + (f" ρ = {r['rho']:.1f}" if r.get("rho") is not None else "")
        cells = (
            f"{r['safe']} of {r['episodes']}",
            f"{r['collision_pct']:.1f}",
            f"{r['cav_responsible_pct']:.1f}",
            f"{r['mean_travel_time']:.2f}",
            f"{r['arrived_pct']:.1f}",
            f"{r['travel_vs_idm']:.2f} ({r['paired_episodes']})" if "travel_vs_idm" in r else "-",
            f"{r['decision_ms_median']:.{2 if r['decision_ms_median'] >= 0.1 else 3}f}",
        )
        lines.append(f"| {r.get('driver', 'irl')} | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
