"""Trained stable-baselines3 policies as merge-ramp agents, loaded without unpickling anything.

A policy directory (what ``merge-ramp train-sb3`` writes, and what ``agents/models/ppo`` and
``agents/models/sac`` are) holds::

    policy.safetensors   the SB3 policy's tensors
    policy.json          format and version, the algorithm, the network sizes, the observation
                         normalisation, and the SHA-256 of policy.safetensors

Neither file can run code when read.  SB3's own ``model.zip`` (and ``vecnormalize.pkl``) are
pickles: loading one can run anything its author put in it, so :func:`load_sb3_agent` reads
them only when told ``trust_pickle=True``.
"""

from __future__ import annotations

import hashlib
import json
import pickle
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.base import Agent
from merge_env.config import MergeRampConfig
from merge_env.files import MiB, read_regular_file

FORMAT = "merge-ramp-sb3"
VERSION = 1
WEIGHTS = "policy.safetensors"
METADATA = "policy.json"
ALGOS = ("ppo", "sac")
OBS_DIM = 6
"""MergeRamp-v0's observation size; a policy trained in MergeRampTraffic-v0 takes its ``(1 + K) * 6``."""
MAX_OBS_DIM = 6 * 1024
# Bounds on what a policy file may declare, far above the shipped policies (two layers of 64 and
# 256, 40 and 600 kB), so that a damaged or hostile file is refused before anything is built.
MAX_METADATA_BYTES = MiB
MAX_WEIGHTS_BYTES = 256 * MiB
MAX_LAYERS = 8
MAX_WIDTH = 4096


class PolicyFileError(ValueError):
    """A policy directory is missing, corrupt, altered, or holds a pickle not trusted explicitly."""


class SB3Agent(Agent):
    """An SB3 policy behind merge-ramp's agent protocol.

    Observations are normalised as ``VecNormalize`` did in training, and the policy's actions are
    mapped from its action space (``[-1, 1]`` for ``train-sb3``'s policies) onto the CAV's
    acceleration bounds, m/s^2.

    Args:
        policy: an SB3 ``BasePolicy`` (``predict(obs, deterministic=True)``).
        obs_mean, obs_var: the observation normalisation's running mean and variance (one per
            observation entry).
        clip_obs: normalised observations are clipped to ``[-clip_obs, clip_obs]``.
        epsilon: added to the variance.
        config: the scenario.
    """

    def __init__(self, policy, obs_mean, obs_var, clip_obs: float, epsilon: float, config: MergeRampConfig):
        super().__init__(config)
        self.policy = policy
        self.obs_mean = np.asarray(obs_mean, np.float64)
        self.obs_dim = len(self.obs_mean)
        self.obs_scale = np.sqrt(np.asarray(obs_var, np.float64) + epsilon)
        self.clip_obs = float(clip_obs)
        space = policy.action_space
        self._policy_low, self._policy_span = float(space.low[0]), float(space.high[0] - space.low[0])

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        # float32 first, as SB3's VecNormalize receives the env's observations.
        obs = observations.astype(np.float32)
        normalised = np.clip((obs - self.obs_mean) / self.obs_scale, -self.clip_obs, self.clip_obs).astype(np.float32)
        scaled, _ = self.policy.predict(normalised, deterministic=True)
        lo, hi = self.config.cav_accel
        unit = (np.asarray(scaled, float).reshape(-1) - self._policy_low) / self._policy_span
        return lo + unit * (hi - lo)


def policy_metadata(
    algo: str,
    net_arch: list[int],
    obs_space,
    obs_rms,
    clip_obs: float,
    epsilon: float,
    weights_sha256: str,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The contents of ``policy.json`` for a trained policy (see :func:`load_policy_dir`)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "algo": algo,
        "net_arch": list(net_arch),
        "observation_low": np.asarray(obs_space.low, float).tolist(),
        "observation_high": np.asarray(obs_space.high, float).tolist(),
        "obs_mean": np.asarray(obs_rms.mean, float).tolist(),
        "obs_var": np.asarray(obs_rms.var, float).tolist(),
        "clip_obs": float(clip_obs),
        "epsilon": float(epsilon),
        "weights_sha256": weights_sha256,
        **(extra or {}),
    }


