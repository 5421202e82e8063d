"""Training and scoring the AIS model: one loop, for generated datasets and for NGSIM sequences.

:func:`fit` trains on padded :class:`EpisodeBatch` tensors, whatever made them; :func:`train`
builds them from a generated dataset, :mod:`evaluate.ngsim_validation` from NGSIM mergers.
Generated episodes are split by index: ``episode_index % 10 == 8`` is the test split, ``== 9``
the validation split (early stopping), the rest trains.  The loss is the MMD surrogate of eq. 10
on normalised targets; the score is the RMSE in metres of the predicted positions.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from agents.ais_model import AISConfig, AISModel, CheckpointError, checkpoint_bytes, load_checkpoint, make_config
from train.dataset import Dataset, combine_datasets, fingerprint, load_dataset, training_episodes
from train.jobs.files import write_bytes
from train.jobs.outputs import OutputError, check_output_file
from train.training_state import load_state, save_state, state_path

SPLITS = {"test": 8, "validation": 9}


class TrainingDiverged(ValueError):
    """The training loss, or every validation RMSE, turned NaN or infinite."""


@dataclass
class EpisodeBatch:
    """Padded episodes: observations (E, T, obs_dim), decoder actions (E, T, action_dim),
    targets (E, T, H * outputs) in metres beyond a reference the data source chooses (constant
    velocity for the HDV), and their mask (E, T, H * outputs)."""

    obs: torch.Tensor
    actions: torch.Tensor
    targets: torch.Tensor
    mask: torch.Tensor

    def take(self, idx) -> EpisodeBatch:
        return EpisodeBatch(self.obs[idx], self.actions[idx], self.targets[idx], self.mask[idx])


def mmd_surrogate(prediction: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """The loss of eq. 10: ``mean of (x_hat - 2 x_ref) . x_hat``, which is the MSE minus ``mean x_ref^2``."""
    terms = (prediction - 2.0 * target) * prediction
    if mask is None:
        return terms.mean()
    return (terms * mask).sum() / mask.sum().clamp(min=1)


def save_checkpoint(model: AISModel, path: str | Path, preset: str, extra: dict[str, Any]) -> Path:
    """Write ``model``'s checkpoint (:func:`agents.ais_model.checkpoint_bytes`) atomically."""
    data = checkpoint_bytes(model, preset, extra)
    return write_bytes(path, data)


def check_checkpoint_path(path: str | Path) -> Path:
    """Refuse, before training, a checkpoint path that cannot be written or that would replace a
    file other than an AIS checkpoint."""
    path = check_output_file(path, "--out")
    if path.exists():
        try:
            load_checkpoint(path)
        except CheckpointError:
            raise OutputError(f"--out {path} exists and is not an AIS checkpoint; choose another path") from None
    return path


def split_indices(data: Dataset, split: str) -> np.ndarray:
    """Episode numbers (into ``data``) of ``split``: ``train``, ``validation``, ``test`` or ``all``."""
    rem = data.episodes["episode_index"] % 10
    if split == "all":
        return np.arange(len(data))
    if split == "train":
        return np.flatnonzero(~np.isin(rem, list(SPLITS.values())))
    return np.flatnonzero(rem == SPLITS[split])


def episode_batch(data: Dataset, episodes: np.ndarray, config: AISConfig) -> EpisodeBatch:
    """The padded tensors of ``episodes`` for a model of ``config``."""
    if len(episodes) == 0:
        raise ValueError("no episodes to batch")
    h = config.horizon
    rows = [data.episode(int(i)) for i in episodes]
    t_max = max(len(r["obs"]) for r in rows)
    obs = np.zeros((len(rows), t_max, 6), np.float32)
    actions = np.zeros((len(rows), t_max, config.action_dim), np.float32)
    targets = np.zeros((len(rows), t_max, h), np.float32)
    mask = np.zeros((len(rows), t_max, h), np.float32)
    k = np.arange(1, h + 1)
    for e, r in enumerate(rows):
        o = r["obs"].astype(np.float64)
        n = len(o)
        u1 = np.nan_to_num(r["u1"])
        obs[e, :n] = o
        future = np.arange(n)[:, None] + k  # row of z2_{t+k}
        valid = future < n
        z2 = o[np.minimum(future, n - 1), 3]
        targets[e, :n] = np.where(valid, z2 - (o[:, 3:4] + config.dt * k * o[:, 4:5]), 0.0)
        mask[e, :n] = valid
        actions[e, :n] = _decoder_actions(r, u1, config)
    return EpisodeBatch(*(torch.from_numpy(x) for x in (obs, actions, targets, mask)))


