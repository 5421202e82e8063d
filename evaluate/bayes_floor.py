"""The Bayes floor of HDV prediction: the error of the best predictor there can be.

That predictor knows the driver model class and the prior over its styles, and conditions on
everything observed so far: at episode step ``t`` its prediction of ``z2_{t+k}`` is the mean, over
the posterior of the driver's style given the HDV's actions up to ``t``
(:class:`agents.bayes.DriverPosterior`), of the HDV's position when each style drives against the
CAV's recorded future.  The CAV's future is used to roll the drivers forward, not as evidence,
which is exact for any predictor whose plan is made from the history alone (an MPC's is).  No
predictor of the same inputs has a lower expected squared error on these targets.

:func:`bayes_floor` gives, per target, the posterior mean and variance; its squared error against
the recorded position is the floor's, and a calibrated posterior has the two agree on average.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from tqdm import tqdm

from agents.bayes import DriverPosterior, PosteriorConfig
from merge_env.config import make_config
from merge_env.driver import DriverDistribution, DriverModel
from merge_env.scenario import Scenario
from train.dataset import Dataset


@dataclass
class FloorTargets:
    """Per episode, step ``t`` and horizon step ``k`` (E, T, H): the posterior-mean prediction of
    ``z2_{t+k}`` as a displacement beyond constant velocity (m, as the AIS model's targets), its
    posterior variance (m^2), and where a target exists."""

    mean: np.ndarray
    variance: np.ndarray
    mask: np.ndarray


def bayes_floor(
    data: Dataset,
    episodes: np.ndarray,
    horizon: int,
    config: PosteriorConfig | None = None,
    prior: DriverDistribution | None = None,
    seed: int = 0,
    block: int = 50,
    progress: bool = True,
) -> FloorTargets:
    """The Bayes-optimal predictions for ``data``'s ``episodes`` over ``horizon`` steps.

    Args:
        config: how the posterior is sampled.
        prior: the style distribution the predictor assumes (default: the dataset's own).
        seed: with each episode's index, seeds its particles (independent of the batching).
        block: episodes whose posteriors are sampled together.
    """
    scenario = Scenario(make_config(data.manifest["spec"]["config"]))
    prior = prior or scenario.config.driver_distribution
    rows = [data.episode(int(i)) for i in episodes]
    t_max = max(len(r["obs"]) for r in rows)
    out = FloorTargets(
        *(np.zeros((len(rows), t_max, horizon)) for _ in range(2)), np.zeros((len(rows), t_max, horizon), bool)
    )
    for start in tqdm(range(0, len(rows), block), disable=not progress, desc="Bayes floor", leave=False):
        part = slice(start, start + block)
        _floor_block(scenario, prior, rows[part], episodes[part], horizon, config, seed, out, part)
    return out


def _floor_block(scenario, prior, rows, episodes, horizon, config, seed, out: FloorTargets, part: slice) -> None:
    n = len(rows)
    lengths = np.array([len(r["obs"]) for r in rows])
    t_max = lengths.max()
    obs = np.zeros((n, t_max + horizon, 6))
    u1, u2 = np.zeros((n, t_max + horizon)), np.zeros((n, t_max + horizon))
    for e, r in enumerate(rows):
        obs[e, : lengths[e]] = r["obs"]
        obs[e, lengths[e] :] = r["obs"][-1]  # past the end: targets are masked
        u1[e, : lengths[e]], u2[e, : lengths[e]] = np.nan_to_num(r["u1"]), np.nan_to_num(r["u2"])
    posterior = DriverPosterior(DriverModel.for_hdv(scenario.config), prior, n, config)
    posterior.reset(np.ones(n, bool), [(seed, int(i)) for i in episodes])
    k_dt = scenario.config.dt * np.arange(1, horizon + 1)
    kk = np.arange(1, horizon + 1)
    for t in range(t_max - 1):
        if t:  # the HDV's action of step t-1, from the state it saw then
            prev = obs[:, t - 1]
            posterior.observe(prev[:, 3], prev[:, 4], prev[:, 0], prev[:, 1], u2[:, t - 1], t < lengths)
        live = np.flatnonzero(t < lengths - 1)
        z2, _ = _predict(scenario, posterior, obs, live, t, horizon)
        cv = obs[live, t, 3:4] + k_dt * obs[live, t, 4:5]
        rows_ = np.arange(part.start, part.start + n)[live]
        out.mean[rows_, t] = z2.mean(axis=1) - cv
        out.variance[rows_, t] = z2.var(axis=1)
        out.mask[rows_, t] = (t + kk)[None, :] < lengths[live, None]


def _predict(scenario, posterior, obs, live, t, horizon):
    """Each particle's HDV positions and speeds (m, K, H) of the episodes ``live`` from step ``t``,
    the CAV at its recorded positions and speeds."""
    cav = obs[live, t : t + horizon]  # (m, H, 6)
    drivers = posterior.drivers(live)  # each (m, K)
    return scenario.hdv_rollout(
        obs[live, t, 3][:, None], obs[live, t, 4][:, None], cav[:, None, :, 0], cav[:, None, :, 1], drivers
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
