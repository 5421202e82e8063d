"""The benchmark in traffic: agents driving MergeRampTraffic-v0's ego over a sweep of ramp flows.

``merge-ramp benchmark --env MergeRampTraffic-v0 --q-ramp 300 600 900`` runs every agent
(:func:`agents.traffic.load_traffic_agent`; MPC agents at each ρ) on the same seeded episodes
at each ramp flow, and writes ``table.md``, ``table.csv``, ``summary.json`` and
``throughput_vs_safety.png`` under ``--out``. Work is split into chunks of :data:`CHUNK`
episodes, each saved atomically as it arrives; a rerun reuses the chunks that match, and the
table depends neither on ``--workers`` nor on interruptions.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agents import agent_spec
from agents.traffic import load_traffic_agent
from evaluate.benchmark import model_fingerprint, rows_of
from merge_env import __version__
from merge_env.traffic import MergeRampTrafficEnv, TrafficConfig
from train.jobs.executor import run_tasks
from train.jobs.files import save_figure, to_jsonable, write_json, write_text
from train.jobs.outputs import OutputDir

CHUNK = 50
EGO_METRICS = ("unsafe", "collision", "cav_responsible", "travel_time", "min_conflict_distance")
TRAFFIC_METRICS = ("throughput", "mean_delay", "energy", "unsafe_pairs", "collision_pairs", "conflict_pairs")
COLUMNS = (
    "agent",
    "rho",
    "q_ramp",
    "episodes",
    "safe_pct",
    "collision_pct",
    "cav_responsible_pct",
    "travel_time",
    "throughput",
    "mean_delay",
    "unsafe_pairs",
    "collision_pairs",
)


def traffic_benchmark(
    agents: list[str],
    rhos=(1.0,),
    q_ramps=(300.0, 600.0, 900.0),
    episodes: int = 100,
    seed: int = 0,
    workers: int = 1,
    out: str | Path = "benchmark",
    q_main: float = 1200.0,
    progress: bool = True,
) -> dict[str, Any]:
    """Run (or resume) the flow sweep and write its outputs under ``out``; its summary.

    Args:
        agents: registered agent names (MPC agents: a row per rho and flow).
        rhos: the MPC agents' look-ahead, s.
        q_ramps: the ramp flows swept, vehicles an hour.
        episodes: episodes a row; episode ``i`` is ``reset(seed=seed + i)``.
        workers: processes.
        out: output directory; matching chunks in it are reused.
        q_main: the main road's flow, vehicles an hour.
    """
    privileged = [a for a in agents if agent_spec(a).privileged]
    if privileged:
        raise ValueError(f"{privileged} read the pair env's true driver, which the traffic has not")
    configs = {q: TrafficConfig(q_main=q_main, q_ramp=float(q)) for q in q_ramps}  # checks each flow
    rows = [(a, r, q) for a, r in rows_of(list(agents), rhos) for q in configs]
    chunks = [
        (a, r, q, s, min(s + CHUNK, seed + episodes)) for a, r, q in rows for s in range(seed, seed + episodes, CHUNK)
    ]
    with OutputDir(out, "benchmark") as folder:
        start = time.perf_counter()
        results = _run(folder, chunks, q_main, workers, progress)
        table = [_row(a, r, q, [results[c] for c in chunks if c[:3] == (a, r, q)]) for a, r, q in rows]
        summary = {"env": "MergeRampTraffic-v0", "episodes": episodes, "seed": seed, "q_main": q_main, "rows": table}
        summary["seconds"] = time.perf_counter() - start
        write_text(folder / "table.md", markdown(table, episodes, q_main))
        write_text(folder / "table.csv", _csv(table))
        figure(folder / "throughput_vs_safety.png", table)
        write_json(folder / "summary.json", summary)
    return summary


def run_chunk(task: tuple) -> list[dict]:
    """The episodes of one chunk ``(agent, rho, q_ramp, first seed, end seed, q_main)``."""
    agent_name, rho, q_ramp, first, end, q_main = task
    env = MergeRampTrafficEnv(q_main=q_main, q_ramp=q_ramp)
    agent = load_traffic_agent(agent_name, env=env, **({} if rho is None else {"rho": rho}))
    records = []
    for seed in range(first, end):
        obs, _ = env.reset(seed=seed)
        start = True
        while True:
            action, _ = agent.predict(obs, None, np.array([start]))
            start = False
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        record = {k: info[k] for k in EGO_METRICS} | {k: info["traffic"][k] for k in TRAFFIC_METRICS}
        records.append(to_jsonable({**record, "seed": seed}))
    return records


def _run(folder: Path, chunks: list[tuple], q_main: float, workers: int, progress: bool) -> dict[tuple, list]:
    results, todo = {}, []
    for c in chunks:
        path = _chunk_path(folder, c, q_main)
        if path.exists():
            results[c] = json.loads(path.read_text())["records"]
        else:
            todo.append(c)
    total = sum(c[4] - c[3] for c in chunks)
    done = sum(len(r) for r in results.values())
    with (
        tqdm(total=total, initial=done, disable=not progress, desc="traffic episodes") as bar,
        contextlib.closing(run_tasks(run_chunk, [(*c, q_main) for c in todo], workers)) as finished,
    ):
        for i, records in finished:
            write_json(_chunk_path(folder, todo[i], q_main), {"chunk": list(todo[i]), "records": records})
            results[todo[i]] = records
            bar.update(len(records))
    return results


def _chunk_path(folder: Path, chunk: tuple, q_main: float) -> Path:
    """A chunk's file, named by a hash of everything its episodes depend on."""
    agent, rho, q, first, end = chunk
    identity = json.dumps([agent, rho, q, first, end, q_main, __version__, model_fingerprint(agent)], default=str)
    key = hashlib.sha256(identity.encode()).hexdigest()[:16]
    return folder / "chunks" / f"{agent}_{rho}_{q:g}_{first}-{end - 1}_{key}.json"


