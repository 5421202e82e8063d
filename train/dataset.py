"""The on-disk format of generated datasets, and its loader.

A dataset is a directory::

    PATH/manifest.json      format name, schema version, generating spec and config, and the
                            SHA-256 of every finished chunk
    PATH/chunk-00000.npz    episodes [0, chunk_size), then the next chunk_size, ...

Each chunk is an uncompressed ``.npz`` written with fixed zip timestamps, so the same episodes give
the same bytes.  Its arrays (``S`` step rows, ``E`` episodes):

=================  ============  =============================================================
``obs``            (S, 6) f32    ``y_t`` for t = 0..T of each episode, its final state included
``u1``, ``u2``     (S,) f64      CAV and HDV accelerations applied at ``t`` (NaN on final rows)
``plan``           (S, H) f64    the CAV's plan at ``t``, its first action applied (NaN on final
                                 rows; schema version 2 on)
``episode``        (S,) i64      global episode index of the row
``t``              (S,) i32      step index within the episode
``offsets``        (E+1,) i64    row offsets of the chunk's episodes
``episode_index``  (E,) i64      global episode indices
``seed``           (E,) i64      the env seed of each episode (``reset(seed=...)``)
``driver``         (E, 4) f64    the HDV's ``(w1, w2, w3, v_ref)``
``cav_params``     (E, P) f64    the CAV policy's parameters (names in the manifest)
``metric_<name>``  (E,)          the episode metrics of docs/specification.md, section 3
=================  ============  =============================================================
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from merge_env.driver import WEIGHT_RANGE
from merge_env.files import MiB, npz_arrays, read_regular_file

FORMAT = "merge-ramp-dataset"
SCHEMA_VERSION = 2
READABLE_VERSIONS = (1, 2)  # version 1 lacks the plans
MANIFEST = "manifest.json"
STEP_KEYS = ("obs", "u1", "u2", "episode", "t")
PLAN_KEY = "plan"  # (S, H): the CAV's plan at each step, from schema version 2
EPISODE_KEYS = ("episode_index", "seed", "driver", "cav_params")
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
# Bounds on what a dataset's files may declare, far above any dataset generated here (a chunk of
# 100 episodes is about 2 MB), so that a damaged or hostile file is refused before it is inflated.
MAX_MANIFEST_BYTES = 16 * MiB
MAX_CHUNK_BYTES = 1024 * MiB
MAX_CHUNKS = 100_000
OBS_LIMIT = 1e5  # |y_t| entries, m, m/s or m/s^2: the scenario's own bounds are 1e4 and below


class DatasetError(ValueError):
    """A dataset file is missing, corrupt, truncated, or not a merge-ramp dataset."""


def chunk_name(index: int) -> str:
    return f"chunk-{index:05d}.npz"


def chunk_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """The ``.npz`` bytes of ``arrays``, identical for identical arrays (sorted, fixed timestamps)."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
        for name in sorted(arrays):
            entry = io.BytesIO()
            np.lib.format.write_array(entry, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            archive.writestr(zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME), entry.getvalue())
    return buffer.getvalue()


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


MANIFEST_KEYS = {"spec": dict, "env_config": dict, "num_chunks": int, "chunks": dict}


