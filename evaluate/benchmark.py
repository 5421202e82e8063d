"""The benchmark: registered agents side by side on common episodes, and the paper's Table I.

Every row runs the same episodes: episode ``i`` is ``reset(seed=seed + i)``, so initial states
and drivers are shared (common random numbers).  MPC agents run at every ``rho``; the others once.
Work is split into chunks of ``CHUNK`` episodes, each run in its own vector env and saved
atomically under ``OUT/chunks`` as it arrives, so an interrupted run resumes from the finished
chunks.  A chunk's result depends only on its agent, rho and seeds, so the table does not depend
on ``--workers`` or on the backend: a local process pool (``process``) or Ray tasks (``ray``, the
``ray`` extra; a local Ray instance, or a running cluster at ``ray_address``).
"""

from __future__ import annotations

import csv
import io
import json
import re
import socket
import time
from concurrent.futures import as_completed
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from evaluate.io import atomic_write, write_json
from evaluate.workers import WORKER_ENVIRONMENT, single_threaded_pool

CHUNK = 100
DEFAULT_AGENTS = ("impc-ais-safe", "impc-ais-exploratory", "mpc-irl", "mpc-cv", "mpc-oracle", "ppo", "sac", "idm")
AIS_AGENTS = {"impc-ais-safe", "impc-ais-exploratory"}  # MPC agents that take model=
MPC_AGENTS = AIS_AGENTS | {"mpc-irl", "mpc-cv", "mpc-oracle"}
PAPER_TABLE_I = {  # DESIGN.md section 6: safe episodes of 5000
    ("impc-ais-safe", 0.6): 4984, ("impc-ais-safe", 0.8): 4996, ("impc-ais-safe", 1.0): 5000,
    ("impc-ais-exploratory", 0.6): 4578, ("impc-ais-exploratory", 0.8): 4793, ("impc-ais-exploratory", 1.0): 4971,
}
COLUMNS = ("agent", "rho", "episodes", "safe", "safe_pct", "collision_pct", "mean_travel_time", "mean_energy",
           "rms_jerk", "median_pet", "decision_ms_median", "decision_ms_p95")


def rows_of(agents, rhos) -> list[tuple[str, float | None]]:
    """The (agent, rho) rows: every rho for MPC agents, ``None`` for the others."""
    return [(a, r) for a in agents for r in (rhos if a in MPC_AGENTS else [None])]


def run_chunk(agent: str, rho: float | None, seeds: list[int]) -> dict[str, Any]:
    """Episode records and per-step decision times (s, amortised over the batch) of one chunk."""
    from agents import load_agent
    from evaluate.rollouts import run_vectorised
    from merge_env.config import default_config

    kwargs = {} if rho is None else {"rho": rho}
    timings: list[float] = []

    def make(env):
        return _Timed(load_agent(agent, env=env, **kwargs), timings)

    records = run_vectorised(make, seeds, default_config(), n_envs=len(seeds), progress=False)
    for seed, r in zip(seeds, records):
        r["seed"] = seed
    return {"records": records, "decision_s": timings}


class _Timed:
    """An agent whose ``predict`` calls are timed, per observation of the batch."""

    def __init__(self, agent, timings: list[float]):
        self.agent, self.timings = agent, timings

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        start = time.perf_counter()
        out = self.agent.predict(observation, state, episode_start, deterministic)
        self.timings.append((time.perf_counter() - start) / max(1, len(np.atleast_2d(observation))))
        return out

    def __getattr__(self, name):
        return getattr(self.agent, name)


def _chunk_path(out: Path, agent: str, rho, seed: int, index: int) -> Path:
    return out / "chunks" / f"{agent}_rho{rho}_seed{seed}_{index:04d}.json"


def _task(args) -> tuple[tuple, dict]:
    agent, rho, seeds, index = args
    return (agent, rho, index), run_chunk(agent, rho, seeds)


BACKENDS = ("process", "ray")


