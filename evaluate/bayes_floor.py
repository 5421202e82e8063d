"""The Bayes floor of HDV prediction, and any history-based predictor scored the same way.

The best predictor there can be knows the driver model class and the prior over its styles, and
conditions on everything observed so far: at episode step ``t`` its prediction of ``z2_{t+k}`` is
the mean, over the posterior of the driver's style given the HDV's actions up to ``t``, of the
HDV's position when each style drives against the CAV's future
(:class:`agents.predictors.BayesPredictor`).  The CAV's recorded future is used to roll the
drivers forward, not as evidence, which is exact for any predictor whose plan is made from the
history alone (an MPC's is).  No predictor of the same inputs has a lower expected squared error
on these targets.

:func:`score_predictor` runs any :class:`agents.predictors.Predictor` through recorded episodes
in the same way (the online IRL estimate, constant velocity, ...); :func:`bayes_floor` is it for
the Bayes predictor, with the posterior's variance, which a calibrated posterior matches to the
floor's squared error on average.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from agents.bayes import PosteriorConfig
from agents.predictors import BayesPredictor, Predictor
from merge_env.config import make_config
from merge_env.driver import DriverDistribution
from merge_env.scenario import Scenario
from train.dataset import Dataset


@dataclass
class PredictorScores:
    """Per episode, step ``t`` and horizon step ``k`` (E, T, H): a predictor's prediction of
    ``z2_{t+k}`` as a displacement beyond constant velocity (m, as the AIS model's targets), the
    variance it gives it (m^2; the Bayes predictor only), and where a target exists."""

    mean: np.ndarray
    variance: np.ndarray | None
    mask: np.ndarray


def score_predictor(
    make: Callable[[Scenario], Predictor],
    data: Dataset,
    episodes: np.ndarray,
    horizon: int,
    prior: DriverDistribution | None = None,
    block: int = 50,
    progress: bool = True,
    desc: str = "predictor",
) -> PredictorScores:
    """Run the predictor ``make(scenario)`` through ``data``'s ``episodes``, step by step, and
    collect its predictions for the CAV's recorded future actions.

    Args:
        prior: the style distribution the scenario (and so a Bayes predictor) assumes (default:
            the dataset's own).
        block: episodes run together (results do not depend on it).
    """
    config = make_config(data.manifest["spec"]["config"])
    if prior is not None:
        config = dataclasses.replace(config, driver_distribution=prior)
    scenario = Scenario(config)
    rows = [data.episode(int(i)) for i in episodes]
    shape = (len(rows), max(len(r["obs"]) for r in rows), horizon)
    has_variance = getattr(make(scenario), "reports_variance", False)
    out = PredictorScores(np.zeros(shape), np.zeros(shape) if has_variance else None, np.zeros(shape, bool))
    for start in tqdm(range(0, len(rows), block), disable=not progress, desc=desc, leave=False):
        _score_block(make(scenario), scenario, rows[start : start + block], horizon, out, start)
    return out


def _score_block(predictor, scenario: Scenario, rows, horizon: int, out: PredictorScores, first: int) -> None:
    n = len(rows)
    lengths = np.array([len(r["obs"]) for r in rows])
    obs = np.zeros((n, lengths.max(), 6))
    plans = np.zeros((n, lengths.max() + horizon))
    for e, r in enumerate(rows):
        obs[e, : lengths[e]] = r["obs"]
        obs[e, lengths[e] :] = r["obs"][-1]  # past an episode's end: its targets are masked
        plans[e, : lengths[e]] = np.nan_to_num(r["u1"])
    k = np.arange(1, horizon + 1)
    k_dt = scenario.config.dt * k
    for t in range(lengths.max() - 1):
        # An ended episode's slot restarts at each step, so that the padding is never evidence.
        predictor.reset(obs[:, t], (t == 0) | (t >= lengths - 1))
        predictor.update(obs[:, t])
        z2, _ = predictor.predict(obs[:, t], plans[:, t : t + horizon])
        live = np.flatnonzero(t < lengths - 1)
        rows_ = first + live
        out.mean[rows_, t] = (z2 - (obs[:, t, 3:4] + k_dt * obs[:, t, 4:5]))[live]
        if out.variance is not None:
            out.variance[rows_, t] = predictor.variance[live]
        out.mask[rows_, t] = (t + k)[None, :] < lengths[live, None]


def bayes_floor(
    data: Dataset,
    episodes: np.ndarray,
    horizon: int,
    config: PosteriorConfig | None = None,
    prior: DriverDistribution | None = None,
    block: int = 50,
    progress: bool = True,
) -> PredictorScores:
    """The Bayes-optimal predictions for ``data``'s ``episodes`` over ``horizon`` steps, with the
    posterior's variance (``config``: how it is sampled, 256 particles by default)."""
    config = config or PosteriorConfig()
    return score_predictor(
        lambda s: BayesPredictor(s, config), data, episodes, horizon, prior, block, progress, desc="Bayes floor"
    )


def summarise(
    sq_model: np.ndarray, sq_floor: np.ndarray, mask: np.ndarray, resamples: int = 1000, seed: int = 0
) -> dict[str, Any]:
    """RMSEs and ratios of a predictor against the floor, from per-target squared errors (E, T, H).

    Returns overall, without ``t = 0``, per horizon step and per episode step: the model's RMSE,
    the floor's, their ratio, and 95 % bootstrap intervals (episodes resampled) of the floor and
    the ratio.
    """
    m = mask.astype(float)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(m), (resamples, len(m)))
    out: dict[str, Any] = {}
    for name, keep in (("overall", np.ones(m.shape[1], bool)), ("after_first_step", np.arange(m.shape[1]) > 0)):
        mm = m * keep[None, :, None]
        per_episode = np.stack([(sq * mm).sum((1, 2)) for sq in (sq_model, sq_floor)])  # (2, E)
        count = mm.sum((1, 2))
        model, floor = np.sqrt(per_episode.sum(1) / count.sum())
        boot = np.sqrt(per_episode[:, draws].sum(2) / count[draws].sum(1))  # (2, resamples)
        out[name] = {
            "rmse": float(model),
            "floor": float(floor),
            "ratio": float(model / floor),
            "floor_ci95": np.percentile(boot[1], [2.5, 97.5]).tolist(),
            "ratio_ci95": np.percentile(boot[0] / boot[1], [2.5, 97.5]).tolist(),
        }
    counts = m.sum((0, 1))
    out["per_horizon_step"] = {
        "rmse": np.sqrt((sq_model * m).sum((0, 1)) / counts).tolist(),
        "floor": np.sqrt((sq_floor * m).sum((0, 1)) / counts).tolist(),
    }
    per_t = m.sum((0, 2))
    seen = per_t > 0
    out["per_episode_step"] = {
        "rmse": np.sqrt((sq_model * m).sum((0, 2))[seen] / per_t[seen]).tolist(),
        "floor": np.sqrt((sq_floor * m).sum((0, 2))[seen] / per_t[seen]).tolist(),
    }
    return out