def _decoder_actions(episode: dict, u1: np.ndarray, config: AISConfig) -> np.ndarray:
    """(T, action_dim): the CAV's action at each step, or with ``condition_on_plan`` its plan.

    The plan is the one the CAV made at that step (recorded from schema version 2 on).  Older
    datasets have none, and their recorded future actions stand in, which carry the HDV's future
    wherever the CAV reacted to it (docs/ais.md).
    """
    n = len(u1)
    if config.condition_on_plan and "plan" in episode:
        plan = np.nan_to_num(episode["plan"])
        if plan.shape[1] < config.action_dim:
            raise ValueError(f"the dataset's plans have {plan.shape[1]} steps; the model needs {config.action_dim}")
        return plan[:, : config.action_dim]
    rows = np.minimum(np.arange(n)[:, None] + np.arange(config.action_dim), n - 1)
    return u1[rows]


def fit_normalisation(model: AISModel, batch: EpisodeBatch) -> None:
    """Set the model's input and output scales from the training episodes."""
    valid = batch.mask[..., 0] > 0
    obs = batch.obs[valid]
    model.obs_mean.copy_(obs.mean(0))
    model.obs_std.copy_(obs.std(0).clamp(min=1e-3))
    model.action_scale.fill_(3.0)  # the largest CAV deceleration, m/s^2
    sq = (batch.targets**2 * batch.mask).sum((0, 1)) / batch.mask.sum((0, 1)).clamp(min=1)
    model.target_std.copy_(sq.sqrt().clamp(min=1e-3))


def predictions(model: AISModel, batch: EpisodeBatch) -> torch.Tensor:
    """Predicted targets (E, T, H * outputs), metres."""
    return model.decode(model.encode_sequence(batch.obs), batch.actions) * model.target_std


def rmse(model: AISModel, batch: EpisodeBatch, chunk: int = 256) -> dict[str, Any]:
    """RMSE (m) of the predicted positions: overall, per horizon step and per output."""
    cfg = model.config
    sq, count = torch.zeros(cfg.horizon * cfg.outputs), torch.zeros(cfg.horizon * cfg.outputs)
    with torch.no_grad():
        for start in range(0, len(batch.obs), chunk):
            part = batch.take(slice(start, start + chunk))
            err = (predictions(model, part) - part.targets) ** 2 * part.mask
            sq += err.sum((0, 1))
            count += part.mask.sum((0, 1))
    sq, count = sq.reshape(cfg.horizon, cfg.outputs), count.reshape(cfg.horizon, cfg.outputs).clamp(min=1)
    return {
        "rmse": float((sq.sum() / count.sum()).sqrt()),
        "rmse_per_step": (sq.sum(1) / count.sum(1)).sqrt().tolist(),
        "rmse_per_output": (sq.sum(0) / count.sum(0)).sqrt().tolist(),
        "targets": int(count.sum()),
    }


def train(
    data: Dataset,
    config: AISConfig,
    epochs: int = 300,
    batch_size: int = 32,
    lr: float = 3e-3,
    patience: int = 30,
    seed: int = 0,
    log_dir: str | None = None,
    progress: bool = True,
    minutes: float | None = None,
    **resuming: Any,
):
    """Train a model of ``config`` on ``data``'s training split, early-stopped on validation RMSE
    (see :func:`fit` for the arguments; ``resuming`` takes its ``resume`` and ``run_key``).

    Returns:
        ``(model, history)``: the best model (by validation RMSE) and the per-epoch figures.
    """
    torch.manual_seed(seed)
    model = AISModel(config)
    train_batch = episode_batch(data, split_indices(data, "train"), config)
    val_batch = episode_batch(data, split_indices(data, "validation"), config)
    return fit(
        model, train_batch, val_batch, epochs, batch_size, lr, patience, seed, log_dir, progress, minutes, **resuming
    )