def load_sb3_agent(
    path: str | Path, config: MergeRampConfig, trust_pickle: bool = False, obs_dim: int = OBS_DIM
) -> SB3Agent:
    """The agent in ``path``: a policy directory, or with ``trust_pickle`` an SB3 ``model.zip``.

    Args:
        path: a directory with ``policy.json`` and ``policy.safetensors``; or (``trust_pickle``)
            an SB3 ``.zip``, or a directory with ``model.zip`` and optionally ``vecnormalize.pkl``.
        config: the scenario.
        trust_pickle: allow SB3's pickle-based files, which can run arbitrary code when loaded:
            only for files from a source you trust.
        obs_dim: the size of the observations it will be given (MergeRamp-v0's 6, or
            MergeRampTraffic-v0's); a policy directory for another size is refused.

    Raises:
        PolicyFileError: naming the file, for anything that is not a valid policy, or a pickle
            without ``trust_pickle``.
    """
    path = Path(path)
    if str(path) in ("", "."):
        raise PolicyFileError("path= must name a policy directory, got an empty path")
    if (path / METADATA).is_file():
        return load_policy_dir(path, config, obs_dim)
    archive = path if path.suffix == ".zip" else path / "model.zip"
    if not archive.is_file():
        raise PolicyFileError(f"{path}: not a policy directory (no {METADATA}) nor an SB3 model.zip")
    if not trust_pickle:
        raise PolicyFileError(
            f"{archive}: an SB3 archive is a pickle and loading it can run arbitrary code; "
            "pass trust_pickle=True only if you trust its source (or retrain with merge-ramp train-sb3)"
        )
    return _load_pickled(archive, config)


def load_policy_dir(directory: Path, config: MergeRampConfig, obs_dim: int = OBS_DIM) -> SB3Agent:
    """The agent of a policy directory for observations of ``obs_dim`` numbers, checked against
    its recorded checksum."""
    from safetensors import SafetensorError
    from safetensors.torch import load as load_tensors

    meta = _read_metadata(directory / METADATA)
    size = len(meta["obs_mean"])
    if size != obs_dim:
        trained = meta.get("env", "MergeRamp-v0")
        raise PolicyFileError(f"{directory}: a policy of {size} observations (trained in {trained}), given {obs_dim}")
    weights = directory / WEIGHTS
    try:
        data = read_regular_file(weights, MAX_WEIGHTS_BYTES, PolicyFileError)
    except OSError as err:
        raise PolicyFileError(f"{weights}: cannot read the policy's weights ({err.strerror})") from None
    if hashlib.sha256(data).hexdigest() != meta["weights_sha256"]:
        raise PolicyFileError(f"{weights}: checksum mismatch (the file is truncated or was altered)")
    try:
        state = load_tensors(data)
        policy = _build_policy(meta)
        policy.load_state_dict(state)
    except (SafetensorError, RuntimeError, KeyError, ValueError, TypeError) as err:
        raise PolicyFileError(
            f"{weights}: does not fit a {meta['algo']} policy of {meta['net_arch']} ({err})"
        ) from None
    policy.set_training_mode(False)
    return SB3Agent(policy, meta["obs_mean"], meta["obs_var"], meta["clip_obs"], meta["epsilon"], config)


