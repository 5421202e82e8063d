"""The approximate-information-state (AIS) world model (docs/ais.md), and its checkpoints.

The encoder ``psi`` (fully connected layers, then a GRU cell) updates the information state
``s_t = psi(s_{t-1}, y_t)``; the decoder ``phi(s_t, u)`` predicts the HDV's positions at steps
``t+1..t+H``.  ``u`` is the CAV's current action (the paper) or, with ``condition_on_plan``, its
whole planned sequence ``u_{t:t+H-1}``.

The decoder's output is the HDV's displacement beyond constant velocity,
``z2_{t+k} - (z2_t + k dt v2_t)``, in normalised units: the network learns the part of the future
that the current observation does not already give.  :meth:`AISModel.positions` turns it into
metres.  Inputs are normalised with statistics of the training data stored in the model.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from merge_env.files import MiB, read_regular_file, stored_zip

CHECKPOINT_FORMAT = "merge-ramp-ais"
CHECKPOINT_VERSION = 2
MAX_CHECKPOINT_BYTES = 64 * MiB  # the shipped checkpoints are under 100 kB


@dataclass(frozen=True)
class AISConfig:
    """Sizes of the AIS model.

    Attributes:
        obs_dim: inputs per step (6: ``y_t``; 9 for the NGSIM variant).
        encoder: widths of the fully connected layers before the GRU.
        state_dim: size of the GRU's hidden state ``s_t``.
        decoder: widths of the decoder's hidden layers.
        horizon: H, predicted steps.
        outputs: predicted quantities per step (1: the HDV's position; 2 for NGSIM: lateral and
            longitudinal position).
        actions: actions per step given to the decoder (1: the CAV's; 3 for NGSIM: each vehicle's).
        condition_on_plan: feed the decoder the CAV's H planned actions instead of one.
        dt: step, s (for the constant-velocity reference).
    """

    obs_dim: int = 6
    encoder: tuple[int, ...] = (8, 16)
    state_dim: int = 4
    decoder: tuple[int, ...] = (2, 4)
    horizon: int = 10
    outputs: int = 1
    actions: int = 1
    condition_on_plan: bool = False
    dt: float = 0.2

    def __post_init__(self) -> None:
        check_sizes(self)

    @property
    def action_dim(self) -> int:
        """Width of the decoder's action input."""
        return self.actions * (self.horizon if self.condition_on_plan else 1)


# Bounds on the sizes a config (or a checkpoint's) may give, far above any model here (the largest
# has layers of 64), so that a damaged or hostile checkpoint cannot allocate gigabytes.
MAX_WIDTH = 4096
MAX_LAYERS = 16
MAX_HORIZON = 1000
MAX_IO = 64  # obs_dim, outputs, actions


def check_sizes(c: AISConfig) -> None:
    """Raise ``ValueError`` naming the first field of ``c`` outside its documented range."""

    def whole(name: str, value: Any, hi: int) -> None:
        if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= hi:
            raise ValueError(f"AIS config {name} must be an integer in [1, {hi}], got {value!r}")

    for name in ("obs_dim", "outputs", "actions"):
        whole(name, getattr(c, name), MAX_IO)
    whole("state_dim", c.state_dim, MAX_WIDTH)
    whole("horizon", c.horizon, MAX_HORIZON)
    for name in ("encoder", "decoder"):
        widths = getattr(c, name)
        if not isinstance(widths, tuple) or not 1 <= len(widths) <= MAX_LAYERS:
            raise ValueError(f"AIS config {name} must be a tuple of 1 to {MAX_LAYERS} layer widths, got {widths!r}")
        for width in widths:
            whole(f"{name} width", width, MAX_WIDTH)
    if not isinstance(c.condition_on_plan, bool):
        raise ValueError(f"AIS config condition_on_plan must be a bool, got {c.condition_on_plan!r}")
    dt = c.dt
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not 0.0 < dt <= 10.0:
        raise ValueError(f"AIS config dt must be a number of seconds in (0, 10], got {dt!r}")


PRESETS = {
    # the paper's: Linear(6,8)-ReLU-Linear(8,16)-ReLU-GRU(16->4); Linear(4+1,2)-ReLU-Linear(2,4)-ReLU-Linear(4,H)
    "paper": AISConfig(),
    # chosen on validation RMSE (docs/ais.md)
    "default": AISConfig(encoder=(64, 64), state_dim=32, decoder=(64, 64)),
    # twice the default's widths, for data of several driver families (docs/ais.md)
    "large": AISConfig(encoder=(128, 128), state_dim=64, decoder=(128, 128)),
    # the paper's NGSIM network (docs/specification.md, section 7): Linear(9,8)-ReLU-Linear(8,16)-ReLU-
    # GRU(16->24); Linear(24+3,32)-ReLU-Linear(32,64)-ReLU-Linear(64,2); 10 Hz, H = 1.
    "ngsim": AISConfig(
        obs_dim=9, encoder=(8, 16), state_dim=24, decoder=(32, 64), horizon=1, outputs=2, actions=3, dt=0.1
    ),
}


def make_config(preset: str = "paper", **overrides: Any) -> AISConfig:
    """The named preset with ``overrides`` (e.g. ``condition_on_plan=True``)."""
    try:
        base = PRESETS[preset]
    except KeyError:
        raise ValueError(f"unknown AIS preset {preset!r}; choose one of {sorted(PRESETS)}") from None
    return dataclasses.replace(base, **overrides)


