"""Scoring a trained AIS model on a dataset, and the figure of the paper's Fig. 3."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from agents.ais_model import load_checkpoint
from agents.shipped import ais_path
from evaluate.ais_floor import first_step_floor
from train.ais_training import episode_batch, predictions, rmse, split_indices
from train.dataset import fingerprint, load_dataset
from train.jobs.files import save_figure


def evaluate_ais(
    model_ref: str, dataset: str, figure: str | None = None, floor_samples: int = 0, progress: bool = True
) -> dict[str, Any]:
    """RMSE (m) of the HDV positions predicted by ``model_ref`` (a checkpoint path or a shipped
    name) on ``dataset``'s held-out episodes: its test split if the model was trained on this
    dataset, else every episode.

    Besides the RMSE over all targets (``rmse``) it gives ``rmse_after_first_step``, without the
    predictions made at ``t = 0``, before any action of the HDV has been seen.  With
    ``floor_samples``, also ``rmse_floor``: the RMSE of a predictor perfect everywhere but at
    ``t = 0``, where it is as good as the HDV's spread over its possible drivers allows (see
    :mod:`evaluate.ais_floor`); no predictor that sees only ``y_0`` there does better.
    Optionally saves the Fig. 3-style figure of one episode.
    """
    path = ais_path(model_ref)
    model, meta = load_checkpoint(path)
    data = load_dataset(dataset)
    same = meta["extra"].get("dataset_fingerprint") == fingerprint(data.manifest)
    episodes = split_indices(data, "test" if same else "all")
    batch = episode_batch(data, episodes, model.config)
    out = {
        "model": str(path),
        "preset": meta["preset"],
        "dataset": str(dataset),
        "split": "test" if same else "all (not the training dataset)",
        "episodes": len(episodes),
        **rmse(model, batch),
    }
    out.update(_by_episode_step(model, batch))
    if floor_samples:
        floor = first_step_floor(data, episodes, model.config.horizon, samples=floor_samples, progress=progress)
        out["rmse_floor"] = float(np.sqrt(floor["sum_squared"] / out["targets"]))
        out["first_step_spread_per_step"] = np.sqrt(floor["mse_per_step"]).tolist()
        out["floor_samples"] = floor_samples
    if figure:
        longest = int(batch.mask[..., 0].sum(1).argmax())
        save_figure(prediction_figure(model, batch.take([longest]), f"AIS ({meta['preset']}) on {dataset}"), figure)
        out["figure"] = figure
    return out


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
    ax.set_ylabel("HDV position z2 (m)")
    err.set_ylabel("prediction error (m, symlog)")
    err.set_xlabel("time (s)")
    for a in (ax, err):
        a.grid(alpha=0.3)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return fig
