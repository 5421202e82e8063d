"""The benchmark: registered agents side by side on common episodes, and the paper's Table I.

Every row runs the same episodes: episode ``i`` is ``reset(seed=seed + i)``, so initial states
and drivers are shared (common random numbers).  MPC agents run at every ``rho``; the others once.
Work is split into chunks of :data:`CHUNK` episodes, each run in its own vector env and saved
atomically under ``OUT/chunks`` as it arrives.  A chunk file is named by the hash of everything
that defines it (:func:`chunk_key`: the agent and its options, the fingerprint of its model, the
scenario config, the episode range and the package version), so a rerun reuses exactly the
chunks that match and recomputes the rest, and the table depends neither on ``--workers``, nor on
the backend, nor on how often the run was interrupted.  The tables and figures are made by
:mod:`evaluate.report`.

With ``drivers``, every agent runs against every named family of human drivers on the same
seeds (:data:`DRIVERS`: the IRL driver, the ``idm`` and replay families of MergeRamp-v0, and
SUMO's drivers in MergeRampSumo-v0), and the report is one table with a column block per family
and a heat map of safe % (:func:`evaluate.report.write_matrix`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agents import agent_spec, benchmark_agents, load_agent
from agents.mpc_problem import RHO_RANGE
from agents.shipped import ais_path, sb3_policy_dir
from evaluate.report import PAPER_TABLE_I, write_matrix, write_outputs
from evaluate.warmup import KERNEL_GROUPS, warm
from merge_env import __version__
from merge_env.config import MergeRampConfig, default_config, make_config
from merge_env.files import MiB, read_regular_file
from merge_env.human import IRL
from merge_env.registration import ENV_ID, ENV_IDS, SUMO_ENV_ID
from train.families import DRIVERS, SUMO
from train.families import driver_setting as family_setting
from train.jobs.executor import BACKENDS, run_tasks
from train.jobs.files import to_jsonable, write_json
from train.jobs.outputs import OutputDir
from train.rollouts import run_rounds, run_sequential, run_vectorised

CHUNK = 100
MAX_CHUNK_BYTES = 64 * MiB  # far above the JSON record of a chunk of CHUNK episodes
ENVS = ENV_IDS
"""The envs the benchmark runs in: MergeRamp-v0 (in vector envs), MergeRampSumo-v0 (one episode at a
time, SUMO's simulation being one per process)."""


def driver_setting(driver: str) -> tuple[str, MergeRampConfig]:
    """The env and the config of the episodes against the driver family ``driver`` (of
    :data:`~train.families.DRIVERS`)."""
    env, fields = family_setting(driver)
    return env, make_config(fields) if fields else default_config()


class BenchmarkError(ValueError):
    """A benchmark chunk on disk is corrupt or not what its name says."""


@dataclasses.dataclass(frozen=True)
class Chunk:
    """One unit of work: ``seeds`` of one row (``agent`` at ``rho``, ``None`` for non-MPC agents)."""

    agent: str
    rho: float | None
    seeds: tuple[int, ...]
    key: str
    env: str = ENV_ID
    driver: str = IRL


def rows_of(agents, rhos) -> list[tuple[str, float | None]]:
    """The (agent, rho) rows: every rho for MPC agents, ``None`` for the others."""
    return [(a, r) for a in agents for r in (rhos if agent_spec(a).takes_rho else [None])]


def chunk_key(agent: str, rho: float | None, seeds: range, config: MergeRampConfig, env: str = ENV_ID) -> str:
    """The identity of a chunk: a SHA-256 over everything its result depends on."""
    identity = {
        **({} if env == ENV_ID else {"env": env}),  # MergeRamp-v0 chunks keep their 0.2.0 names
        "agent": agent,
        "options": {} if rho is None else {"rho": rho},
        "model": model_fingerprint(agent),
        "config": to_jsonable(dataclasses.asdict(config)),
        "seeds": [seeds.start, seeds.stop],
        "version": __version__,
    }
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def model_fingerprint(agent: str) -> str | None:
    """SHA-256 of the files of the model an agent loads by default (``None`` for agents without one)."""
    spec = agent_spec(agent)
    if spec.default_model is not None:
        files = [ais_path(spec.default_model)]
    elif spec.takes_path:
        files = sorted(p for p in sb3_policy_dir(agent).glob("policy.*"))
    else:
        return None
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.read_bytes())
    return digest.hexdigest()


