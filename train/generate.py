"""Dataset generation: episodes of a CAV strategy against the IRL human driver, in chunks.

Strategies (docs/specification.md, section 6):

- ``safe``: ``mpc-irl``, the MPC against an online IRL estimate of the HDV (Le & Malikopoulos).
- ``exploratory``: ``irl-driver``, the CAV as an IRL driver with weights drawn per episode from
  the same style distribution as the HDV's, with no safety consideration.

Episode ``e`` of a dataset with seed ``S`` is the env episode ``reset(seed=S + e)``; the
exploratory CAV's weights come from ``numpy.random.default_rng((S, e))``.  A chunk's episodes run
together in one vector env whose schedule depends only on the chunk, so a chunk's bytes are the
same whichever worker makes it, and a whole dataset is the same for any ``--workers``.  Each chunk
is written atomically and recorded in the manifest with its checksum; rerunning an interrupted
generation skips the chunks already there.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from agents import load_agent
from merge_env.config import MergeRampConfig, make_config
from merge_env.files import read_regular_file
from merge_env.registration import ENV_ID, ENV_IDS
from train.dataset import (
    FORMAT,
    MANIFEST,
    MAX_CHUNK_BYTES,
    SCHEMA_VERSION,
    DatasetError,
    chunk_bytes,
    chunk_name,
    load_dataset,
    read_manifest,
    sha256,
)
from train.jobs.executor import run_tasks
from train.jobs.files import write_bytes, write_json
from train.jobs.outputs import OutputDir
from train.rollouts import RolloutHooks, run_rounds, run_vectorised

STRATEGIES = ("safe", "exploratory")
PLAN_STEPS = 10  # the safe strategy's MPC horizon: the width of the recorded plans
DEFAULT_SEED = 1_000_000  # far from the benchmark's seeds 0..4999, so no episode is in both


@dataclass(frozen=True)
class GenerationSpec:
    """What a dataset holds.

    Attributes:
        strategy: ``safe`` or ``exploratory``.
        episodes: number of episodes.
        seed: episode ``e`` is ``reset(seed=seed + e)``.
        chunk_size: episodes per chunk file (and per vector env).
        rho: the safe strategy's MPC look-ahead, s.
        config: fields of :class:`~merge_env.config.MergeRampConfig` that differ from the default
            (initial-state ranges, the driver distribution, ...).
        env: ``MergeRamp-v0`` or ``MergeRampSumo-v0`` (the HDV a SUMO driver; its episodes run one
            at a time, and the manifest's drivers are NaN: a SUMO driver has no IRL weights).
    """

    strategy: str
    episodes: int
    seed: int = DEFAULT_SEED
    chunk_size: int = 100
    rho: float = 1.0
    config: dict[str, Any] = field(default_factory=dict)
    env: str = ENV_ID

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        for name in ("episodes", "chunk_size"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name} must be an integer >= 1, got {getattr(self, name)!r}")
        self.env_config()  # validates the overrides, naming any bad field
        if self.env not in ENV_IDS:
            raise ValueError(f"env must be one of {list(ENV_IDS)}, got {self.env!r}")

    def env_config(self) -> MergeRampConfig:
        return make_config(self.config)

    @property
    def num_chunks(self) -> int:
        return -(-self.episodes // self.chunk_size)

    def chunk_episodes(self, index: int) -> range:
        return range(index * self.chunk_size, min((index + 1) * self.chunk_size, self.episodes))

    def to_json(self) -> dict[str, Any]:
        spec = json.loads(json.dumps(dataclasses.asdict(self)))
        if spec["env"] == ENV_ID:  # a MergeRamp-v0 dataset's spec stays as 0.2.0 wrote it
            del spec["env"]
        return spec


class GenerationInterrupted(RuntimeError):
    """Raised by :func:`generate` with ``stop_after`` (used to test resumption)."""


def generate(
    spec: GenerationSpec,
    out: str | Path,
    workers: int = 1,
    progress: bool = True,
    stop_after: int | None = None,
    backend: str = "process",
    ray_address: str | None = None,
) -> dict[str, Any]:
    """Generate (or finish generating) the dataset ``spec`` in directory ``out``; returns its summary.

    Args:
        workers: processes (or local Ray CPUs) making chunks in parallel; the bytes do not depend on it.
        stop_after: stop with :class:`GenerationInterrupted` after this many new chunks.
        backend, ray_address: as :func:`train.jobs.executor.run_tasks`.
    """
    with OutputDir(out, "generate") as out:
        manifest = _start_manifest(spec, out)
        todo = [i for i in range(spec.num_chunks) if chunk_name(i) not in manifest["chunks"]]
        done = spec.episodes - sum(len(spec.chunk_episodes(i)) for i in todo)
        if progress and done:
            tqdm.write(f"generate: resuming, {spec.num_chunks - len(todo)} of {spec.num_chunks} chunks kept in {out}")
        made = 0
        with (
            tqdm(total=spec.episodes, initial=done, disable=not progress, desc=f"{spec.strategy} episodes") as bar,
            contextlib.closing(
                run_tasks(chunk_data, [(spec, i) for i in todo], workers, backend, ray_address)
            ) as results,
        ):
            for k, data in results:
                index = todo[k]
                write_bytes(out / chunk_name(index), data)
                manifest["chunks"][chunk_name(index)] = sha256(data)
                write_json(out / MANIFEST, manifest)
                bar.update(len(spec.chunk_episodes(index)))
                made += 1
                if stop_after is not None and made >= stop_after and len(manifest["chunks"]) < spec.num_chunks:
                    raise GenerationInterrupted(f"stopped after {made} chunks")
    return summarize(out)


def _start_manifest(spec: GenerationSpec, out: Path) -> dict[str, Any]:
    """The manifest to continue from: the existing one (minus chunks that fail their checksum)
    if it is for the same spec, else a new one."""
    fresh = {
        "format": FORMAT,
        "schema_version": SCHEMA_VERSION,
        "spec": spec.to_json(),
        "env_config": json.loads(json.dumps(dataclasses.asdict(spec.env_config()))),
        "num_chunks": spec.num_chunks,
        "cav_params": CAV_PARAMS[spec.strategy],
        "chunks": {},
    }
    path = out / MANIFEST
    if not path.exists():
        write_json(path, fresh)
        return fresh
    old = read_manifest(out)
    if old.get("spec") != fresh["spec"]:
        raise DatasetError(f"{out} holds a different dataset ({old.get('spec')}); choose another --out")
    kept = {}
    for name, digest in old.get("chunks", {}).items():
        try:
            if sha256(read_regular_file(out / name, MAX_CHUNK_BYTES, DatasetError)) == digest:
                kept[name] = digest
        except (FileNotFoundError, DatasetError):
            pass  # missing, or not a regular file of a chunk's size: computed again
    return {**fresh, "chunks": kept}


def chunk_data(task: tuple[GenerationSpec, int]) -> bytes:
    """The file bytes of chunk ``index`` of ``spec`` (``task = (spec, index)``)."""
    spec, index = task
    return chunk_bytes(make_chunk(spec, index))


CAV_PARAMS = {"safe": ["rho", "j_max"], "exploratory": ["w1", "w2", "w3", "v_ref"]}


class _Recorder(RolloutHooks):
    """Keeps each episode's rows; sets the exploratory CAV's weights as its episodes begin."""

    def __init__(self, n: int, cav_drivers: np.ndarray | None, horizon: int):
        self.rows: list[list[tuple]] = [[] for _ in range(n)]
        self.horizon, self.agent = horizon, None
        self.final: list[np.ndarray | None] = [None] * n
        self.drivers = np.zeros((n, 4))
        self.cav_drivers = cav_drivers

    def on_start(self, agent, slots, owner) -> None:
        self.agent = agent
        if self.cav_drivers is not None:
            mask = np.zeros(len(owner), bool)
            mask[slots] = True
            agent.set_drivers(self.cav_drivers[:, np.maximum(owner[slots], 0)], mask)

    def on_step(self, owner, observations, info) -> None:
        state, driver = info["state"], info["driver"]
        # The MPC's plan; an IRL-driver CAV plans one step, its action held.
        plans = getattr(self.agent, "last_info", {}).get("plans")
        for i in np.flatnonzero(owner >= 0):
            if not self.rows[owner[i]]:  # a SUMO driver has no IRL weights: NaN
                self.drivers[owner[i]] = [driver[k][i] if k in driver else np.nan for k in ("w1", "w2", "w3", "v_ref")]
            plan = plans[i] if plans is not None else np.full(self.horizon, state[i, 2])
            self.rows[owner[i]].append((observations[i], state[i, 2], state[i, 5], plan))
            self.final[owner[i]] = state[i]


def make_chunk(spec: GenerationSpec, index: int) -> dict[str, np.ndarray]:
    """The arrays of chunk ``index`` (see :mod:`train.dataset` for their meaning)."""
    episodes = spec.chunk_episodes(index)
    config = spec.env_config()
    seeds = [spec.seed + e for e in episodes]
    if spec.strategy == "exploratory":
        cav = np.stack([_exploratory_driver(config, spec.seed, e) for e in episodes], axis=1)
        name, options = "irl-driver", {}
    else:
        cav = None
        name, options = "mpc-irl", {"rho": spec.rho, "horizon": PLAN_STEPS}

    def make_agent(env):
        return load_agent(name, env=env, **options)

    recorder = _Recorder(len(seeds), cav, PLAN_STEPS)
    if spec.env == ENV_ID:
        metrics = run_vectorised(make_agent, seeds, config, n_envs=len(seeds), progress=False, hooks=recorder)
    else:
        metrics = run_rounds(make_agent, seeds, config, spec.env, n_envs=len(seeds), progress=False, hooks=recorder)
    return _chunk_arrays(spec, episodes, seeds, recorder, metrics, cav)


def _exploratory_driver(config: MergeRampConfig, seed: int, episode: int) -> np.ndarray:
    d = config.driver_distribution.sample(np.random.default_rng((seed, episode)))
    return np.array([d.w1, d.w2, d.w3, d.v_ref])


def _chunk_arrays(spec, episodes, seeds, recorder: _Recorder, metrics, cav) -> dict[str, np.ndarray]:
    obs, u1, u2, plan, ep, t, lengths = [], [], [], [], [], [], []
    for k, e in enumerate(episodes):
        rows = recorder.rows[k]
        obs += [r[0] for r in rows] + [recorder.final[k].astype(np.float32)]
        plan += [r[3] for r in rows] + [np.full(PLAN_STEPS, np.nan)]
        u1 += [r[1] for r in rows] + [np.nan]
        u2 += [r[2] for r in rows] + [np.nan]
        ep += [e] * (len(rows) + 1)
        t += list(range(len(rows) + 1))
        lengths.append(len(rows) + 1)
    cav_params = np.tile([spec.rho, 3.0], (len(seeds), 1)) if cav is None else cav.T
    arrays = {
        "obs": np.array(obs, np.float32),
        "u1": np.array(u1),
        "u2": np.array(u2),
        "plan": np.array(plan, np.float64).reshape(-1, PLAN_STEPS),
        "episode": np.array(ep, np.int64),
        "t": np.array(t, np.int32),
        "offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        "episode_index": np.array(list(episodes), np.int64),
        "seed": np.array(seeds, np.int64),
        "driver": recorder.drivers,
        "cav_params": cav_params,
    }
    for name in metrics[0]:
        arrays[f"metric_{name}"] = np.array([m[name] for m in metrics])
    return arrays


def summarize(out: str | Path) -> dict[str, Any]:
    """Episodes, steps, unsafe %, collision % and mean travel time of a finished dataset."""
    data = load_dataset(out)
    e = data.episodes
    spec = data.manifest["spec"]
    return {
        "path": str(out),
        "strategy": spec["strategy"],
        "episodes": len(data),
        "steps": int(np.sum(np.diff(data.offsets) - 1)),
        "unsafe_pct": 100.0 * float(np.mean(e["metric_unsafe"])),
        "collision_pct": 100.0 * float(np.mean(e["metric_collision"])),
        "mean_travel_time": float(np.nanmean(e["metric_travel_time"])),
    }
