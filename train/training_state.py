"""The resumable state of an AIS training run, kept beside its checkpoint while the run lasts.

After each epoch :func:`save_state` writes (atomically) everything the next epoch depends on: the
weights, Adam's moments, the learning-rate schedule, the batch order's random generator, the best
weights so far and the per-epoch figures.  A rerun of the same command loads it and continues at
the next epoch, so an interrupted run ends where an uninterrupted one would; the file is removed
once the checkpoint is written.  ``run_key`` (the dataset's fingerprint and every option that
changes the result) keeps a rerun with other options from resuming someone else's state.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch

from merge_env.files import MiB, read_regular_file, stored_zip
from train.jobs.files import write_bytes

FORMAT = "merge-ramp-ais-training"
MAX_STATE_BYTES = 256 * MiB


class TrainingStateError(ValueError):
    """A training state file is damaged, or belongs to a run with other options."""


def state_path(checkpoint: str | Path) -> Path:
    """Where the run that writes ``checkpoint`` keeps its state: ``CHECKPOINT.training``."""
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.name + ".training")


def save_state(path: Path, run_key: dict[str, Any], state: dict[str, Any]) -> None:
    """Write ``state`` (tensors, numbers, strings, lists and dicts of them) for ``run_key``."""
    buffer = io.BytesIO()
    torch.save({"format": FORMAT, "run_key": run_key, "state": state}, buffer)
    write_bytes(path, buffer.getvalue())


def load_state(path: Path, run_key: dict[str, Any]) -> dict[str, Any] | None:
    """The state saved at ``path`` for ``run_key``, or ``None`` if there is none.

    Raises:
        TrainingStateError: naming the file, if it is damaged or was saved by a run with other
            options (the message says how to start afresh).
    """
    try:
        data = read_regular_file(path, MAX_STATE_BYTES, TrainingStateError)
    except FileNotFoundError:
        return None
    stored_zip(data, path, MAX_STATE_BYTES, TrainingStateError)
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for a damaged file
        raise TrainingStateError(f"{path}: unreadable training state ({type(err).__name__}); delete it") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT or not isinstance(payload.get("state"), dict):
        raise TrainingStateError(f"{path}: not a merge-ramp training state; delete it or choose another --out")
    if payload.get("run_key") != run_key:
        raise TrainingStateError(
            f"{path}: the unfinished run there had other options or data; rerun it as it was, or delete the file"
        )
    return payload["state"]