def _row(agent: str, rho, q: float, parts: list[list[dict]]) -> dict[str, Any]:
    rec = [r for p in parts for r in p]

    def col(k):
        return np.array([np.nan if r[k] is None else float(r[k]) for r in rec])

    travel = col("travel_time")
    return {
        "agent": agent,
        "rho": rho,
        "q_ramp": q,
        "episodes": len(rec),
        "safe_pct": 100.0 * float(np.mean(col("unsafe") == 0)),
        "collision_pct": 100.0 * float(np.mean(col("collision"))),
        "cav_responsible_pct": 100.0 * float(np.mean(col("cav_responsible"))),
        "travel_time": float(np.nanmean(travel)) if np.isfinite(travel).any() else float("nan"),
        "throughput": float(np.mean(col("throughput"))),
        "mean_delay": float(np.nanmean(col("mean_delay"))) if np.isfinite(col("mean_delay")).any() else float("nan"),
        "unsafe_pairs": float(np.mean(col("unsafe_pairs"))),
        "collision_pairs": float(np.mean(col("collision_pairs"))),
    }


def markdown(table: list[dict], episodes: int, q_main: float) -> str:
    """The table: a line per agent, ρ and ramp flow."""
    head = (
        "| agent | q_ramp (veh/h) | ego safe % | ego collision % | ego CAV-responsible % | ego travel time (s) "
        "| throughput (veh/h) | delay (s) | unsafe pairs | collision pairs |"
    )
    lines = [
        f"{episodes} episodes a row, q_main = {q_main:g} veh/h; pairs are per episode.",
        "",
        head,
        "|---" * 10 + "|",
    ]
    for r in table:
        label = r["agent"] + (f" ρ={r['rho']:g}" if r["rho"] is not None else "")
        cells = [f"{r[k]:.1f}" for k in ("safe_pct", "collision_pct", "cav_responsible_pct")]
        cells += [f"{r['travel_time']:.2f}", f"{r['throughput']:.0f}", f"{r['mean_delay']:.2f}"]
        cells += [f"{r['unsafe_pairs']:.2f}", f"{r['collision_pairs']:.2f}"]
        lines.append(f"| {label} | {r['q_ramp']:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _csv(table: list[dict]) -> str:
    lines = [",".join(COLUMNS)]
    lines += [",".join("" if r[k] is None else str(r[k]) for k in COLUMNS) for r in table]
    return "\n".join(lines) + "\n"


def figure(path: Path, table: list[dict]) -> None:
    """Throughput against the ego's safe %, a line per agent through its ramp flows."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0, 4.0))
    ax = fig.add_subplot()
    lines = list(dict.fromkeys((r["agent"], r["rho"]) for r in table))
    for i, (agent, rho) in enumerate(lines):
        rs = [r for r in table if (r["agent"], r["rho"]) == (agent, rho)]
        label = agent + (f" ρ={rho:g}" if rho is not None else "")
        ax.plot([r["throughput"] for r in rs], [r["safe_pct"] for r in rs], marker="o", color=f"C{i}", label=label)
        for r in rs:
            ax.annotate(
                f"{r['q_ramp']:g}",
                (r["throughput"], r["safe_pct"]),
                fontsize=7,
                xytext=(3, 3),
                textcoords="offset points",
            )
    ax.set_xlabel("throughput past the conflict point (veh/h)")
    ax.set_ylabel("ego episodes safe (%)")
    ax.set_title("MergeRampTraffic-v0: the ramp flow swept (labels, veh/h)", fontsize=9)
    ax.legend(fontsize=7)
    save_figure(fig, path)