def run_chunk(chunk: Chunk) -> dict[str, Any]:
    """Episode records and per-step decision times (s, amortised over the batch) of one chunk."""
    kwargs = {} if chunk.rho is None else {"rho": chunk.rho}
    timings: list[float] = []

    def make(env):
        return _Timed(load_agent(chunk.agent, env=env, **kwargs), timings)

    config = driver_setting(chunk.driver)[1]
    if chunk.env == ENV_ID:
        records = run_vectorised(make, chunk.seeds, config, n_envs=len(chunk.seeds), progress=False)
    else:
        records = run_rounds(make, chunk.seeds, config, chunk.env, n_envs=len(chunk.seeds), progress=False)
    for seed, r in zip(chunk.seeds, records):
        r["seed"] = seed
    # Through JSON and back, so that a fresh result and a reloaded one are the same values.
    return json.loads(json.dumps(to_jsonable({"key": chunk.key, "records": records, "decision_s": timings})))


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


def plan_chunks(rows, episodes: int, seed: int, driver: str = IRL) -> dict[tuple, list[Chunk]]:
    """Each row's chunks against the family ``driver``, in episode order."""
    env, config = driver_setting(driver)
    spans = [range(seed + i, seed + min(i + CHUNK, episodes)) for i in range(0, episodes, CHUNK)]
    return {
        (a, r): [Chunk(a, r, tuple(s), chunk_key(a, r, s, config, env), env, driver) for s in spans] for a, r in rows
    }


def chunk_path(out: Path, chunk: Chunk) -> Path:
    rho = "" if chunk.rho is None else f"_rho{chunk.rho:g}"
    driver = "" if chunk.driver in (IRL, SUMO) else f"_{chunk.driver}"  # SUMO's chunks keep their names
    return out / "chunks" / f"{chunk.agent}{rho}{driver}_{chunk.seeds[0]}-{chunk.seeds[-1]}_{chunk.key[:16]}.json"


def read_chunk(path: Path, chunk: Chunk) -> dict[str, Any]:
    """A saved chunk, checked to be the one ``chunk`` names.

    Raises:
        BenchmarkError: naming the file, if it is unreadable, empty, or for other episodes.
    """
    try:
        result = json.loads(read_regular_file(path, MAX_CHUNK_BYTES, BenchmarkError))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise BenchmarkError(
            f"{path}: corrupt benchmark chunk ({type(err).__name__}); delete it to recompute it"
        ) from None
    records = result.get("records") if isinstance(result, dict) else None
    if (
        not isinstance(records, list)
        or result.get("key") != chunk.key
        or [r.get("seed") for r in records if isinstance(r, dict)] != list(chunk.seeds)
    ):
        raise BenchmarkError(f"{path}: not the chunk its name says (episodes or key differ); delete it to recompute it")
    return result


