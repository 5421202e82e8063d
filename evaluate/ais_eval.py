"""Scoring a trained AIS model on a dataset, and the figure of the paper's Fig. 3."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FixedLocator, NullLocator

from agents.ais_model import load_checkpoint
from agents.bayes import PosteriorConfig
from agents.shipped import ais_path
from evaluate.bayes_floor import bayes_floor, summarise
from merge_env.human import IRL
from merge_env.registration import ENV_ID
from train.ais_training import episode_batch, predictions, rmse, split_indices
from train.dataset import fingerprint, load_dataset, seen_by
from train.families import family_of_run
from train.jobs.files import save_figure


def model_saw(extra: dict[str, Any], data) -> np.ndarray:
    """Which episodes of ``data`` the model of checkpoint metadata ``extra`` trained or validated on:
    by env seed within the same strategy and env (``trained_on``); for a checkpoint without that
    record, its training split if ``data`` is its training dataset (by fingerprint)."""
    if "trained_on" in extra:
        return seen_by(extra["trained_on"], data)
    fingerprints = [extra.get("dataset_fingerprint"), *extra.get("dataset_fingerprints", [])]
    seen = np.zeros(len(data), bool)
    if fingerprint(data.manifest) in fingerprints:
        seen[split_indices(data, "train")] = seen[split_indices(data, "validation")] = True
    return seen


def evaluate_ais(
    model_ref: str,
    dataset: str,
    figure: str | None = None,
    floor: bool = True,
    particles: int = 256,
    progress: bool = True,
    split: str = "auto",
) -> dict[str, Any]:
    """How well ``model_ref`` (a checkpoint path or a shipped name) predicts the HDV on
    ``dataset``'s held-out episodes: with ``split="auto"`` its test split if the model was trained
    on this dataset, else every episode; ``"test"`` or ``"all"`` choose.

    Returns the RMSE (m) over all targets, per horizon step, per episode step and without the
    predictions made at ``t = 0``; ``metrics``: RMSE, ADE, FDE and the miss rate at 2 m of the
    model and of constant velocity; and with ``floor``, the Bayes floor
    (:mod:`evaluate.bayes_floor`, ``particles`` per episode) with the model's ratio to it,
    bootstrap intervals, and the posterior's calibration.  ``figure`` (a path) gets the paper's
    Fig. 3 for one episode, and beside it (``..._by_step``) the RMSE per episode step against the
    floor's band.
    """
    path = ais_path(model_ref)
    model, meta = load_checkpoint(path)
    c = model.config
    if (c.obs_dim, c.outputs, c.actions) != (6, 1, 1):
        raise ValueError(
            f"{path}: a model of {c.obs_dim} inputs and {c.outputs} outputs a step (NGSIM's shape) cannot score "
            "a generated dataset, whose steps have 6 inputs and 1 predicted position; `merge-ramp ngsim` scores it"
        )
    data = load_dataset(dataset)
    if split not in ("auto", "test", "all"):
        raise ValueError(f"split must be auto, test or all, got {split!r}")
    seen = model_saw(meta["extra"], data)
    same = bool(seen.any())
    chosen = ("test" if same else "all") if split == "auto" else split
    candidates = split_indices(data, chosen)
    episodes = candidates[~seen[candidates]]
    left_out = len(candidates) - len(episodes)
    if len(candidates) == 0:
        raise ValueError(f"{dataset}: its {len(data)} episodes leave the {chosen} split empty; generate at least 10")
    if len(episodes) == 0:
        raise ValueError(
            f"{dataset}: the model trained or validated on all {left_out} episodes of the {chosen} split "
            "(the same env seeds of the same strategy and env); generate others with another --seed"
        )
    batch = episode_batch(data, episodes, model.config)
    spec = data.manifest["spec"]
    family = family_of_run(spec.get("env", ENV_ID), spec.get("config", {}))
    out = {
        "model": str(path),
        "preset": meta["preset"],
        "dataset": str(dataset),
        "driver_family": family,
        "split": chosen,
        "training_data": same,
        "episodes": len(episodes),
        "left_out": left_out,
        "left_out_why": "the model trained or validated on them" if left_out else None,
        **rmse(model, batch),
    }
    out.update(_by_episode_step(model, batch))
    with torch.no_grad():
        error = (predictions(model, batch) - batch.targets).double().numpy()
    targets, mask = batch.targets.double().numpy(), batch.mask.numpy() > 0
    out["metrics"] = {"model": forecast_metrics(error, mask), "constant_velocity": forecast_metrics(-targets, mask)}
    bands = None
    if floor and family != IRL:  # the floor knows the IRL driver class, which these drivers are not of
        out["floor_skipped"] = f"no Bayes floor: the {family} drivers are not of the IRL model class"
        floor = False
    if floor:
        f = bayes_floor(data, episodes, model.config.horizon, PosteriorConfig(particles=particles), progress=progress)
        t = mask.shape[1]
        floor_error = f.mean[:, :t] - targets
        out["floor"] = summarise(error**2, floor_error**2, mask)
        out["floor"]["constant_velocity"] = summarise(targets**2, floor_error**2, mask)["overall"]
        out["metrics"]["floor"] = forecast_metrics(floor_error, mask)
        out["calibration"] = {
            "mse": float(np.mean(floor_error[mask] ** 2)),
            "mean_variance": float(np.mean(f.variance[:, :t][mask])),
            "particles": particles,
        }
        bands = per_step_band(floor_error**2, mask)
    if figure:
        shown = most_interactive(batch, model.config.horizon)
        save_figure(prediction_figure(model, batch.take([shown]), f"AIS ({meta['preset']}) on {dataset}"), figure)
        out["figure"] = str(figure)
        by_step = Path(figure).with_name(Path(figure).stem + "_by_step" + Path(figure).suffix)
        save_figure(by_step_figure(error, targets, mask, bands, f"AIS ({meta['preset']}) on {dataset}"), by_step)
        out["figure_by_step"] = str(by_step)
    return out


def forecast_metrics(error: np.ndarray, mask: np.ndarray, miss_distance: float = 2.0) -> dict[str, float]:
    """RMSE, ADE (mean absolute error over the horizon), FDE (at the horizon's last step, over
    predictions whose horizon is complete) and the miss rate (FDE above ``miss_distance`` m) of
    prediction errors (E, T, H), m."""
    final = mask[..., -1]
    fde = np.abs(error[..., -1][final])
    return {
        "rmse": float(np.sqrt(np.mean(error[mask] ** 2))),
        "ade": float(np.mean(np.abs(error[mask]))),
        "fde": float(np.mean(fde)),
        f"miss_rate_{miss_distance:g}m": float(np.mean(fde > miss_distance)),
    }


def per_step_band(sq: np.ndarray, mask: np.ndarray, resamples: int = 500, seed: int = 0) -> dict[str, np.ndarray]:
    """Per episode step: the RMSE of squared errors ``sq`` (E, T, H) and its 95 % bootstrap band
    (episodes resampled)."""
    m = mask.astype(float)
    num, den = (sq * m).sum(2), m.sum(2)  # (E, T)
    draws = np.random.default_rng(seed).integers(0, len(m), (resamples, len(m)))
    seen = den.sum(0) > 0
    out = {key: np.full(m.shape[1], np.nan) for key in ("rmse", "low", "high")}
    with np.errstate(invalid="ignore", divide="ignore"):  # a resample may miss a late step
        boot = np.sqrt(num[draws][:, :, seen].sum(1) / den[draws][:, :, seen].sum(1))
    out["rmse"][seen] = np.sqrt(num.sum(0)[seen] / den.sum(0)[seen])
    out["low"][seen], out["high"][seen] = np.nanpercentile(boot, [2.5, 97.5], axis=0)
    return out


def by_step_figure(error: np.ndarray, targets: np.ndarray, mask: np.ndarray, floor_band, title: str) -> Figure:
    """RMSE of the predictions made at each episode step: the model, constant velocity, and the
    Bayes floor with its 95 % band."""
    fig = Figure(figsize=(7, 4), constrained_layout=True)
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    m = mask.astype(float)
    count = m.sum((0, 2))
    steps = np.flatnonzero(count >= min(10 * mask.shape[2], count.max()))  # 10 predictions or more
    for sq, label, style in ((error**2, "AIS model", "-"), (targets**2, "constant velocity", ":")):
        with np.errstate(invalid="ignore", divide="ignore"):
            curve = np.sqrt((sq * m).sum((0, 2)) / m.sum((0, 2)))
        ax.plot(steps, curve[steps], style, label=label)
    if floor_band is not None:
        ax.plot(steps, floor_band["rmse"][steps], color="k", lw=1, label="Bayes floor")
        ax.fill_between(
            steps, floor_band["low"][steps], floor_band["high"][steps], color="k", alpha=0.15, label="floor, 95 % band"
        )
    ax.set_yscale("log")
    ax.set_xlabel("episode step t of the prediction")
    ax.set_ylabel("RMSE over the horizon (m)")
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return fig


def _by_episode_step(model, batch) -> dict[str, Any]:
    """RMSE (m) of the predictions made at each step ``t`` of the episodes (``rmse_per_time``,
    t = 0, 1, ...: how fast the error falls as the HDV's driving is seen), and over every step
    but ``t = 0`` (``rmse_after_first_step``)."""
    with torch.no_grad():
        sq = ((predictions(model, batch) - batch.targets) ** 2 * batch.mask).sum((0, 2))
    count = batch.mask.sum((0, 2))
    seen = count > 0
    return {
        "rmse_after_first_step": float((sq[1:].sum() / count[1:].sum()).sqrt()),
        "rmse_per_time": (sq[seen] / count[seen]).sqrt().tolist(),
    }


MOVING_M = 30.0  # an HDV that drives at least this far in its episode is not just waiting


def most_interactive(batch, horizon: int) -> int:
    """The episode whose HDV changes its acceleration most (the spread of ``u2_prev``) while it
    drives on (at least :data:`MOVING_M`), among those longer than the horizon: one where there
    is something to predict. The longest episode, which Fig. 3 used to show, is often an HDV
    standing still at its stop line for the whole episode."""
    valid = batch.mask[..., 0].numpy() > 0  # a prefix of each episode's rows
    obs = batch.obs.numpy().astype(np.float64)
    rows = valid.sum(1)
    u2 = np.where(valid, obs[..., 5], 0.0)
    mean = u2.sum(1) / np.maximum(rows, 1)
    spread = np.sqrt((np.where(valid, obs[..., 5] - mean[:, None], 0.0) ** 2).sum(1) / np.maximum(rows, 1))
    moved = obs[np.arange(len(obs)), np.maximum(rows - 1, 0), 3] - obs[:, 0, 3] >= MOVING_M
    score = spread - np.where(moved, 0.0, 1e3)  # a waiting HDV only if none drives on
    return int(np.where(rows > horizon, score, -np.inf).argmax())


def _error_ticks(limits: tuple[float, float]) -> list[float]:
    """0 and the decades from 0.1 m out to the axis's limits, on each side that has data."""
    lo, hi = limits
    decades = [10.0**k for k in range(-1, 4)]
    return [-d for d in reversed(decades) if -d >= lo] + [0.0] + [d for d in decades if d <= hi]


def prediction_figure(model, one, title: str, times: int = 5) -> Figure:
    """Predicted (dashed) and reference (solid) HDV positions over the horizon from several times
    of one episode (``one``: an :class:`~train.ais_training.EpisodeBatch` of one episode), and below
    them each prediction's error, which is too small to see on the positions' scale."""
    cfg = model.config
    with torch.no_grad():
        residual = predictions(model, one)[0].numpy()
    obs = one.obs[0].numpy()
    targets, mask = one.targets[0].numpy(), one.mask[0].numpy() > 0
    length = int(mask[:, 0].sum())
    k_dt = cfg.dt * np.arange(1, cfg.horizon + 1)
    fig = Figure(figsize=(7, 6.5), constrained_layout=True)
    FigureCanvasAgg(fig)
    ax, err = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax.plot(np.arange(length + 1) * cfg.dt, obs[: length + 1, 3], color="0.3", label="HDV (reference)")
    for i, t in enumerate(np.linspace(0, max(length - cfg.horizon, 0), times).astype(int)):
        cv = obs[t, 3] + k_dt * obs[t, 4]
        ax.plot(
            t * cfg.dt + k_dt, cv + residual[t], "--", color=f"C{i}", label=f"predicted from t = {t * cfg.dt:.1f} s"
        )
        ax.plot(t * cfg.dt, obs[t, 3], "o", color=f"C{i}")
        valid = mask[t]
        err.plot(t * cfg.dt + k_dt[valid], (residual[t] - targets[t])[valid], "-o", ms=3, color=f"C{i}")
    err.axhline(0.0, color="0.3", lw=1)
    err.set_yscale("symlog", linthresh=0.05)  # linear within 5 cm, so that late, small errors show
    err.yaxis.set_major_locator(FixedLocator(_error_ticks(err.get_ylim())))
    err.yaxis.set_minor_locator(NullLocator())  # symlog's own ticks crowd the labels around 0
    ax.set_ylabel("HDV position z2 (m)")
    err.set_ylabel("prediction error (m, symlog)")
    err.set_xlabel("time (s)")
    for a in (ax, err):
        a.grid(alpha=0.3)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return fig
