"""The information floor of HDV prediction: what no model can know at an episode's first step.

At ``t = 0`` the observation ``y_0`` holds the two vehicles' positions and speeds and zero previous
actions, so nothing of the human driver's weights has been seen yet.  The best any predictor can
do there is the mean of the HDV's future over the drivers it may be, and its mean squared error is
the spread (variance) of that future.  :func:`first_step_floor` measures the spread by Monte Carlo:
from each episode's initial state it runs ``samples`` drivers drawn from the dataset's driver
distribution, the CAV following the dataset's own strategy (for ``exploratory``, with the
episode's true CAV weights, which only lowers the spread), for the horizon's ``H`` steps.

Counting that spread at ``t = 0`` and a perfect prediction everywhere else gives a lower bound on
the RMSE over all of a split's targets (:func:`evaluate.ais_eval.evaluate_ais` with ``floor``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from tqdm import tqdm

from agents import load_agent
from merge_env.config import make_config
from merge_env.vector_env import MergeRampVectorEnv
from train.dataset import Dataset


def first_step_floor(
    data: Dataset,
    episodes: np.ndarray,
    horizon: int,
    samples: int = 32,
    seed: int = 0,
    batch: int = 64,
    progress: bool = True,
) -> dict[str, Any]:
    """The spread of the HDV's positions at steps ``1..horizon`` from the initial states of ``episodes``.

    Args:
        data: a generated dataset (its manifest gives the scenario, strategy and CAV parameters).
        episodes: episode numbers into ``data``.
        horizon: H, predicted steps.
        samples: drivers drawn per episode (at least 2).
        seed: the draws' seed.
        batch: episodes simulated together (``batch * samples`` sub-envs).

    Returns:
        ``sum_squared`` (m^2): the summed variance over episodes and steps, counted where the
        episode's own future exists (as the training targets are); ``mse_per_step`` (H,) its mean
        per horizon step; ``samples`` and ``episodes``.
    """
    if samples < 2:
        raise ValueError(f"samples must be >= 2 to measure a spread, got {samples}")
    parts = [
        _spread(data, episodes[i : i + batch], horizon, samples, seed)
        for i in tqdm(range(0, len(episodes), batch), disable=not progress, desc="floor", leave=False)
    ]
    spread = np.concatenate([p[0] for p in parts]) * np.concatenate([p[1] for p in parts])
    count = np.concatenate([p[1] for p in parts]).sum(0)
    return {
        "sum_squared": float(spread.sum()),
        "mse_per_step": (spread.sum(0) / np.maximum(count, 1)).tolist(),
        "samples": samples,
        "episodes": len(episodes),
    }


def _spread(data: Dataset, episodes: np.ndarray, horizon: int, samples: int, seed: int):
    """Per episode and step, the variance of ``z2`` over ``samples`` drivers (E, H), and where the
    episode's own future exists (E, H)."""
    spec = data.manifest["spec"]
    rows = [data.episode(int(i)) for i in episodes]
    e, n = len(rows), len(rows) * samples
    state = np.repeat([r["obs"][0, [0, 1, 3, 4]].astype(np.float64) for r in rows], samples, axis=0)
    env = MergeRampVectorEnv(n, make_config(spec["config"]), autoreset_mode=AutoresetMode.DISABLED)
    agent = _cav(env, spec, rows, samples)
    # Each episode's draws depend on the seed and its own number only, not on the batching.
    seeds = [int(x) for i in episodes for x in np.random.SeedSequence([seed, int(i)]).generate_state(samples)]
    obs, _ = env.reset(seed=seeds, options={"state": state})
    z2, alive = np.full((horizon, n), np.nan), np.ones(n, bool)
    start = np.ones(n, bool)
    for k in range(horizon):
        actions, _ = agent.predict(obs, episode_start=start)
        start = np.zeros(n, bool)
        obs, _, terminated, truncated, _ = env.step(actions)
        z2[k] = np.where(alive, obs[:, 3], np.nan)
        done = terminated | truncated
        if done.any():  # a collision within the horizon: that draw's future ends
            alive &= ~done
            obs, _ = env.reset(options={"reset_mask": done, "state": state})
            start = done.copy()
    z2 = z2.reshape(horizon, e, samples)
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.nanvar(z2, axis=2, ddof=1).T
    lengths = np.array([len(r["obs"]) for r in rows])
    valid = (np.arange(1, horizon + 1)[None] < lengths[:, None]) & np.isfinite(spread)
    return np.nan_to_num(spread), valid


def _cav(env, spec: dict, rows: list[dict], samples: int):
    """The dataset's CAV strategy, driving every sub-env of ``env``."""
    if spec["strategy"] == "safe":
        return load_agent("mpc-irl", env=env, rho=spec["rho"])
    agent = load_agent("irl-driver", env=env)
    agent.set_drivers(np.repeat([r["cav_params"] for r in rows], samples, axis=0).T)
    return agent