def benchmark(
    agents=None,
    rhos=(0.6, 0.8, 1.0),
    episodes: int = 100,
    seed: int = 0,
    workers: int = 1,
    out: str | Path = "benchmark",
    progress: bool = True,
    check_ipopt: int = 0,
    backend: str = "process",
    ray_address: str | None = None,
    env: str = ENV_ID,
    drivers=None,
) -> dict[str, Any]:
    """Run (or resume) the benchmark and write its table, records and figures under ``out``.

    Args:
        agents: registered agent names, one row each (MPC agents: one row per rho); ``None``: the
            default rows (:func:`agents.benchmark_agents`).
        rhos: the MPC agents' look-ahead rho, s, each in :data:`agents.mpc_problem.RHO_RANGE`.
        episodes: episodes a row (>= 1); episode ``i`` is ``reset(seed=seed + i)``.
        workers: processes (``process``) or CPUs of the local Ray instance (``ray``).
        out: output directory; matching chunks in it are reused.
        check_ipopt: also time the first ``n`` episodes of the first MPC row through the
            one-episode-at-a-time IPOPT loop, after checking it gives the same outcomes.
        backend: ``process`` or ``ray``.
        ray_address: with ``ray``, the address of a running cluster (``None``: start a local one).
        env: one of :data:`ENVS`. In MergeRampSumo-v0 the HDV is SUMO's and the privileged agents,
            which read the IRL driver, have none to read; ``None`` agents are then the default rows
            less those.
        drivers: families of :data:`DRIVERS` to run every agent against (the matrix report);
            ``None``: the drivers of ``env`` alone. Privileged agents run against ``irl`` only.
    """
    blocks = _blocks(env, drivers)
    if agents is None:
        agents = [a for a in benchmark_agents() if blocks != [SUMO] or not agent_spec(a).privileged]
    agents = list(agents)
    _check_arguments(agents, rhos, episodes, workers, backend, ray_address, check_ipopt)
    if drivers is None:
        _check_env(env, agents, check_ipopt)
    elif check_ipopt and blocks != [IRL]:
        raise ValueError("--check-ipopt compares the MergeRamp-v0 paths of the IRL drivers: run it without --drivers")
    plan = {
        (d, a, r): chunks
        for d in blocks
        for (a, r), chunks in plan_chunks(rows_of(_agents_for(d, agents), rhos), episodes, seed, d).items()
    }
    with OutputDir(out, "benchmark") as out:
        start = time.perf_counter()
        results = _run_plan(out, plan, episodes, workers, backend, ray_address, progress)
        summary = {"episodes": episodes, "seed": seed, "env": env}
        if drivers is None:
            ordered = {(a, r): [results[c.key] for c in chunks] for (_, a, r), chunks in plan.items()}
            summary["rows"] = write_outputs(out, ordered, irl_drivers=env == ENV_ID)
        else:
            ordered = {row: [results[c.key] for c in chunks] for row, chunks in plan.items()}
            summary["drivers"] = blocks
            summary["rows"] = write_matrix(out, ordered, blocks)
        summary["seconds"] = time.perf_counter() - start
        summary["paper_table_i"] = {f"{a} rho={r}": n for (a, r), n in PAPER_TABLE_I.items()}
        if check_ipopt:
            summary["ipopt_check"] = ipopt_check(rows_of(agents, rhos), seed, check_ipopt, default_config())
        write_json(out / "summary.json", summary)
    return summary


def _blocks(env: str, drivers) -> list[str]:
    """The driver families a run has: ``drivers``, or the one of ``env``."""
    if drivers is None:
        return [SUMO if env == SUMO_ENV_ID else IRL]
    if env != ENV_ID:
        raise ValueError(f"--drivers names each family's env itself (sumo: {SUMO_ENV_ID}); leave --env out")
    drivers = list(dict.fromkeys(drivers))
    unknown = [d for d in drivers if d not in DRIVERS]
    if unknown or not drivers:
        raise ValueError(f"unknown driver families {unknown}; choose from {list(DRIVERS)}")
    return drivers


def _agents_for(driver: str, agents: list[str]) -> list[str]:
    """The agents of a family's block: privileged agents read IRL weights, which only ``irl`` has."""
    return [a for a in agents if driver == IRL or not agent_spec(a).privileged]