def benchmark(agents=DEFAULT_AGENTS, rhos=(0.6, 0.8, 1.0), episodes: int = 100, seed: int = 0, workers: int = 1,
              out: str | Path = "benchmark", progress: bool = True, check_ipopt: int = 0, backend: str = "process",
              ray_address: str | None = None) -> dict[str, Any]:
    """Run (or resume) the benchmark and write its table, records and figures under ``out``.

    Args:
        agents: registered agent names, one row each (MPC agents: one row per rho).
        rhos: the MPC agents' look-ahead rho, s.
        episodes: episodes a row; episode ``i`` is ``reset(seed=seed + i)``.
        workers: processes (``process``) or CPUs of the local Ray instance (``ray``).
        out: output directory; finished chunks in it are reused.
        check_ipopt: also time the first ``n`` episodes of the first MPC row through the
            one-episode-at-a-time IPOPT loop, after checking it gives the same outcomes.
        backend: ``process`` or ``ray``.
        ray_address: with ``ray``, the address of a running cluster (``None``: start a local one).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    out = Path(out)
    rows = rows_of(agents, rhos)
    chunks = [(i, list(range(seed + i * CHUNK, seed + min((i + 1) * CHUNK, episodes)))) for i in range(-(-episodes // CHUNK))]
    results: dict[tuple, dict] = {}
    todo = []
    for agent, rho in rows:
        for i, seeds in chunks:
            path = _chunk_path(out, agent, rho, seed, i)
            if path.exists():
                results[(agent, rho, i)] = json.loads(path.read_text())
            else:
                todo.append((agent, rho, seeds, i))
    start = time.perf_counter()
    with tqdm(total=len(rows) * episodes, initial=sum(len(r["records"]) for r in results.values()),
              disable=not progress, desc="benchmark episodes") as bar:
        for key, result in _run_tasks(todo, workers, backend, ray_address):
            write_json(_chunk_path(out, key[0], key[1], seed, key[2]), result)
            results[key] = result
            bar.update(len(result["records"]))
    table = [summarise_row(agent, rho, [results[(agent, rho, i)] for i, _ in chunks]) for agent, rho in rows]
    write_outputs(out, table, results, rows, chunks)
    summary = {"episodes": episodes, "seed": seed, "rows": table, "seconds": time.perf_counter() - start,
               "paper_table_i": {f"{a} rho={r}": n for (a, r), n in PAPER_TABLE_I.items()}}
    if check_ipopt:
        summary["ipopt_check"] = ipopt_check(rows, seed, check_ipopt, results)
    write_json(out / "summary.json", summary)
    return summary


def ipopt_check(rows, seed: int, n: int, results) -> dict[str, Any]:
    """Rerun the first ``n`` episodes of the first MPC row one at a time with IPOPT, check that the
    outcomes match the batched run's, and compare the time per episode."""
    from agents import load_agent
    from evaluate.rollouts import run_sequential
    from merge_env.config import default_config

    agent, rho = next(((a, r) for a, r in rows if a in MPC_AGENTS), (None, None))
    if agent is None:
        return {"skipped": "no MPC agent among the rows"}
    seeds = list(range(seed, seed + n))
    start = time.perf_counter()
    batched = run_chunk(agent, rho, seeds)["records"]
    t_batched = time.perf_counter() - start
    start = time.perf_counter()
    ipopt = run_sequential(lambda env: load_agent(agent, env=env, rho=rho, solver="ipopt"), seeds, default_config(), progress=False)
    t_ipopt = time.perf_counter() - start
    same = [a["unsafe"] == b["unsafe"] and a["order"] == b["order"]
            and abs(np.nan_to_num(a["travel_time"]) - np.nan_to_num(b["travel_time"])) < 1e-3 for a, b in zip(batched, ipopt)]
    return {"agent": agent, "rho": rho, "episodes": n, "same_outcomes": int(sum(same)),
            "batched_seconds": t_batched, "ipopt_seconds": t_ipopt, "speed_ratio": t_ipopt / t_batched}


def _run_tasks(todo, workers: int, backend: str = "process", ray_address: str | None = None):
    """``(key, result)`` of every task, in the order they finish."""
    if backend == "ray":
        yield from _run_ray(todo, workers, ray_address)
    elif workers <= 1:
        for t in todo:
            yield _task(t)
    else:
        with single_threaded_pool(workers) as pool:
            futures = [pool.submit(_task, t) for t in todo]
            for future in as_completed(futures):
                yield future.result()


def _check_reachable(address: str | None) -> None:
    """Fail at once, naming the address, where a ``HOST:PORT`` cluster address does not answer
    (Ray itself retries for minutes).  ``auto`` and ``ray://`` addresses are left to Ray."""
    match = re.fullmatch(r"([\w.\-]+):(\d+)", address or "")
    if match is None:
        return
    try:
        socket.create_connection((match.group(1), int(match.group(2))), timeout=3.0).close()
    except OSError as err:
        raise ValueError(f"no Ray cluster answers at --ray-address {address} ({err})") from None


def _run_ray(todo, workers: int, address: str | None):
    """The tasks as Ray tasks; the results come back to this process, which alone writes files
    (a cluster's nodes need not share its disk, only have merge-ramp installed)."""
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs Ray: pip install 'merge-ramp[ray]'") from None
    started = not ray.is_initialized()
    if started:
        _check_reachable(address)
        local = {"num_cpus": max(1, workers), "include_dashboard": False} if address is None else {}
        ray.init(address=address, log_to_driver=False, runtime_env={"env_vars": WORKER_ENVIRONMENT}, **local)
    try:
        task = ray.remote(num_cpus=1)(_task)
        pending = [task.remote(t) for t in todo]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        if started:
            ray.shutdown()


