"""The benchmark's report: its table (Markdown and CSV), the per-episode CSV, and its figures."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents import agent_spec, load_agent
from evaluate.plots import episode_figure
from merge_env.driver import preset as driver_preset
from merge_env.metrics import METRIC_NAMES
from train.jobs.files import save_figure, write_text
from train.rollouts import run_episode

COLUMNS = (
    "agent",
    "rho",
    "episodes",
    "safe",
    "safe_pct",
    "collision_pct",
    "cav_responsible_pct",
    "mean_travel_time",
    "arrived_pct",
    "mean_energy",
    "rms_jerk",
    "median_pet",
    "decision_ms_median",
    "decision_ms_p95",
)
EPISODE_COLUMNS = ("agent", "rho", *METRIC_NAMES, "seed")
REFERENCE_CAV = "idm"  # a driver matrix's rows carry their travel time against this agent's
PAPER_TABLE_I = {  # the paper's safe episodes of 5000 (docs/specification.md)
    ("impc-ais-safe", 0.6): 4984,
    ("impc-ais-safe", 0.8): 4996,
    ("impc-ais-safe", 1.0): 5000,
    ("impc-ais-exploratory", 0.6): 4578,
    ("impc-ais-exploratory", 0.8): 4793,
    ("impc-ais-exploratory", 1.0): 4971,
}


def summarise_row(agent: str, rho, parts: list[dict]) -> dict[str, Any]:
    """The table's columns for one row from its chunks."""
    rec = [r for p in parts for r in p["records"]]
    dec = np.array([t for p in parts for t in p["decision_s"]]) * 1e3

    def col(k):
        return np.array([np.nan if r[k] is None else r[k] for r in rec], float)

    safe = int(np.sum(~col("unsafe").astype(bool)))
    return {
        "agent": agent,
        "rho": rho,
        "episodes": len(rec),
        "safe": safe,
        "safe_pct": 100.0 * safe / len(rec),
        "collision_pct": 100.0 * float(np.mean(col("collision"))),
        "cav_responsible_pct": 100.0 * float(np.mean(col("cav_responsible"))) if "cav_responsible" in rec[0] else None,
        "mean_travel_time": _nanmean(col("travel_time")),
        "arrived_pct": 100.0 * float(np.mean(np.isfinite(col("travel_time")))),
        "mean_energy": float(np.mean(col("energy"))),
        "rms_jerk": float(np.sqrt(np.mean(col("jerk_rms") ** 2))),
        "median_pet": _nanmedian(col("pet")),
        "decision_ms_median": float(np.median(dec)),
        "decision_ms_p95": float(np.percentile(dec, 95)),
    }


def paired_travel(parts: list[dict], reference: list[dict]) -> tuple[float, int]:
    """A row's mean travel time over the seeds in which both it and the ``reference`` row's CAV
    finished, divided by the reference's over the same seeds, and how many seeds those are."""

    def times(chunks):
        return {r["seed"]: r["travel_time"] for p in chunks for r in p["records"] if r["travel_time"] is not None}

    mine, theirs = times(parts), times(reference)
    both = [s for s in mine if s in theirs and np.isfinite(mine[s]) and np.isfinite(theirs[s])]
    if not both:
        return float("nan"), 0
    return float(np.mean([mine[s] for s in both]) / np.mean([theirs[s] for s in both])), len(both)


def _nanmean(x: np.ndarray) -> float:
    return float(np.mean(x[np.isfinite(x)])) if np.isfinite(x).any() else float("nan")


def _nanmedian(x: np.ndarray) -> float:
    return float(np.median(x[np.isfinite(x)])) if np.isfinite(x).any() else float("nan")