def _run_plan(out: Path, plan: dict, episodes: int, workers, backend, ray_address, progress) -> dict[str, dict]:
    """Every chunk's result, reusing those saved under ``out`` and saving the new ones as they come."""
    results, todo = {}, []
    for chunks in plan.values():
        for c in chunks:
            path = chunk_path(out, c)
            if path.exists():
                results[c.key] = read_chunk(path, c)
            else:
                todo.append(c)
    if progress and results:
        tqdm.write(f"benchmark: resuming, {len(results)} of {len(results) + len(todo)} chunks read from {out}/chunks")
    with (
        tqdm(
            total=len(plan) * episodes,
            initial=sum(len(r["records"]) for r in results.values()),
            disable=not progress,
            desc="benchmark episodes",
        ) as bar,
        contextlib.closing(
            run_tasks(run_chunk, todo, workers, backend, ray_address, (warm, KERNEL_GROUPS))
        ) as finished,
    ):
        for i, result in finished:
            write_json(chunk_path(out, todo[i]), result)
            results[todo[i].key] = result
            bar.update(len(result["records"]))
    return results


def check_agents_for_env(env: str, agents) -> None:
    """Refuse an unknown env, and agents that read the IRL driver in an env without one."""
    if env not in ENVS:
        raise ValueError(f"unknown env {env!r}; agents run in {list(ENVS)}")
    privileged = [a for a in agents if agent_spec(a).privileged]
    if env != ENV_ID and privileged:
        raise ValueError(f"{', '.join(privileged)} read the IRL driver, which {env} has not: leave them out")


def _check_env(env: str, agents, check_ipopt: int) -> None:
    check_agents_for_env(env, agents)
    if env != ENV_ID and check_ipopt:
        raise ValueError(f"--check-ipopt compares the MergeRamp-v0 paths, not {env}'s")


def _check_arguments(agents, rhos, episodes, workers, backend, ray_address, check_ipopt) -> None:
    if not agents:
        raise ValueError("no agents given")
    for a in agents:
        agent_spec(a)  # names an unknown agent
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {list(BACKENDS)}")
    if ray_address is not None and backend != "ray":
        raise ValueError("--ray-address is for --backend ray")
    lo, hi = RHO_RANGE
    bad = [r for r in rhos if not (isinstance(r, (int, float)) and lo <= r <= hi)]
    if bad or not rhos:
        raise ValueError(f"rho must be in [{lo:g}, {hi:g}] s, got {list(rhos)}")
    if isinstance(check_ipopt, bool) or not (isinstance(check_ipopt, int) and check_ipopt >= 0):
        raise ValueError(f"check_ipopt must be an integer >= 0, got {check_ipopt!r}")
    if check_ipopt and not any(agent_spec(a).takes_rho for a in agents):
        raise ValueError("--check-ipopt reruns an MPC row through IPOPT, and no MPC agent is among the agents")


def ipopt_check(rows, seed: int, n: int, config: MergeRampConfig) -> dict[str, Any]:
    """Rerun the first ``n`` episodes of the first MPC row one at a time with IPOPT, check that the
    outcomes match the batched run's, and compare the time per episode."""
    agent, rho = next(((a, r) for a, r in rows if r is not None), (None, None))
    if agent is None:
        return {"skipped": "no MPC agent among the rows"}
    seeds = tuple(range(seed, seed + n))
    start = time.perf_counter()
    batched = run_chunk(Chunk(agent, rho, seeds, ""))["records"]
    t_batched = time.perf_counter() - start
    start = time.perf_counter()
    ipopt = run_sequential(
        lambda env: load_agent(agent, env=env, rho=rho, solver="ipopt"), seeds, config, progress=False
    )
    t_ipopt = time.perf_counter() - start
    same = [
        a["unsafe"] == b["unsafe"] and a["order"] == b["order"] and _same_time(a["travel_time"], b["travel_time"])
        for a, b in zip(batched, ipopt)
    ]
    return {
        "agent": agent,
        "rho": rho,
        "episodes": n,
        "same_outcomes": int(sum(same)),
        "batched_seconds": t_batched,
        "ipopt_seconds": t_ipopt,
        "speed_ratio": t_ipopt / t_batched,
    }


def _same_time(a: float | None, b: float | None) -> bool:
    """Travel times within 1 ms, or both missing (``None`` or NaN)."""
    a, b = (np.nan if x is None else x for x in (a, b))
    return bool(np.isnan(a) and np.isnan(b)) or abs(a - b) < 1e-3
