"""A falsifier: a search for the episode in which an agent comes closest to a collision.

Random episodes show how often a controller fails on the benchmark's distribution, not whether a
failure can be found.  :func:`falsify` searches the benchmark's support instead: the initial
``z1, v1, z2, v2`` and the driver's ``log10 w1, log10 w2, v_ref``, each within the range the
benchmark draws it from, for the smallest ``min_conflict_distance``.  The optimiser is CMA-ES
(the ``cma`` package) on the unit cube of those seven numbers, each generation a batch of
episodes in one vector env.  In MergeRampSumo-v0 the driver's numbers are the SUMO driver's
instead (:class:`~merge_env.sumo.drivers.SumoDriver`: its car-following model and gap acceptance,
each a stretch of the unit interval per choice, and its ranges), and episode ``k`` of the search
is ``reset(seed=k)``, whose seed draws the imperfect drivers' random deviations. Against another
family of MergeRamp-v0 (``driver``, :mod:`merge_env.human`) they are that family's parameters,
each range stretched over the unit interval (``from_unit``): the IDM's six, or a replay's log and
its time offset (which also set the HDV's initial state, so ``z2, v2`` are not searched).

Every evaluated episode is saved as it is evaluated; a rerun of the same command replays the
saved ones (CMA-ES is deterministic for its seed and the fitnesses it is told), so it resumes
where it stopped and gives the same result.  Random sampling of the same box runs beside it, as
the baseline.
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
from evaluate.benchmark import check_agents_for_env, driver_setting
from evaluate.plots import episode_figure
from merge_env import __version__
from merge_env.config import MergeRampConfig
from merge_env.files import MiB, read_regular_file
from merge_env.human import IRL, make_human
from merge_env.registration import ENV_ID, SUMO_ENV_ID
from merge_env.sumo.drivers import SumoDriverDistribution
from train.families import SUMO
from train.jobs.files import save_figure, to_jsonable, write_json
from train.jobs.outputs import OutputDir
from train.rollouts import run_episode, run_rounds, run_vectorised

STATE = ("z1", "v1", "z2", "v2")
DIMENSIONS = (*STATE, "log10_w1", "log10_w2", "v_ref")
SUMO_CHOICES = ("model", "timegap_minor")  # drawn from lists: a unit stretch per choice
SUMO_RANGES = ("accel", "decel", "tau", "sigma", "min_gap", "desired_speed", "impatience")
MAX_CACHE_BYTES = 256 * MiB  # far above the cache of the largest search --budget allows
EPISODE_SEEDS = {"cma": 0, "random": 10**7}  # episode k of a search is reset(seed=base + k)


def dimensions(driver: str = IRL, config: MergeRampConfig | None = None) -> tuple[str, ...]:
    """The numbers searched over against the driver family ``driver``."""
    if driver == IRL:
        return DIMENSIONS
    if driver == SUMO:
        return (*STATE, *SUMO_CHOICES, *SUMO_RANGES)
    family = _family(driver, config)
    return (*(STATE[:2] if family.places_hdv else STATE), *family.PARAMETERS)


def _family(driver: str, config: MergeRampConfig | None):
    return make_human(driver, driver_setting(driver)[1] if config is None else config, 1)


def search_box(config: MergeRampConfig, driver: str = IRL) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds of the benchmark's initial states and drivers, one per dimension."""
    c = config
    lows = [c.init_z1[0], c.init_v1[0], c.init_z2[0], c.init_v2[0]]
    highs = [c.init_z1[1], c.init_v1[1], c.init_z2[1], c.init_v2[1]]
    if driver == IRL:
        lows, highs = lows + list(c.driver_distribution.lows), highs + list(c.driver_distribution.highs)
    elif driver == SUMO:
        d = SumoDriverDistribution()
        lows += [0.0, 0.0] + [getattr(d, name)[0] for name in SUMO_RANGES]
        highs += [1.0, 1.0] + [getattr(d, name)[1] for name in SUMO_RANGES]
    else:  # a family's parameters in the unit cube of its from_unit
        family = _family(driver, config)
        n = 2 if family.places_hdv else 4
        lows, highs = lows[:n] + [0.0] * family.n_draws, highs[:n] + [1.0] * family.n_draws
    return np.array(lows, float), np.array(highs, float)