def markdown_table(table: list[dict], paper_column: bool = True) -> str:
    """The table as Markdown, with the paper's Table I beside the AIS rows where it has them
    (``paper_column``: for MergeRamp-v0, whose drivers are the paper's)."""
    head = [
        "agent",
        "ρ",
        "safe",
        "safe %",
        "collision %",
        "travel time (s)",
        "arrived %",
        "energy",
        "RMS jerk",
        "median PET (s)",
        "decision ms (median / p95)",
        *(["paper Table I (of 5000)"] if paper_column else []),
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in table:
        paper = PAPER_TABLE_I.get((r["agent"], r["rho"]))
        cells = [
            r["agent"],
            format_rho(r["rho"]),
            f"{r['safe']}/{r['episodes']}",
            _number(r, "safe_pct", ".1f"),
            _number(r, "collision_pct", ".1f"),
            _number(r, "mean_travel_time", ".2f"),
            _number(r, "arrived_pct", ".1f"),  # not recorded before 0.3
            _number(r, "mean_energy", ".2f"),
            _number(r, "rms_jerk", ".2f"),
            _number(r, "median_pet", ".2f"),
            f"{_number(r, 'decision_ms_median', '.3f')} / {_number(r, 'decision_ms_p95', '.3f')}",
        ]
        if paper_column:
            cells.append("" if paper is None else f"{paper} ({100 * paper / 5000:.1f} %)")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, results: dict[tuple, list[dict]], irl_drivers: bool = True) -> list[dict[str, Any]]:
    """Write ``table.md``, ``table.csv``, ``episodes.csv`` and the figures from each row's chunk
    results (``{(agent, rho): [chunk, ...]}``, in row order); returns the table's rows.
    ``irl_drivers``: the episodes are MergeRamp-v0's, so the paper's column and the trajectory
    figures (drawn in MergeRamp-v0) belong with them."""
    table = [summarise_row(agent, rho, parts) for (agent, rho), parts in results.items()]
    write_text(out / "table.md", markdown_table(table, paper_column=irl_drivers))
    _write_csv(out / "table.csv", COLUMNS, table)
    episodes = (
        {"agent": a, "rho": r, **rec} for (a, r), parts in results.items() for p in parts for rec in p["records"]
    )
    _write_csv(out / "episodes.csv", EPISODE_COLUMNS, episodes)
    rho_figure(out / "safety_vs_rho.png", table)
    if not irl_drivers:
        return table
    agent = next((a for a, _ in results if agent_spec(a).takes_model), next(iter(results))[0])
    for name in ("aggressive", "conservative"):
        trajectory_figure(out / f"trajectories_{name}.png", agent, name)
    return table


def _write_csv(path: Path, columns, rows) -> None:
    """A CSV with a fixed column order; a missing value (``None`` or NaN) is an empty field."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: "" if _missing(v) else v for k, v in row.items()})
    write_text(path, buffer.getvalue())


def _missing(value) -> bool:
    return value is None or (isinstance(value, float) and not np.isfinite(value))


def trajectory_figure(path: Path, agent: str, preset: str) -> None:
    """The paper's Fig. 4-5: ``agent`` against a preset driver from a fixed initial state."""
    env = gym.make("MergeRamp-v0")
    options = {"driver": driver_preset(preset).to_dict(), "state": (0.0, 12.0, 0.0, 12.0)}  # as in the driver tests
    record = run_episode(env, load_agent(agent, env=env), seed=0, options=options)
    save_figure(episode_figure(record, env.unwrapped.config, f"{agent} vs the {preset} driver"), path)


_FLAT_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))


def rho_figure(path: Path, table: list[dict]) -> None:
    """Safe % and mean travel time against rho: a line per MPC agent, a styled level per other agent."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.5))
    FigureCanvasAgg(fig)
    a, b = fig.subplots(1, 2)
    flat = 0
    for i, agent in enumerate(dict.fromkeys(r["agent"] for r in table)):
        rs = [r for r in table if r["agent"] == agent]
        x = [r["rho"] for r in rs if r["rho"] is not None]
        if x:
            a.plot(x, [r["safe_pct"] for r in rs], marker="o", label=agent, color=f"C{i}")
            b.plot(x, [r["mean_travel_time"] for r in rs], marker="o", label=agent, color=f"C{i}")
            continue
        style = dict(ls=_FLAT_STYLES[flat % len(_FLAT_STYLES)], lw=1.5, color=f"C{i}")
        flat += 1
        a.axhline(rs[0]["safe_pct"], label=f"{agent} (no ρ)", **style)
        b.axhline(rs[0]["mean_travel_time"], label=f"{agent} (no ρ)", **style)
    for ax, label in ((a, "safe episodes (%)"), (b, "mean travel time (s)")):
        ax.set_xlabel("ρ (s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    a.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


MATRIX_METRICS = (
    ("safe_pct", "safe %", "{:.1f}"),
    ("collision_pct", "collision %", "{:.1f}"),
    ("cav_responsible_pct", "CAV-responsible %", "{:.1f}"),
    ("mean_travel_time", "travel time (s)", "{:.2f}"),
    ("arrived_pct", "arrived %", "{:.1f}"),
)
"""The columns of each driver family's block in the matrix table: key, heading, format."""