def _read_metadata(file: Path) -> dict[str, Any]:
    try:
        meta = json.loads(read_regular_file(file, MAX_METADATA_BYTES, PolicyFileError))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as err:
        raise PolicyFileError(f"{file}: unreadable policy metadata ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise PolicyFileError(f"{file}: not a merge-ramp policy file")
    if meta.get("version") != VERSION:
        raise PolicyFileError(f"{file}: policy format version {meta.get('version')!r}; this code reads {VERSION}")
    required = (
        "algo",
        "net_arch",
        "observation_low",
        "observation_high",
        "obs_mean",
        "obs_var",
        "clip_obs",
        "epsilon",
        "weights_sha256",
    )
    missing = [k for k in required if k not in meta]
    if missing or meta["algo"] not in ALGOS:
        raise PolicyFileError(f"{file}: incomplete policy metadata (missing {missing}, algo {meta.get('algo')!r})")
    problem = _metadata_problem(meta)
    if problem:
        raise PolicyFileError(f"{file}: {problem}")
    return meta


def _metadata_problem(meta: dict[str, Any]) -> str | None:
    """What is wrong with the values of a policy's metadata, or ``None``."""
    arch = meta["net_arch"]
    widths_ok = isinstance(arch, list) and all(_is_int(w) and 1 <= w <= MAX_WIDTH for w in arch)
    if not widths_ok or not 1 <= len(arch) <= MAX_LAYERS:
        return f"net_arch must list 1 to {MAX_LAYERS} layer widths in [1, {MAX_WIDTH}], got {arch!r}"
    lists = ("observation_low", "observation_high", "obs_mean", "obs_var")
    lengths = [len(meta[key]) if isinstance(meta[key], list) else None for key in lists]
    if len(set(lengths)) != 1 or lengths[0] is None or not 1 <= lengths[0] <= MAX_OBS_DIM:
        return f"{', '.join(lists)} must be lists of one length, 1 to {MAX_OBS_DIM}, got lengths {lengths}"
    for key in lists:
        if not all(map(_is_finite, meta[key])):
            return f"{key} must be finite numbers, got {meta[key]!r}"
    if not isinstance(meta.get("env", ""), str):
        return f"env must be the name of the env the policy was trained in, got {meta['env']!r}"
    if min(meta["obs_var"]) < 0 or any(lo > hi for lo, hi in zip(meta["observation_low"], meta["observation_high"])):
        return "obs_var must be >= 0 and observation_low <= observation_high"
    clip, eps = meta["clip_obs"], meta["epsilon"]
    if not (_is_number(clip) and clip > 0) or not (_is_finite(eps) and eps > 0):
        return f"clip_obs and epsilon must be numbers > 0 (epsilon finite), got {clip!r} and {eps!r}"
    return None


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and not np.isnan(value)


def _is_finite(value: Any) -> bool:
    return _is_number(value) and bool(np.isfinite(value))


def _build_policy(meta: dict[str, Any]):
    """An untrained SB3 policy of the recorded algorithm and sizes, on the CPU."""
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy

    obs_space = gym.spaces.Box(
        np.array(meta["observation_low"], np.float32), np.array(meta["observation_high"], np.float32)
    )
    unit = np.ones(1, np.float32)
    action_space = gym.spaces.Box(-unit, unit)
    cls = ActorCriticPolicy if meta["algo"] == "ppo" else SACPolicy
    return cls(obs_space, action_space, lambda _: 0.0, net_arch=list(meta["net_arch"]))


def _load_pickled(archive: Path, config: MergeRampConfig) -> SB3Agent:
    """An SB3 archive and its ``vecnormalize.pkl`` (if beside it), through SB3's own loaders."""
    from stable_baselines3 import PPO, SAC

    errors = []
    for cls in (PPO, SAC):
        try:
            model = cls.load(archive, device="cpu")
            break
        except Exception as err:  # SB3 raises many kinds for an archive of the other algorithm
            errors.append(f"{cls.__name__}: {type(err).__name__}")
    else:
        raise PolicyFileError(f"{archive}: not a PPO or SAC archive ({'; '.join(errors)})")
    stats = archive.with_name("vecnormalize.pkl")
    if stats.is_file():
        with stats.open("rb") as f:
            norm = pickle.load(f)  # trusted explicitly by the caller
        rms, clip, eps = norm.obs_rms, norm.clip_obs, norm.epsilon
        mean, var = rms.mean, rms.var
    else:
        mean, var, clip, eps = np.zeros(6), np.ones(6) - 1e-8, np.inf, 1e-8
    return SB3Agent(model.policy, mean, var, clip, eps, config)
