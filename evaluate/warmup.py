"""Compile a benchmark's numba kernels once, split over its workers, before its chunks run.

Each kernel is compiled on a process's first call and cached on disk (``cache=True``), so only a
first run (or one after a kernel's source changed) compiles, for tens of seconds (the figures:
docs/performance.md). A pool whose workers all start with MPC chunks would compile the solver
in each of them at once. Instead one worker compiles the solver while another compiles the
posterior, the env's step and the AIS forward pass, which take about as long, and every later
call loads them from the cache (a fraction of a second each).
"""

from __future__ import annotations

import time

import numpy as np

KERNEL_GROUPS = ("solver", "posterior, env and AIS")
"""Two groups of about equal compile time, one a worker."""


def warm(group: str) -> float:
    """Compile (or load from the disk cache) the kernels of ``group``; the seconds it took."""
    start = time.perf_counter()
    if group == KERNEL_GROUPS[0]:
        _solver()
    elif group == KERNEL_GROUPS[1]:
        posterior()
        _env_and_ais()
    else:
        raise ValueError(f"unknown kernel group {group!r}; choose one of {list(KERNEL_GROUPS)}")
    return time.perf_counter() - start


def _solver() -> None:
    from agents.mpc_problem import MPCConfig, random_instances
    from agents.solvers import default_guesses, make_solver

    cfg = MPCConfig.from_env()
    make_solver("batched", cfg).solve(random_instances(1, cfg)[0], default_guesses(cfg))


def posterior() -> None:
    """Drive a shield-sized posterior through three informative steps (tempering, resampling,
    moves): what compiles, or loads, its kernels."""
    from agents.bayes import DriverPosterior, PosteriorConfig
    from merge_env.config import default_config
    from merge_env.driver import DriverModel

    c = default_config()
    posterior = DriverPosterior(
        DriverModel.for_hdv(c), c.driver_distribution, 1, PosteriorConfig(particles=16, moves=1)
    )
    posterior.reset(np.ones(1, bool), [0])
    for s, u in ((0.0, -1.0), (2.0, 0.3), (4.0, 0.2)):  # informative steps: tempering, resampling, moves
        posterior.observe(*(np.array([x]) for x in (-40.0 + s, 10.0, -45.0 + s, 10.0, u)), np.ones(1, bool))


def _env_and_ais() -> None:
    from agents.ais_inference import AISInference
    from agents.shipped import load_ais
    from merge_env.vector_env import MergeRampVectorEnv

    env = MergeRampVectorEnv(1)
    obs, _ = env.reset(seed=0)
    env.step(np.zeros(1))
    inference = AISInference(load_ais("safe"))
    state = inference.encode(inference.initial_state(1), obs)
    inference.trajectory(state, obs, np.zeros((1, inference.config.action_dim), np.float32))