def reset_options(point: np.ndarray, config: MergeRampConfig, driver: str = IRL, family=None) -> dict[str, Any]:
    """The reset options of the episode at ``point`` of the search box (``family``: the bound
    driver object of a family other than IRL and SUMO, made if not given)."""
    values = [float(x) for x in point]
    if driver == IRL:
        lw1, lw2, v_ref = values[4:]
        return {
            "state": tuple(values[:4]),
            "driver": {"w1": 10.0**lw1, "w2": 10.0**lw2, "w3": config.driver_distribution.w3, "v_ref": v_ref},
        }
    if driver == SUMO:
        d = SumoDriverDistribution()
        choices = [
            options[min(int(u * len(options)), len(options) - 1)]
            for u, options in zip(values[4:6], (d.models, d.timegap_minor))
        ]
        return {"state": tuple(values[:4]), "driver": dict(zip(SUMO_CHOICES + SUMO_RANGES, choices + values[6:]))}
    family = family or _family(driver, config)
    n = 2 if family.places_hdv else 4
    # a replay sets z2, v2 itself: the state's are placeholders within the ranges
    state = tuple(values[:2]) + (config.init_z2[0], config.init_v2[0]) if n == 2 else tuple(values[:4])
    params = {k: float(v[0]) for k, v in family.from_unit(np.array(values[n:])).items()}
    return {"state": state, "driver": params}


def falsify(
    agent: str,
    rho: float | None = None,
    budget: int = 2000,
    seed: int = 0,
    out: str | Path = "falsify",
    population: int = 32,
    progress: bool = True,
    random_budget: int | None = None,
    env: str = ENV_ID,
    driver: str | None = None,
) -> dict[str, Any]:
    """Search for ``agent``'s worst episode within ``budget`` episodes; write the results under ``out``.

    Args:
        agent: a registered agent; ``rho`` (s) for an MPC agent.
        budget: episodes the search may run (CMA-ES).
        seed: CMA-ES's and the random baseline's seed.
        population: episodes a CMA-ES generation (run together in one vector env).
        random_budget: episodes of the random-sampling baseline (default ``budget``; 0 runs none).
        env: ``MergeRamp-v0`` or ``MergeRampSumo-v0`` (see the module's docstring).
        driver: the human-driver family searched (:data:`train.families.DRIVERS`; ``sumo`` is
            MergeRampSumo-v0); default: that of ``env``.

    Returns:
        The summary also written to ``out/summary.json``: the worst episodes (their reset
        options and metrics), the best distance after each generation, and the episodes each
        method needed to find the first unsafe one.
    """
    spec = agent_spec(agent)
    if rho is not None and not spec.takes_rho:
        raise ValueError(f"rho is for the MPC agents, not {agent}")
    if isinstance(population, bool) or not (isinstance(population, int) and population >= 2):
        raise ValueError(
            f"population must be an integer >= 2 (CMA-ES needs two episodes a generation), got {population!r}"
        )
    if not (isinstance(budget, int) and budget >= population):
        raise ValueError(f"budget must be an integer >= the population ({population}), got {budget!r}")
    random_budget = budget if random_budget is None else random_budget
    if not (isinstance(random_budget, int) and (random_budget == 0 or random_budget >= population)):
        raise ValueError(f"random_budget must be 0 or an integer >= the population ({population}), got {random_budget}")
    if driver is None:
        driver = SUMO if env == SUMO_ENV_ID else IRL
    elif env != ENV_ID:
        raise ValueError(f"driver names its env itself (sumo: {SUMO_ENV_ID}); leave env out")
    env, config = driver_setting(driver)
    check_agents_for_env(env, [agent])
    if driver != IRL and agent_spec(agent).privileged:
        raise ValueError(f"{agent} reads the IRL driver, which the {driver} drivers are not")
    options = {} if rho is None else {"rho": rho}
    with OutputDir(out, "falsify") as out:
        cache = _Cache(out / "evaluations.json", _identity(agent, options, seed, population, config, env))
        if progress and cache.batches:
            tqdm.write(f"falsify: resuming, {len(cache.batches)} batches of {population} read from {cache.path}")
        evaluate = _Evaluator(agent, options, config, cache, env, driver)
        cma_run = _cma_search(evaluate, budget, seed, population, progress)
        random_run = _random_search(evaluate, random_budget, seed, population, progress)
        summary = _summary(agent, rho, budget, seed, config, cma_run, random_run, env, driver)
        write_json(out / "summary.json", summary)
        save_figure(progress_figure(cma_run, random_run, config.r_safe, agent), out / "progress.png")
        save_figure(_worst_figure(agent, options, summary["worst"][0], config, env), out / "worst_episode.png")
    return summary


@dataclasses.dataclass
class _Run:
    """One search's evaluated points (unit cube) and their minimum conflict distances, in order."""

    points: list[np.ndarray]
    distances: list[float]
    metrics: list[dict]


