"""A falsifier: a search for the episode in which an agent comes closest to a collision.

Random episodes show how often a controller fails on the benchmark's distribution, not whether a
failure can be found.  :func:`falsify` searches the benchmark's support instead: the initial
``z1, v1, z2, v2`` and the driver's ``log10 w1, log10 w2, v_ref``, each within the range the
benchmark draws it from, for the smallest ``min_conflict_distance``.  The optimiser is CMA-ES
(the ``cma`` package) on the unit cube of those seven numbers, each generation a batch of
episodes in one vector env.  Every evaluated episode is saved as it is evaluated; a rerun of the
same command replays the saved ones (CMA-ES is deterministic for its seed and the fitnesses it
is told), so it resumes where it stopped and gives the same result.  Random sampling of the same
box with the same budget runs beside it, as the baseline.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

import cma
import gymnasium as gym
import numpy as np
from tqdm import tqdm

from agents import agent_spec, load_agent
from evaluate.plots import episode_figure
from merge_env import __version__
from merge_env.config import MergeRampConfig, default_config
from train.jobs.files import save_figure, to_jsonable, write_json
from train.jobs.outputs import OutputDir
from train.rollouts import run_episode, run_vectorised

DIMENSIONS = ("z1", "v1", "z2", "v2", "log10_w1", "log10_w2", "v_ref")


def search_box(config: MergeRampConfig) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (7,) of the benchmark's initial states and drivers."""
    c, d = config, config.driver_distribution
    lows = [c.init_z1[0], c.init_v1[0], c.init_z2[0], c.init_v2[0], *d.lows]
    highs = [c.init_z1[1], c.init_v1[1], c.init_z2[1], c.init_v2[1], *d.highs]
    return np.array(lows, float), np.array(highs, float)


def reset_options(point: np.ndarray, config: MergeRampConfig) -> dict[str, Any]:
    """The reset options of the episode at ``point`` (7,) of the search box."""
    z1, v1, z2, v2, lw1, lw2, v_ref = (float(x) for x in point)
    return {
        "state": (z1, v1, z2, v2),
        "driver": {"w1": 10.0**lw1, "w2": 10.0**lw2, "w3": config.driver_distribution.w3, "v_ref": v_ref},
    }


def falsify(
    agent: str,
    rho: float | None = None,
    budget: int = 2000,
    seed: int = 0,
    out: str | Path = "falsify",
    population: int = 32,
    progress: bool = True,
    random_budget: int | None = None,
) -> dict[str, Any]:
    """Search for ``agent``'s worst episode within ``budget`` episodes; write the results under ``out``.

    Args:
        agent: a registered agent; ``rho`` (s) for an MPC agent.
        budget: episodes the search may run (CMA-ES).
        seed: CMA-ES's and the random baseline's seed.
        population: episodes a CMA-ES generation (run together in one vector env).
        random_budget: episodes of the random-sampling baseline (default ``budget``; 0 runs none).

    Returns:
        The summary also written to ``out/summary.json``: the worst episodes (their reset
        options and metrics), the best distance after each generation, and the episodes each
        method needed to find the first unsafe one.
    """
    spec = agent_spec(agent)
    if rho is not None and not spec.takes_rho:
        raise ValueError(f"rho is for the MPC agents, not {agent}")
    if not (isinstance(budget, int) and budget >= population):
        raise ValueError(f"budget must be an integer >= the population ({population}), got {budget!r}")
    random_budget = budget if random_budget is None else random_budget
    if not (isinstance(random_budget, int) and (random_budget == 0 or random_budget >= population)):
        raise ValueError(f"random_budget must be 0 or an integer >= the population ({population}), got {random_budget}")
    config = default_config()
    options = {} if rho is None else {"rho": rho}
    with OutputDir(out, "falsify") as out:
        cache = _Cache(out / "evaluations.json", _identity(agent, options, seed, population, config))
        evaluate = _Evaluator(agent, options, config, cache)
        cma_run = _cma_search(evaluate, budget, seed, population, progress)
        random_run = _random_search(evaluate, random_budget, seed, population, progress)
        summary = _summary(agent, rho, budget, seed, config, cma_run, random_run)
        write_json(out / "summary.json", summary)
        save_figure(progress_figure(cma_run, random_run, config.r_safe, agent), out / "progress.png")
        save_figure(_worst_figure(agent, options, summary["worst"][0], config), out / "worst_episode.png")
    return summary


@dataclasses.dataclass
class _Run:
    """One search's evaluated points (unit cube) and their minimum conflict distances, in order."""

    points: list[np.ndarray]
    distances: list[float]
    metrics: list[dict]