def _mlp(sizes: list[int], last_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if last_activation or i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class AISModel(nn.Module):
    """Encoder, GRU and decoder, with the normalisation of inputs and outputs as buffers."""

    def __init__(self, config: AISConfig):
        super().__init__()
        self.config = config
        self.embed = _mlp([config.obs_dim, *config.encoder], last_activation=True)
        self.gru = nn.GRU(config.encoder[-1], config.state_dim, batch_first=True)
        self.decoder = _mlp(
            [config.state_dim + config.action_dim, *config.decoder, config.horizon * config.outputs],
            last_activation=False,
        )
        self.register_buffer("obs_mean", torch.zeros(config.obs_dim))
        self.register_buffer("obs_std", torch.ones(config.obs_dim))
        self.register_buffer("action_scale", torch.ones(1))
        self.register_buffer("target_std", torch.ones(config.horizon * config.outputs))

    def initial_state(self, n: int) -> torch.Tensor:
        """``s_{-1}`` for ``n`` episodes: zeros (n, state_dim)."""
        return torch.zeros(n, self.config.state_dim, dtype=self.obs_mean.dtype)

    def encode(self, state: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``s_t = psi(s_{t-1}, y_t)``: (n, state_dim) from (n, state_dim) and (n, obs_dim)."""
        return self.encode_sequence(y[:, None], state)[:, 0]

    def encode_sequence(self, y: torch.Tensor, state: torch.Tensor | None = None) -> torch.Tensor:
        """States ``s_0..s_{T-1}`` (n, T, state_dim) over observations (n, T, obs_dim), from
        ``state`` (n, state_dim; zeros if omitted)."""
        s = self.initial_state(len(y)) if state is None else state
        out, _ = self.gru(self.embed((y - self.obs_mean) / self.obs_std), s[None].contiguous())
        return out

    def decode(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Normalised displacements beyond constant velocity (..., H*outputs) for ``action`` (..., action_dim)."""
        return self.decoder(torch.cat([state, action / self.action_scale], dim=-1))

    def positions(self, state: torch.Tensor, y: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Predicted HDV positions (..., H) in metres at steps t+1..t+H."""
        k_dt = self.config.dt * torch.arange(1, self.config.horizon + 1, dtype=y.dtype)
        cv = y[..., 3:4] + k_dt * y[..., 4:5]
        return cv + self.decode(state, action)[..., : self.config.horizon] * self.target_std[: self.config.horizon]


# -- checkpoints ---------------------------------------------------------------------------------
class CheckpointError(ValueError):
    """A checkpoint is corrupt, not an AIS checkpoint, or does not match this code."""


def checkpoint_bytes(model: AISModel, preset: str, extra: dict[str, Any]) -> bytes:
    """The checkpoint of ``model``: its preset and config, weights and normalisation, a SHA-256 of
    its tensors, and ``extra`` (e.g. the dataset fingerprint and training figures)."""
    state = model.state_dict()
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "preset": preset,
        "config": dataclasses.asdict(model.config),
        "state_dict": state,
        "tensors_sha256": tensors_sha256(state),
        "extra": extra,
    }
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    return buffer.getvalue()


def tensors_sha256(state: dict[str, torch.Tensor]) -> str:
    """SHA-256 over every tensor's name, dtype, shape and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(state):
        tensor = state[name].detach().cpu().contiguous()
        digest.update(f"{name}:{tensor.dtype}:{tuple(tensor.shape)};".encode())
        digest.update(tensor.numpy().tobytes())
    return digest.hexdigest()


def load_checkpoint(path: str | Path) -> tuple[AISModel, dict[str, Any]]:
    """The model of a checkpoint and the checkpoint's metadata (``preset``, ``config``, ``extra``).

    Raises:
        CheckpointError: naming the file, if it is unreadable, not an AIS checkpoint, of another
            version, or its weights do not fit the model its config describes.
    """
    try:
        data = read_regular_file(path, MAX_CHECKPOINT_BYTES, CheckpointError)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    stored_zip(data, path, MAX_CHECKPOINT_BYTES, CheckpointError)  # before torch inflates anything
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds for a damaged file
        # Only the error's kind: torch's message advises weights_only=False, which would run code.
        raise CheckpointError(f"{path}: unreadable or not a checkpoint ({type(err).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a merge-ramp AIS checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint version {payload.get('version')!r}; this code reads {CHECKPOINT_VERSION}"
        )
    state = payload.get("state_dict")
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(f"{path}: its state_dict is not a mapping of names to tensors")
    if payload.get("tensors_sha256") != tensors_sha256(state):
        raise CheckpointError(f"{path}: checksum mismatch (a weight was altered or the file is damaged)")
    bad = [name for name, t in state.items() if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if bad:
        raise CheckpointError(f"{path}: weights {bad} hold NaN or infinite values")
    try:
        cfg = dict(payload["config"])
        for name in ("encoder", "decoder"):
            cfg[name] = tuple(cfg[name])
        model = AISModel(AISConfig(**cfg))
        model.load_state_dict(state)
    except (TypeError, KeyError, RuntimeError, ValueError) as err:
        raise CheckpointError(f"{path}: checkpoint does not match the model code ({err})") from None
    model.eval()
    return model, {k: payload[k] for k in ("preset", "config", "extra")}