def _cma_search(evaluate, budget: int, seed: int, population: int, progress: bool) -> _Run:
    es = cma.CMAEvolutionStrategy(
        evaluate.dims * [0.5],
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
        points = rng.random((population, evaluate.dims))
        metrics = evaluate("random", points)
        run.points += list(points)
        run.metrics += metrics
        run.distances += [m["min_conflict_distance"] for m in metrics]
    return run


class _Evaluator:
    """Runs a batch of points as episodes, or replays them from the cache."""

    def __init__(self, agent: str, options: dict, config: MergeRampConfig, cache: _Cache, env: str, driver: str):
        self.agent, self.options, self.config, self.cache, self.env = agent, options, config, cache, env
        self.driver = driver
        self.family = None if driver in (IRL, SUMO) else _family(driver, config)
        self.lows, self.highs = search_box(config, driver)
        self.dims = len(self.lows)
        self.batches = {"cma": 0, "random": 0}

    def __call__(self, method: str, points: np.ndarray) -> list[dict]:
        key = f"{method}-{self.batches[method]}"
        self.batches[method] += 1
        cached = self.cache.get(key, points)
        if cached is not None:
            return cached
        box = self.lows + (self.highs - self.lows) * points
        opts = [reset_options(p, self.config, self.driver, self.family) for p in box]
        first = EPISODE_SEEDS[method] + (self.batches[method] - 1) * len(points)
        seeds = range(first, first + len(points))

        def make(env):
            return load_agent(self.agent, env=env, **self.options)

        if self.env == ENV_ID:  # the options fix the whole episode: the seeds draw nothing used
            metrics = run_vectorised(make, seeds, self.config, n_envs=len(points), progress=False, options=opts)
        else:
            metrics = run_rounds(make, seeds, self.config, self.env, len(points), progress=False, options=opts)
        for m, s in zip(metrics, seeds):
            m["seed"] = s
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
                saved = json.loads(read_regular_file(path, MAX_CACHE_BYTES))
            except (OSError, ValueError, RecursionError):
                raise ValueError(f"{path}: unreadable falsifier cache; delete it to start over") from None
            if saved.get("identity") != identity:
                raise ValueError(
                    f"{path.parent} holds a search with another agent, options, seed or population; "
                    "choose another --out, or delete it to start over"
                )
            self.batches = saved.get("batches", {})

    def get(self, key: str, points: np.ndarray) -> list[dict] | None:
        batch = self.batches.get(key)
        if batch is None or not np.allclose(batch["points"], points, rtol=0, atol=1e-12):
            return None
        return batch["metrics"]

    def put(self, key: str, points: np.ndarray, metrics: list[dict]) -> None:
        self.batches[key] = {"points": points.tolist(), "metrics": metrics}
        write_json(self.path, {"identity": self.identity, "batches": self.batches})


def _identity(agent, options, seed, population, config, env) -> str:
    text = json.dumps(
        {
            "agent": agent,
            "options": options,
            "seed": seed,
            "population": population,
            "env": env,
            "config": to_jsonable(dataclasses.asdict(config)),
            "version": __version__,
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()


def _first_unsafe(run: _Run, r_safe: float) -> int | None:
    hits = [i for i, d in enumerate(run.distances) if d < r_safe]
    return hits[0] + 1 if hits else None


def _summary(agent, rho, budget, seed, config, cma_run, random_run, env: str, driver: str, keep: int = 10) -> dict:
    lows, highs = search_box(config, driver)
    order = np.argsort(cma_run.distances, kind="stable")[:keep]
    worst = [
        {
            "options": reset_options(lows + (highs - lows) * cma_run.points[i], config, driver),
            "seed": cma_run.metrics[i]["seed"],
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
        "env": env,
        "driver": driver,
        "dimensions": list(dimensions(driver, config)),
        "worst": worst,
        "cma": {
            "episodes": len(cma_run.distances),
            "best_distance": float(min(cma_run.distances)),
            "episodes_to_first_unsafe": _first_unsafe(cma_run, config.r_safe),
            "unsafe_found": int(np.sum(np.array(cma_run.distances) < config.r_safe)),
            **_outcomes(cma_run),
        },
        "random": {
            "episodes": len(random_run.distances),
            "best_distance": float(min(random_run.distances)) if random_run.distances else None,
            "episodes_to_first_unsafe": _first_unsafe(random_run, config.r_safe),
            "unsafe_found": int(np.sum(np.array(random_run.distances) < config.r_safe)),
            **_outcomes(random_run),
        },
        "best_so_far": {
            "cma": np.minimum.accumulate(cma_run.distances).tolist(),
            "random": np.minimum.accumulate(random_run.distances).tolist(),
        },
    }


def _outcomes(run: _Run) -> dict[str, int]:
    """How many of a search's episodes collided, and how many were unsafe by the CAV's doing."""
    return {
        "collisions_found": sum(bool(m.get("collision")) for m in run.metrics),
        "cav_responsible_found": sum(bool(m.get("cav_responsible")) for m in run.metrics),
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


def _worst_figure(agent: str, options: dict, worst: dict, config: MergeRampConfig, env_id: str):
    env = gym.make(env_id, config=config)
    record = run_episode(env, load_agent(agent, env=env, **options), seed=worst["seed"], options=worst["options"])
    d = record.metrics["min_conflict_distance"]
    return episode_figure(record, config, f"{agent}: the worst episode found (min distance {d:.2f} m)")