def read_manifest(path: str | Path) -> dict[str, Any]:
    """The manifest of the dataset at ``path``, checked for format, schema version and keys."""
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(f"{path}: not a merge-ramp dataset (a dataset is a directory)")
    file = path / MANIFEST
    try:
        manifest = json.loads(read_regular_file(file, MAX_MANIFEST_BYTES, DatasetError))
    except FileNotFoundError:
        raise DatasetError(f"{path}: not a merge-ramp dataset (no {MANIFEST})") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
        raise DatasetError(f"{file}: unreadable manifest ({type(err).__name__})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise DatasetError(f"{file}: not a merge-ramp dataset manifest")
    if manifest.get("schema_version") not in READABLE_VERSIONS:
        raise DatasetError(
            f"{file}: schema version {manifest.get('schema_version')!r}; this code reads {list(READABLE_VERSIONS)}"
        )
    bad = [k for k, kind in MANIFEST_KEYS.items() if not isinstance(manifest.get(k), kind)]
    if bad:
        raise DatasetError(f"{file}: manifest lacks or mistypes {bad}")
    count = manifest["num_chunks"]
    if isinstance(count, bool) or not 1 <= count <= MAX_CHUNKS or len(manifest["chunks"]) > count:
        raise DatasetError(
            f"{file}: num_chunks must be an integer in [1, {MAX_CHUNKS}] covering its {len(manifest['chunks'])} "
            f"finished chunks, got {count!r}"
        )
    return manifest


def read_chunk(path: Path, expected_sha256: str) -> dict[str, np.ndarray]:
    """A chunk's arrays, after checking its checksum and its arrays' shapes."""
    try:
        data = read_regular_file(path, MAX_CHUNK_BYTES, DatasetError)
    except FileNotFoundError:
        raise DatasetError(f"{path}: chunk listed in the manifest is missing") from None
    if sha256(data) != expected_sha256:
        raise DatasetError(f"{path}: checksum mismatch (the file is truncated or was altered)")
    arrays = npz_arrays(data, path, MAX_CHUNK_BYTES, DatasetError)
    _check_shapes(path, arrays)
    _check_values(path, arrays)
    return arrays


def _check_shapes(path: Path, a: dict[str, np.ndarray]) -> None:
    missing = [k for k in STEP_KEYS + EPISODE_KEYS + ("offsets",) if k not in a]
    if missing:
        raise DatasetError(f"{path}: missing arrays {missing}")
    flat = [k for k in STEP_KEYS + EPISODE_KEYS + ("offsets",) if a[k].ndim == 0]
    if flat or a["obs"].ndim != 2:
        raise DatasetError(f"{path}: arrays {flat or ['obs']} have the wrong number of dimensions")
    s, e = len(a["obs"]), len(a["seed"])
    steps = STEP_KEYS + ((PLAN_KEY,) if PLAN_KEY in a else ())
    bad = [k for k in steps if len(a[k]) != s] + [k for k in EPISODE_KEYS if len(a[k]) != e]
    if a["obs"].shape[1:] != (6,) or bad or a["offsets"].shape != (e + 1,) or a["offsets"][-1] != s:
        raise DatasetError(f"{path}: inconsistent array shapes {sorted(set(bad) | {'obs', 'offsets'})}")


def _check_values(path: Path, a: dict[str, np.ndarray]) -> None:
    """Refuse values no episode can have: they would pass silently into a model or an RMSE."""
    offsets = a["offsets"]
    if offsets[0] != 0 or np.any(np.diff(offsets) < 1):
        raise DatasetError(f"{path}: offsets must start at 0 and increase (each episode has at least one row)")
    if any(a[k].dtype.kind != "f" for k in ("obs", "u1", "u2", "driver")):
        raise DatasetError(f"{path}: obs, u1, u2 and driver must be float arrays")
    last = np.zeros(len(a["obs"]), bool)
    last[offsets[1:] - 1] = True  # final rows carry no action (NaN)
    driver = a["driver"][~np.isnan(a["driver"])]  # NaN where the family has no such parameter (SUMO's)
    checks = (("obs", a["obs"], OBS_LIMIT), ("u1", a["u1"][~last], OBS_LIMIT), ("u2", a["u2"][~last], OBS_LIMIT))
    for key, values, limit in (*checks, ("driver", driver, WEIGHT_RANGE[1])):
        if not np.all(np.isfinite(values)) or np.any(np.abs(values) > limit):
            raise DatasetError(f"{path}: {key} holds values that are not finite or exceed {limit:g} in magnitude")


@dataclass
class Dataset:
    """A loaded dataset: ``steps`` (the step arrays of all chunks, concatenated), ``episodes``
    (the per-episode arrays, metrics as ``metric_<name>``), ``offsets`` (E+1,) into the step rows,
    and the ``manifest``."""

    manifest: dict[str, Any]
    steps: dict[str, np.ndarray]
    episodes: dict[str, np.ndarray]
    offsets: np.ndarray

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def episode(self, i: int) -> dict[str, np.ndarray]:
        """The step arrays of episode ``i`` (rows t = 0..T), plus its per-episode values."""
        rows = slice(self.offsets[i], self.offsets[i + 1])
        return {**{k: v[rows] for k, v in self.steps.items()}, **{k: v[i] for k, v in self.episodes.items()}}

    def as_torch(self) -> dict[str, Any]:
        """The step arrays as torch tensors (float32 for floats), for training."""
        import torch

        return {k: torch.as_tensor(v.astype(np.float32) if v.dtype.kind == "f" else v) for k, v in self.steps.items()}


def load_dataset(path: str | Path, allow_partial: bool = False) -> Dataset:
    """Read and validate the dataset at ``path``.

    Raises:
        DatasetError: naming the file, for a foreign, corrupt, truncated or altered file, or an
            unfinished generation (unless ``allow_partial``, which loads the finished chunks).
    """
    path = Path(path)
    manifest = read_manifest(path)
    chunks = manifest.get("chunks", {})
    expected = [chunk_name(i) for i in range(manifest["num_chunks"])]
    if not allow_partial and sorted(chunks) != expected:
        raise DatasetError(
            f"{path}: generation unfinished ({len(chunks)} of {len(expected)} chunks); "
            "rerun the same `merge-ramp generate` command to resume it"
        )
    parts = [read_chunk(path / name, chunks[name]) for name in expected if name in chunks]
    if not parts:
        raise DatasetError(f"{path}: no finished chunks")
    step_keys = STEP_KEYS + ((PLAN_KEY,) if all(PLAN_KEY in p for p in parts) else ())
    steps = {k: np.concatenate([p[k] for p in parts]) for k in step_keys}
    episode_keys = [k for k in parts[0] if k not in step_keys and k != "offsets"]
    episodes = {k: np.concatenate([p[k] for p in parts]) for k in episode_keys}
    lengths = np.concatenate([np.diff(p["offsets"]) for p in parts])
    return Dataset(manifest, steps, episodes, np.concatenate([[0], np.cumsum(lengths)]))


def run_key(spec: dict[str, Any]) -> str:
    """What makes two datasets' episodes of one env seed the same episode: the strategy, the env and
    its config (not the episode count, chunk size or first seed)."""
    kept = {k: v for k, v in spec.items() if k not in ("episodes", "chunk_size", "seed")}
    return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()[:16]


def training_episodes(data: Dataset, rows: np.ndarray) -> dict[str, list[int]]:
    """``{run key: env seeds}`` of the episodes ``rows`` of a single (not combined) dataset."""
    return {run_key(data.manifest["spec"]): sorted(int(s) for s in data.episodes["seed"][rows])}


def seen_by(trained_on: dict[str, list[int]], data: Dataset) -> np.ndarray:
    """Which episodes of ``data`` a model trained on ``trained_on`` saw (E,) bools."""
    seeds = trained_on.get(run_key(data.manifest["spec"]), [])
    return np.isin(data.episodes["seed"], np.asarray(seeds, dtype=np.int64))


def fingerprint(manifest: dict[str, Any]) -> str:
    """A dataset's identity: the hash of its spec and chunk checksums."""
    text = repr((manifest.get("spec"), sorted(manifest.get("chunks", {}).items())))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def combine_datasets(datasets: list[Dataset]) -> Dataset:
    """One dataset of the episodes of ``datasets`` (same step length and plan horizon), in order.

    Each episode keeps its ``episode_index``, so each source's splits (``episode_index % 10``)
    stay its splits; the manifest's spec names the sources' strategies and fingerprints.
    """
    if len(datasets) == 1:
        return datasets[0]
    dts = {float(d.manifest["env_config"]["dt"]) for d in datasets}
    if len(dts) != 1:
        raise DatasetError(f"datasets of different step lengths cannot be combined: {sorted(dts)} s")
    # Arrays that differ in kind between sources (plans of other horizons, the CAV policies'
    # parameters of other strategies) are left out of the combination.
    step_keys = _shared_keys([d.steps for d in datasets])
    episode_keys = _shared_keys([d.episodes for d in datasets])
    lengths = np.concatenate([np.diff(d.offsets) for d in datasets])
    first = datasets[0].manifest
    manifest = {
        "format": FORMAT,
        "schema_version": first["schema_version"],
        "spec": {
            "strategy": "+".join(str(d.manifest["spec"].get("strategy")) for d in datasets),
            "sources": [fingerprint(d.manifest) for d in datasets],
        },
        "env_config": first["env_config"],
        "num_chunks": sum(d.manifest["num_chunks"] for d in datasets),
        "chunks": {f"{i}/{name}": sha for i, d in enumerate(datasets) for name, sha in d.manifest["chunks"].items()},
    }
    return Dataset(
        manifest,
        {k: np.concatenate([d.steps[k] for d in datasets]) for k in step_keys},
        {k: np.concatenate([d.episodes[k] for d in datasets]) for k in episode_keys},
        np.concatenate([[0], np.cumsum(lengths)]),
    )


def _shared_keys(tables: list[dict[str, np.ndarray]]) -> list[str]:
    """The keys every table has, with the same shape past the first axis."""
    return [k for k in tables[0] if all(k in t and t[k].shape[1:] == tables[0][k].shape[1:] for t in tables)]