def summarise_row(agent: str, rho, parts: list[dict]) -> dict[str, Any]:
    """The table's columns for one row from its chunks."""
    rec = [r for p in parts for r in p["records"]]
    dec = np.array([t for p in parts for t in p["decision_s"]]) * 1e3
    col = lambda k: np.array([r[k] for r in rec], float)  # noqa: E731
    safe = int(np.sum(~col("unsafe").astype(bool)))
    return {
        "agent": agent, "rho": rho, "episodes": len(rec), "safe": safe, "safe_pct": 100.0 * safe / len(rec),
        "collision_pct": 100.0 * float(np.mean(col("collision"))), "mean_travel_time": float(np.nanmean(col("travel_time"))),
        "mean_energy": float(np.mean(col("energy"))), "rms_jerk": float(np.sqrt(np.mean(col("jerk_rms") ** 2))),
        "median_pet": float(np.nanmedian(col("pet"))), "decision_ms_median": float(np.median(dec)),
        "decision_ms_p95": float(np.percentile(dec, 95)),
    }


def markdown_table(table: list[dict]) -> str:
    """The table as Markdown, with the paper's Table I beside the AIS rows where it has them."""
    head = ["agent", "ρ", "safe", "safe %", "collision %", "travel time (s)", "energy", "RMS jerk", "median PET (s)",
            "decision ms (median / p95)", "paper Table I (of 5000)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in table:
        paper = PAPER_TABLE_I.get((r["agent"], r["rho"]))
        cells = [r["agent"], "-" if r["rho"] is None else f"{r['rho']:g}", f"{r['safe']}/{r['episodes']}",
                 f"{r['safe_pct']:.1f}", f"{r['collision_pct']:.1f}", f"{r['mean_travel_time']:.2f}", f"{r['mean_energy']:.2f}",
                 f"{r['rms_jerk']:.2f}", f"{r['median_pet']:.2f}", f"{r['decision_ms_median']:.3f} / {r['decision_ms_p95']:.3f}",
                 "" if paper is None else f"{paper} ({100 * paper / 5000:.1f} %)"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, table, results, rows, chunks) -> None:
    atomic_write(out / "table.md", lambda tmp: Path(tmp).write_text(markdown_table(table)))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=COLUMNS)
    writer.writeheader()
    writer.writerows(table)
    atomic_write(out / "table.csv", lambda tmp: Path(tmp).write_text(buffer.getvalue()))
    episodes = io.StringIO()
    keys = None
    for agent, rho in rows:
        for i, _ in chunks:
            for r in results[(agent, rho, i)]["records"]:
                row = {"agent": agent, "rho": rho, **r}
                if keys is None:
                    keys = list(row)
                    w = csv.DictWriter(episodes, fieldnames=keys)
                    w.writeheader()
                w.writerow(row)
    atomic_write(out / "episodes.csv", lambda tmp: Path(tmp).write_text(episodes.getvalue()))
    _rho_figure(out / "safety_vs_rho.png", table)
    agent = next((a for a, _ in rows if a in AIS_AGENTS), rows[0][0])
    for preset in ("aggressive", "conservative"):
        _trajectory_figure(out / f"trajectories_{preset}.png", agent, preset)


def _trajectory_figure(path: Path, agent: str, preset: str) -> None:
    """The paper's Fig. 4-5: ``agent`` against a preset driver from a fixed initial state."""
    import gymnasium as gym

    from agents import load_agent
    from evaluate.plots import episode_figure, save_figure
    from evaluate.simulate import run_episode
    from merge_env.driver import preset as driver_preset

    env = gym.make("MergeRamp-v0")
    options = {"driver": driver_preset(preset).to_dict(), "state": (0.0, 12.0, 0.0, 12.0)}  # as in the driver tests
    record = run_episode(env, load_agent(agent, env=env), seed=0, options=options)
    save_figure(episode_figure(record, env.unwrapped.config, f"{agent} vs the {preset} driver"), path)


def _rho_figure(path: Path, table) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from evaluate.plots import save_figure

    fig = Figure(figsize=(9, 3.5))
    FigureCanvasAgg(fig)
    a, b = fig.subplots(1, 2)
    for agent in dict.fromkeys(r["agent"] for r in table):
        rs = [r for r in table if r["agent"] == agent]
        x = [r["rho"] for r in rs if r["rho"] is not None]
        if x:
            a.plot(x, [r["safe_pct"] for r in rs], marker="o", label=agent)
            b.plot(x, [r["mean_travel_time"] for r in rs], marker="o", label=agent)
        else:
            a.axhline(rs[0]["safe_pct"], ls="--", lw=1, label=agent, color="0.5")
            b.axhline(rs[0]["mean_travel_time"], ls="--", lw=1, color="0.5")
    a.set_xlabel("ρ (s)")
    a.set_ylabel("safe episodes (%)")
    b.set_xlabel("ρ (s)")
    b.set_ylabel("mean travel time (s)")
    a.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