def _cma_search(evaluate, budget: int, seed: int, population: int, progress: bool) -> _Run:
    es = cma.CMAEvolutionStrategy(
        7 * [0.5],
        0.3,
        {
            "bounds": [0, 1],
            "popsize": population,
            "seed": seed + 1,
            "verbose": -9,
            "tolfun": 0,
            "tolx": 0,
            "tolflatfitness": 1000,
        },
    )
    run = _Run([], [], [])
    for _ in tqdm(range(budget // population), disable=not progress, desc="CMA-ES generations"):
        points = np.clip(np.array(es.ask()), 0.0, 1.0)
        metrics = evaluate("cma", points)
        es.tell(list(points), [m["min_conflict_distance"] for m in metrics])
        run.points += list(points)
        run.metrics += metrics
        run.distances += [m["min_conflict_distance"] for m in metrics]
    return run


def _random_search(evaluate, budget: int, seed: int, population: int, progress: bool) -> _Run:
    rng = np.random.default_rng(seed)
    run = _Run([], [], [])
    for _ in tqdm(range(budget // population), disable=not progress, desc="random batches"):
        points = rng.random((population, 7))
        metrics = evaluate("random", points)
        run.points += list(points)
        run.metrics += metrics
        run.distances += [m["min_conflict_distance"] for m in metrics]
    return run


class _Evaluator:
    """Runs a batch of points as episodes, or replays them from the cache."""

    def __init__(self, agent: str, options: dict, config: MergeRampConfig, cache: _Cache):
        self.agent, self.options, self.config, self.cache = agent, options, config, cache
        self.lows, self.highs = search_box(config)
        self.batches = {"cma": 0, "random": 0}

    def __call__(self, method: str, points: np.ndarray) -> list[dict]:
        key = f"{method}-{self.batches[method]}"
        self.batches[method] += 1
        cached = self.cache.get(key, points)
        if cached is not None:
            return cached
        opts = [reset_options(self.lows + (self.highs - self.lows) * p, self.config) for p in points]
        metrics = run_vectorised(
            lambda env: load_agent(self.agent, env=env, **self.options),
            [0] * len(points),
            self.config,
            n_envs=len(points),
            progress=False,
            options=opts,
        )
        metrics = json.loads(json.dumps(to_jsonable(metrics)))
        self.cache.put(key, points, metrics)
        return metrics


class _Cache:
    """Evaluated batches on disk, keyed by method and batch number, for the run ``identity``."""

    def __init__(self, path: Path, identity: str):
        self.path, self.identity = path, identity
        self.batches: dict[str, dict] = {}
        if path.exists():
            try:
                saved = json.loads(path.read_text())
            except (OSError, ValueError):
                raise ValueError(f"{path}: unreadable falsifier cache; delete it to start over") from None
            if saved.get("identity") == identity:
                self.batches = saved.get("batches", {})

    def get(self, key: str, points: np.ndarray) -> list[dict] | None:
        batch = self.batches.get(key)
        if batch is None or not np.allclose(batch["points"], points, rtol=0, atol=1e-12):
            return None
        return batch["metrics"]

    def put(self, key: str, points: np.ndarray, metrics: list[dict]) -> None:
        self.batches[key] = {"points": points.tolist(), "metrics": metrics}
        write_json(self.path, {"identity": self.identity, "batches": self.batches})


def _identity(agent, options, seed, population, config) -> str:
    text = json.dumps(
        {
            "agent": agent,
            "options": options,
            "seed": seed,
            "population": population,
            "config": to_jsonable(dataclasses.asdict(config)),
            "version": __version__,
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _first_unsafe(run: _Run, r_safe: float) -> int | None:
    hits = [i for i, d in enumerate(run.distances) if d < r_safe]
    return hits[0] + 1 if hits else None


def _summary(agent, rho, budget, seed, config, cma_run: _Run, random_run: _Run, keep: int = 10) -> dict:
    lows, highs = search_box(config)
    order = np.argsort(cma_run.distances, kind="stable")[:keep]
    worst = [
        {
            "options": reset_options(lows + (highs - lows) * cma_run.points[i], config),
            "metrics": cma_run.metrics[i],
            "episode": int(i) + 1,
        }
        for i in order
    ]
    return {
        "agent": agent,
        "rho": rho,
        "budget": budget,
        "seed": seed,
        "dimensions": list(DIMENSIONS),
        "worst": worst,
        "cma": {
            "episodes": len(cma_run.distances),
            "best_distance": float(min(cma_run.distances)),
            "episodes_to_first_unsafe": _first_unsafe(cma_run, config.r_safe),
            "unsafe_found": int(np.sum(np.array(cma_run.distances) < config.r_safe)),
        },
        "random": {
            "episodes": len(random_run.distances),
            "best_distance": float(min(random_run.distances)) if random_run.distances else None,
            "episodes_to_first_unsafe": _first_unsafe(random_run, config.r_safe),
            "unsafe_found": int(np.sum(np.array(random_run.distances) < config.r_safe)),
        },
        "best_so_far": {
            "cma": np.minimum.accumulate(cma_run.distances).tolist(),
            "random": np.minimum.accumulate(random_run.distances).tolist(),
        },
    }


def progress_figure(cma_run: _Run, random_run: _Run, r_safe: float, agent: str):
    """The best (smallest) conflict distance found against episodes tried, both searches."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4), constrained_layout=True)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for run, label in ((cma_run, "CMA-ES"), (random_run, "random sampling")):
        if not run.distances:
            continue
        ax.plot(np.arange(1, len(run.distances) + 1), np.minimum.accumulate(run.distances), label=label)
    ax.axhline(r_safe, color="tab:orange", ls="--", lw=1, label=f"r_safe = {r_safe:g} m")
    ax.set_xlabel("episodes tried")
    ax.set_ylabel("smallest min_conflict_distance found (m)")
    ax.set_title(f"falsifying {agent}")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig


def _worst_figure(agent: str, options: dict, worst: dict, config: MergeRampConfig):
    env = gym.make("MergeRamp-v0", config=config)
    record = run_episode(env, load_agent(agent, env=env, **options), seed=0, options=worst["options"])
    d = record.metrics["min_conflict_distance"]
    return episode_figure(record, config, f"{agent}: the worst episode found (min distance {d:.2f} m)")