def fit(
    model: AISModel,
    train_batch: EpisodeBatch,
    val_batch: EpisodeBatch,
    epochs: int = 300,
    batch_size: int = 32,
    lr: float = 3e-3,
    patience: int = 30,
    seed: int = 0,
    log_dir: str | None = None,
    progress: bool = True,
    minutes: float | None = None,
    resume: Path | None = None,
    run_key: dict[str, Any] | None = None,
):
    """Fit ``model``'s normalisation and weights to ``train_batch`` with Adam on the MMD surrogate,
    keeping the weights of the best validation RMSE and stopping after ``patience`` epochs without
    a better one.

    Args:
        epochs: most passes over the training episodes.
        batch_size: episodes per gradient step.
        lr: Adam's initial learning rate (halved on a validation plateau).
        seed: the order of the batches.
        log_dir: TensorBoard log directory, if any.
        minutes: wall-clock budget; no epoch starts after it is spent (None: no limit).
        resume: a training-state file (:mod:`train.training_state`): the run continues from the
            state saved there for ``run_key``, and saves its state there after every epoch.
        run_key: what identifies the run (data and options), checked on resuming.

    Returns:
        ``(model, history)``: the best model and the per-epoch figures.

    Raises:
        TrainingDiverged: if the loss turns NaN or infinite (the saved state is the last good one).
    """
    rng = np.random.default_rng(seed)
    fit_normalisation(model, train_batch)
    optimiser = torch.optim.Adam(model.parameters(), lr=lr)
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(optimiser, factor=0.5, patience=patience // 3)
    run = {"best": None, "best_rmse": np.inf, "since_best": 0, "history": [], "seconds": 0.0}
    saved = load_state(resume, run_key or {}) if resume is not None else None
    if saved is not None:
        model.load_state_dict(saved["model"])
        optimiser.load_state_dict(saved["optimiser"])
        scheduler.load_state_dict(saved["scheduler"])
        rng.bit_generator.state = saved["rng"]
        run = saved["run"]
    writer = _tensorboard(log_dir)
    lengths = train_batch.mask[..., 0].sum(1).numpy()
    order = np.argsort(lengths, kind="stable")  # batches of similar lengths pad little
    batches = [order[i : i + batch_size] for i in range(0, len(order), batch_size)]
    start = time.perf_counter() - run["seconds"]
    first = len(run["history"])
    if saved is not None and progress:
        tqdm.write(f"train-ais: resuming at epoch {first} of {epochs} from {resume}")
    bar = tqdm(range(first, epochs), initial=first, total=epochs, disable=not progress, desc="train-ais")
    for epoch in bar:
        if run["since_best"] >= patience or (minutes is not None and time.perf_counter() - start > 60.0 * minutes):
            break
        loss = _train_epoch(model, train_batch, batches, rng, optimiser, epoch, resume)
        model.eval()
        val = rmse(model, val_batch)["rmse"]
        scheduler.step(val)
        run["history"].append({"epoch": epoch, "loss": loss, "val_rmse": val})
        if writer is not None:
            writer.add_scalar("loss/train", loss, epoch)
            writer.add_scalar("rmse/validation", val, epoch)
        bar.set_postfix(val_rmse=f"{val:.4f}")
        if val < run["best_rmse"] - 1e-5:
            run.update(best=copy.deepcopy(model.state_dict()), best_rmse=val, since_best=0)
        else:
            run["since_best"] += 1
        run["seconds"] = time.perf_counter() - start
        if resume is not None:
            state = {"model": model.state_dict(), "optimiser": optimiser.state_dict(), "rng": rng.bit_generator.state}
            save_state(resume, run_key or {}, {**state, "scheduler": scheduler.state_dict(), "run": run})
    if run["best"] is None:
        raise TrainingDiverged("no epoch gave a finite validation RMSE; no checkpoint was written")
    model.load_state_dict(run["best"])
    model.eval()
    if writer is not None:
        writer.close()
    seconds = time.perf_counter() - start
    return model, {"epochs": run["history"], "best_val_rmse": run["best_rmse"], "train_seconds": seconds}


def _train_epoch(model, batch: EpisodeBatch, batches: list, rng, optimiser, epoch: int, resume: Path | None) -> float:
    """One pass over ``batches`` (in ``rng``'s order); the mean loss.  A non-finite loss stops the
    run before the step it would poison."""
    model.train()
    losses = []
    for b in rng.permutation(len(batches)):
        part = batch.take(batches[b])
        t_max = int(part.mask[..., 0].sum(1).max()) + 1
        part = EpisodeBatch(part.obs[:, :t_max], part.actions[:, :t_max], part.targets[:, :t_max], part.mask[:, :t_max])
        loss = mmd_surrogate(predictions(model, part) / model.target_std, part.targets / model.target_std, part.mask)
        if not bool(torch.isfinite(loss)):
            kept = f"; the state after epoch {epoch - 1} is kept in {resume}" if resume is not None and epoch else ""
            raise TrainingDiverged(
                f"the training loss turned non-finite in epoch {epoch}{kept}; no checkpoint was written "
                "(a lower learning rate, or checking the data, may help)"
            )
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(float(loss.detach()))
    return float(np.mean(losses))


def _tensorboard(log_dir: str | None):
    if log_dir is None:
        return None
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise ValueError("--tensorboard needs the tensorboard package: pip install tensorboard") from None
    return SummaryWriter(log_dir)


def train_from_dataset(
    dataset: str | Sequence[str],
    preset: str,
    out: str,
    epochs: int = 300,
    seed: int = 0,
    condition_on_plan: bool = False,
    patience: int = 30,
    log_dir: str | None = None,
    progress: bool = True,
    horizon: int | None = None,
    batch_size: int = 32,
    minutes: float | None = None,
) -> dict:
    """Train the ``preset`` model on the dataset directory ``dataset`` (or on several, their
    episodes combined, each keeping its own splits) and write checkpoint ``out``
    (``condition_on_plan`` turns the option on for a preset that has it off; ``horizon``, in
    steps, replaces the preset's H, for an MPC of that horizon; ``batch_size`` episodes per
    gradient step; ``minutes`` of wall clock at most).

    Returns the summary written into the checkpoint: training figures, the test-split RMSE and
    the dataset's fingerprint.
    """
    check_checkpoint_path(out)
    paths = [dataset] if isinstance(dataset, (str, os.PathLike)) else list(dataset)
    sources = [load_dataset(p) for p in paths]
    data = combine_datasets(sources)
    overrides = {"condition_on_plan": True} if condition_on_plan else {}
    if horizon is not None:
        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
        overrides["horizon"] = horizon
    config = make_config(preset, dt=float(data.manifest["env_config"]["dt"]), **overrides)
    check_splits(data, paths)
    run_key = {
        "dataset": fingerprint(data.manifest),
        "config": dataclasses.asdict(config),
        "options": [epochs, batch_size, patience, seed],
    }
    model, history = train(
        data,
        config,
        epochs=epochs,
        batch_size=batch_size,
        patience=patience,
        seed=seed,
        log_dir=log_dir,
        progress=progress,
        minutes=minutes,
        resume=state_path(out),
        run_key=run_key,
    )
    test = rmse(model, episode_batch(data, split_indices(data, "test"), config))
    seen = [
        training_episodes(d, np.concatenate([split_indices(d, "train"), split_indices(d, "validation")]))
        for d in sources
    ]
    summary = {
        "trained_on": {key: seeds for part in seen for key, seeds in part.items()},
        "dataset": str(paths[0]) if len(paths) == 1 else [str(p) for p in paths],
        "dataset_fingerprint": fingerprint(data.manifest),
        "dataset_fingerprints": [fingerprint(d.manifest) for d in sources],
        "strategy": data.manifest["spec"]["strategy"],
        "epochs": len(history["epochs"]),
        "best_val_rmse": history["best_val_rmse"],
        "train_seconds": history["train_seconds"],
        "test_rmse": test["rmse"],
        "test_rmse_per_step": test["rmse_per_step"],
        "parameters": sum(p.numel() for p in model.parameters()),
        "seed": seed,
        "batch_size": batch_size,
    }
    save_checkpoint(model, out, preset, summary)
    state_path(out).unlink(missing_ok=True)
    return summary


def check_splits(data: Dataset, paths: Sequence) -> None:
    """Refuse a dataset lacking a training, validation or test episode (``episode_index % 10``)."""
    empty = [name for name in ("train", "validation", "test") if len(split_indices(data, name)) == 0]
    if empty:
        raise ValueError(
            f"{', '.join(map(str, paths))}: {len(data)} episodes leave the {' and '.join(empty)} split empty "
            "(episode i goes to test if i % 10 == 8, validation if 9, training otherwise); generate at least 10"
        )