def write_matrix(out: Path, results: dict[tuple, list[dict]], drivers: list[str]) -> list[dict[str, Any]]:
    """The benchmark across driver families: ``table.md`` and ``table.csv`` with a block of
    :data:`MATRIX_METRICS` per family, ``episodes.csv`` with a ``driver`` column, and
    ``safety_heatmap.png`` (agents x families, safe %) from ``{(driver, agent, rho): [chunk,
    ...]}``; returns each (driver, agent, rho) row of :func:`summarise_row` with its ``driver``."""
    rows = [{"driver": d, **summarise_row(a, r, parts)} for (d, a, r), parts in results.items()]
    for row, parts in zip(rows, results.values()):
        reference = results.get((row["driver"], REFERENCE_CAV, None))
        if reference is not None:
            row["travel_vs_idm"], row["paired_episodes"] = paired_travel(parts, reference)
    cells = {(r["agent"], r["rho"], r["driver"]): r for r in rows}
    lines = list(dict.fromkeys((r["agent"], r["rho"]) for r in rows))
    write_text(out / "table.md", matrix_markdown(cells, lines, drivers, rows[0]["episodes"]))
    columns = ("agent", "rho", *(f"{d}_{k}" for d in drivers for k, _, _ in MATRIX_METRICS))
    flat = [
        {
            "agent": a,
            "rho": r,
            **{f"{d}_{k}": cells[a, r, d][k] for d in drivers if (a, r, d) in cells for k, *_ in MATRIX_METRICS},
        }
        for a, r in lines
    ]
    _write_csv(out / "table.csv", columns, flat)
    episodes = (
        {"driver": d, "agent": a, "rho": r, **rec}
        for (d, a, r), parts in results.items()
        for p in parts
        for rec in p["records"]
    )
    _write_csv(out / "episodes.csv", ("driver", *EPISODE_COLUMNS), episodes)
    heatmap_figure(out / "safety_heatmap.png", cells, lines, drivers)
    return rows


def _row_label(agent: str, rho) -> str:
    return agent if rho is None else f"{agent} ρ={format_rho(rho)}"


def _number(row: dict, key: str, fmt: str) -> str:
    """``row[key]`` in ``fmt``; ``-`` where it is missing, or undefined (NaN; ``None`` in JSON)."""
    value = row.get(key)
    return "-" if value is None or value != value else format(value, fmt)


def format_rho(rho: float | None) -> str:
    """ρ as every table prints it: ``1.0``, ``0.6``, ``0.65``; ``-`` for an agent without one."""
    if rho is None:
        return "-"
    return f"{rho:.1f}" if round(rho, 1) == rho else f"{rho:g}"


def matrix_markdown(cells: dict, lines: list[tuple], drivers: list[str], episodes: int) -> str:
    """The matrix as Markdown: a row per (agent, rho), a column block per driver family; ``-``
    where an agent does not run against a family (a privileged agent outside ``irl``)."""
    head = ["agent", *(f"{d}: {h}" for d in drivers for _, h, _ in MATRIX_METRICS)]
    out = [f"{episodes} episodes a cell; seeds shared by every row and family.", ""]
    out += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for agent, rho in lines:
        row = [_row_label(agent, rho)]
        for d in drivers:
            cell = cells.get((agent, rho, d))
            row += ["-" if cell is None or cell[k] is None else f.format(cell[k]) for k, _, f in MATRIX_METRICS]
        out.append("| " + " | ".join(row) + " |")
    return "\n".join(out) + "\n"


def heatmap_figure(path: Path, cells: dict, lines: list[tuple], drivers: list[str]) -> None:
    """Safe % of every agent (rows) against every driver family (columns), annotated."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    values = np.array(
        [[cells[a, r, d]["safe_pct"] if (a, r, d) in cells else np.nan for d in drivers] for a, r in lines]
    )
    fig = Figure(figsize=(3.5 + 1.1 * len(drivers), 1.2 + 0.4 * len(lines)))
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    image = ax.imshow(
        np.ma.masked_invalid(values), cmap="RdYlGn", vmin=max(0.0, np.nanmin(values) - 1.0), vmax=100.0, aspect="auto"
    )
    for (i, j), v in np.ndenumerate(values):
        ax.text(j, i, "-" if np.isnan(v) else f"{v:.1f}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(drivers)), drivers, rotation=30, ha="right")
    ax.set_yticks(range(len(lines)), [_row_label(a, r) for a, r in lines], fontsize=8)
    ax.set_xlabel("human driver family")
    fig.colorbar(image, ax=ax, label="safe episodes (%)")
    fig.tight_layout()
    save_figure(fig, path)
