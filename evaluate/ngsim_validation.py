"""Validation of the AIS model on NGSIM I-80 mergers (the paper's subsection on NGSIM, its Fig. 2).

The mergers found in the files are split by vehicle (seeded: 20 % test, 10 % validation, the
rest trains), the ``ngsim`` preset is trained on them with the same :func:`train.ais_training.fit`
as the generated-data model, and the test vehicles' one-step (0.1 s) predictions of the ramp
vehicle's lateral and longitudinal position are scored.

Targets, as the model learns them: the longitudinal position beyond constant velocity,
``Y_{t+1} - (Y_t + dt v_t)``; the lateral position minus the training vehicles' mean lateral
position (the 9 inputs hold no lateral position, as in the paper, so the model infers it from
where the vehicles are on the road).  Baselines in the summary: constant velocity for the
longitudinal position, that mean for the lateral one.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.ais_model import AISModel, make_config
from train.ais_training import EpisodeBatch, fit, predictions, save_checkpoint
from train.jobs.files import save_figure, write_json, write_text
from train.jobs.outputs import OutputDir
from train.ngsim.mergers import RAMP_LANE, TARGET_LANE, Merger, find_mergers
from train.ngsim.tracks import load_tracks

OUTPUTS = ("lateral", "longitudinal")
TEST_FRACTION, VALIDATION_FRACTION = 0.2, 0.1


def vehicle_split(n: int, seed: int = 0) -> np.ndarray:
    """``"train"``, ``"validation"`` or ``"test"`` for each of ``n`` mergers (seeded, by vehicle)."""
    if n < 3:
        raise ValueError(f"found {n} merging vehicles; the validation needs at least 3 (train, validation, test)")
    order = np.random.default_rng(seed).permutation(n)
    n_test = max(1, round(TEST_FRACTION * n))
    n_val = max(1, round(VALIDATION_FRACTION * n))
    split = np.full(n, "train", dtype=object)
    split[order[:n_test]] = "test"
    split[order[n_test : n_test + n_val]] = "validation"
    return split


def references(m: Merger, lateral_reference: float, dt: float) -> np.ndarray:
    """(T-1, 2) what each frame's targets are measured from: the lateral reference, and the
    longitudinal position at constant velocity one frame on, ``Y_t + dt v_t``."""
    return np.stack(
        [np.full(len(m.time_ms) - 1, lateral_reference), m.longitudinal[:-1] + dt * m.inputs[:-1, 1]], axis=1
    )


def merger_batch(mergers: Sequence[Merger], lateral_reference: float, dt: float) -> EpisodeBatch:
    """Padded tensors of ``mergers``: the 9 inputs, the 3 accelerations as the decoder's actions
    and the two targets of the next frame beyond their :func:`references`."""
    t_max = max(len(m.time_ms) for m in mergers)
    obs = np.zeros((len(mergers), t_max, 9), np.float32)
    actions = np.zeros((len(mergers), t_max, 3), np.float32)
    targets = np.zeros((len(mergers), t_max, 2), np.float32)
    mask = np.zeros((len(mergers), t_max, 2), np.float32)
    for e, m in enumerate(mergers):
        n = len(m.time_ms)
        obs[e, :n] = m.inputs
        actions[e, :n] = m.inputs[:, 2::3]
        targets[e, : n - 1] = np.stack([m.lateral[1:], m.longitudinal[1:]], axis=1) - references(
            m, lateral_reference, dt
        )
        mask[e, : n - 1] = 1.0
    return EpisodeBatch(*(torch.from_numpy(x) for x in (obs, actions, targets, mask)))


def _rmse(err: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    """``rmse_lateral`` and ``rmse_longitudinal`` over the valid frames of (E, T, 2) errors."""
    values = np.sqrt((err**2 * mask).sum((0, 1)) / np.maximum(mask.sum((0, 1)), 1))
    return {f"rmse_{o}": float(v) for o, v in zip(OUTPUTS, values)}


def score(model: AISModel, mergers: Sequence[Merger], batch: EpisodeBatch):
    """The model's predictions (E, T, 2) for ``batch`` (the tensors of ``mergers``), their RMSEs
    overall and per vehicle, and the baselines' (a zero residual: the training mean laterally,
    constant velocity longitudinally)."""
    with torch.no_grad():
        predicted = predictions(model, batch).numpy()
    targets, mask = batch.targets.numpy(), batch.mask.numpy()
    err = predicted - targets
    vehicles = [
        {
            "group": m.group,
            "ramp_id": m.ramp_id,
            "lead_id": m.lead_id,
            "lag_id": m.lag_id,
            "frames": len(m.time_ms),
            **_rmse(err[e : e + 1], mask[e : e + 1]),
        }
        for e, m in enumerate(mergers)
    ]
    base = _rmse(targets, mask)
    baseline = {
        "rmse_lateral_train_mean": base["rmse_lateral"],
        "rmse_longitudinal_constant_velocity": base["rmse_longitudinal"],
    }
    return predicted, {**_rmse(err, mask), "vehicles": vehicles}, baseline


def validate_ngsim(
    paths: Sequence[str | Path],
    out: str | Path,
    epochs: int = 300,
    patience: int = 30,
    seed: int = 0,
    location: str | None = "i-80",
    ramp_lane: int = RAMP_LANE,
    target_lane: int = TARGET_LANE,
    progress: bool = True,
) -> dict[str, Any]:
    """Find the mergers of ``paths``, train the ``ngsim`` AIS preset on them and score its test vehicles.

    ``location`` selects the CSV's rows (``None``: all); ``ramp_lane`` and ``target_lane`` are
    I-80's on-ramp and the lane it merges into (another site may number them differently).

    Writes into ``out``: ``model.pt`` (the checkpoint), ``mergers.csv`` (every merger, its split
    and, for test vehicles, its RMSEs), ``ngsim_predictions.png`` (the paper's Fig. 2 style) and
    ``summary.json``.

    Returns:
        The summary: ``mergers`` found, the cleaning ``report``, ``test`` RMSEs overall and per
        vehicle (m), the ``baseline`` RMSEs and the training figures.
    """
    with OutputDir(out, "ngsim") as out:
        return _validate(paths, out, epochs, patience, seed, location, ramp_lane, target_lane, progress)


def _validate(paths, out: Path, epochs, patience, seed, location, ramp_lane, target_lane, progress) -> dict[str, Any]:
    tracks = load_tracks(paths, location)
    counts: dict = {}
    mergers = find_mergers(tracks, ramp_lane, target_lane, counts=counts)
    split = vehicle_split(len(mergers), seed)
    parts = {s: [m for m, k in zip(mergers, split) if k == s] for s in ("train", "validation", "test")}
    config = make_config("ngsim")
    lateral_reference = float(np.mean(np.concatenate([m.lateral for m in parts["train"]])))
    batches = {s: merger_batch(ms, lateral_reference, config.dt) for s, ms in parts.items()}
    torch.manual_seed(seed)
    model, history = fit(
        AISModel(config),
        batches["train"],
        batches["validation"],
        epochs=epochs,
        patience=patience,
        batch_size=8,
        seed=seed,
        progress=progress,
    )
    predicted, test, baseline = score(model, parts["test"], batches["test"])
    summary = {
        "files": [str(p) for p in paths],
        "location": location,
        "lanes": {"ramp": ramp_lane, "target": target_lane},
        "mergers": len(mergers),
        "split": {s: len(ms) for s, ms in parts.items()},
        "report": {**tracks.report, **counts},
        "test": test,
        "baseline": baseline,
        "epochs": len(history["epochs"]),
        "best_val_rmse": history["best_val_rmse"],
        "train_seconds": history["train_seconds"],
        "seed": seed,
        "lateral_reference_m": lateral_reference,
    }
    save_checkpoint(
        model, out / "model.pt", "ngsim", {k: summary[k] for k in ("mergers", "split", "seed", "lateral_reference_m")}
    )
    _write_mergers_csv(out / "mergers.csv", mergers, split, {id(m): v for m, v in zip(parts["test"], test["vehicles"])})
    save_figure(
        prediction_figure(parts["test"][:3], predicted[:3], lateral_reference, config.dt), out / "ngsim_predictions.png"
    )
    write_json(out / "summary.json", summary)
    return summary


def _write_mergers_csv(path: Path, mergers: list[Merger], split: np.ndarray, scores: dict[int, dict]) -> None:
    lines = ["group,ramp_id,lead_id,lag_id,merge_time_ms,frames,split,rmse_lateral,rmse_longitudinal"]
    for m, s in zip(mergers, split):
        score = scores.get(id(m), {})
        lines.append(
            f"{m.group},{m.ramp_id},{m.lead_id},{m.lag_id},{m.merge_time_ms},{len(m.time_ms)},{s},"
            f"{score.get('rmse_lateral', '')},{score.get('rmse_longitudinal', '')}"
        )
    write_text(path, "\n".join(lines) + "\n")


def prediction_figure(mergers: Sequence[Merger], predicted: np.ndarray, lateral_reference: float, dt: float):
    """The paper's Fig. 2: for each vehicle (a column), the reference and one-step predicted
    lateral (top) and longitudinal (bottom) positions against time."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.6 * max(len(mergers), 1), 5.5), constrained_layout=True)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, max(len(mergers), 1), squeeze=False)
    for c, m in enumerate(mergers):
        n = len(m.time_ms)
        t = (m.time_ms - m.time_ms[0]) / 1000.0
        lateral, longitudinal = (predicted[c, : n - 1] + references(m, lateral_reference, dt)).T
        for row, (ref, pred, label) in enumerate(
            ((m.lateral, lateral, "lateral position (m)"), (m.longitudinal, longitudinal, "longitudinal position (m)"))
        ):
            ax = axes[row, c]
            ax.plot(t, ref, color="0.2", label="reference")
            ax.plot(t[1:], pred, "--", color="tab:red", label="AIS prediction (0.1 s ahead)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0, c].set_title(f"({chr(97 + c)}) vehicle {m.ramp_id}, {Path(m.group).name}", fontsize=9)
        axes[1, c].set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8)
    return fig
