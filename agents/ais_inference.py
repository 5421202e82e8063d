"""The AIS model's forward pass compiled with numba, for the agents' decisions.

At one or a few episodes torch's per-call overhead (module dispatch, tensor wrapping) costs many
times the arithmetic of these small layers, and a decision calls the model several times. Here
the encoder with its GRU cell is one compiled call, the decoder another. The products are
loops rather than BLAS: a multi-threaded BLAS splits a product differently for each thread
count, which changes its last bits (numpy's OpenBLAS does at 100 rows and more), and an
episode must not depend on the machine or on the number of workers. The innermost loop runs
over a layer's outputs, which the compiler vectorises without changing any sum's order.

The torch model (:class:`~agents.ais_model.AISModel`) stays the one that is trained and saved,
and the reference this pass is tested against (``tests/test_ais_inference.py``): they agree to
float32 rounding, not bit for bit (the two sum in different orders).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from agents.ais_model import AISModel

_JIT = dict(cache=True, error_model="numpy")


class AISInference:
    """``encode`` and ``positions`` of an :class:`~agents.ais_model.AISModel`, on numpy arrays
    (float32 in and out).

    Args:
        model: a trained model; its weights are copied (later training does not reach them).
    """

    def __init__(self, model: AISModel):
        self.config = model.config
        weights = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.state_dict().items()}
        self._embed = _layers(model.embed, "embed", weights)
        self._decoder = _layers(model.decoder, "decoder", weights)
        w_ih, w_hh = (np.ascontiguousarray(weights[f"gru.weight_{x}_l0"].T) for x in ("ih", "hh"))
        self._gru = (w_ih, weights["gru.bias_ih_l0"], w_hh, weights["gru.bias_hh_l0"])  # columns: reset, update, new
        self._obs_mean, self._obs_std = weights["obs_mean"], weights["obs_std"]
        self._action_scale = np.float32(weights["action_scale"][0])
        h = self.config.horizon
        self._target_std = np.ascontiguousarray(weights["target_std"][:h])
        self._k_dt = (self.config.dt * np.arange(1, h + 1)).astype(np.float32)

    def initial_state(self, n: int) -> np.ndarray:
        """``s_{-1}`` for ``n`` episodes: zeros (n, state_dim), float32."""
        return np.zeros((n, self.config.state_dim), np.float32)

    def encode(self, state: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``s_t = psi(s_{t-1}, y_t)``: (n, state_dim) from (n, state_dim) and (n, obs_dim)."""
        x = (_f32(y) - self._obs_mean) / self._obs_std
        return _encode(x, _f32(state), *self._embed, *self._gru)

    def positions(self, state: np.ndarray, y: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Predicted HDV positions (n, H) in metres at steps t+1..t+H, float32, for ``action``
        (n, action_dim), m/s^2."""
        scaling = (self._action_scale, *self._decoder, self._k_dt, self._target_std)
        return _positions(_f32(state), _f32(y), _f32(action), *scaling)

    def trajectory(self, state: np.ndarray, y: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`positions` at float64 and the HDV's speeds (n, H), m/s, read off them: central
        differences (the last one-sided, the first from ``y``'s position), at least 0."""
        return _with_speeds(self.positions(state, y, action), np.ascontiguousarray(y, np.float64), self.config.dt)


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, np.float32)


def _layers(sequential, prefix: str, weights: dict) -> tuple[tuple, tuple]:
    """The ``(W^T, ...)`` and ``(b, ...)`` of an ``nn.Sequential`` of linear layers and ReLUs."""
    indices = [i for i, layer in enumerate(sequential) if hasattr(layer, "weight")]
    ws = tuple(np.ascontiguousarray(weights[f"{prefix}.{i}.weight"].T) for i in indices)
    return ws, tuple(weights[f"{prefix}.{i}.bias"] for i in indices)


@njit(**_JIT)
def _dense(x, w, b, relu):
    """``x @ w + b`` (n, out), then a ReLU if ``relu``, each sum over the inputs in order."""
    n, m = x.shape[0], w.shape[1]
    out = np.empty((n, m), np.float32)
    for r in range(n):
        row = out[r]
        row[:] = 0.0
        for k in range(w.shape[0]):
            xk = x[r, k]
            for j in range(m):
                row[j] += xk * w[k, j]
        for j in range(m):
            value = row[j] + b[j]
            row[j] = max(value, np.float32(0.0)) if relu else value
    return out


@njit(**_JIT)
def _mlp(x, ws, bs, last_relu):
    for i in range(len(ws)):
        x = _dense(x, ws[i], bs[i], last_relu or i < len(ws) - 1)
    return x


@njit(**_JIT)
def _sigmoid(x):
    # the logistic function through tanh, which cannot overflow as exp(-x) does for x << 0
    return np.float32(0.5) + np.float32(0.5) * np.float32(math.tanh(np.float32(0.5) * x))


@njit(**_JIT)
def _encode(x, state, ws, bs, w_ih, b_ih, w_hh, b_hh):
    """The embedding layers (ReLU after each), then PyTorch's GRU cell on ``state``."""
    gi = _dense(_mlp(x, ws, bs, True), w_ih, b_ih, False)
    gh = _dense(state, w_hh, b_hh, False)
    d = state.shape[1]
    out = np.empty_like(state)
    for r in range(state.shape[0]):
        for j in range(d):
            reset = _sigmoid(gi[r, j] + gh[r, j])
            update = _sigmoid(gi[r, d + j] + gh[r, d + j])
            new = np.float32(math.tanh(gi[r, 2 * d + j] + reset * gh[r, 2 * d + j]))
            out[r, j] = (np.float32(1.0) - update) * new + update * state[r, j]
    return out


@njit(**_JIT)
def _positions(state, y, action, action_scale, ws, bs, k_dt, target_std):
    """The decoder on ``(state, action / action_scale)``, its outputs scaled by ``target_std``
    (H,) as offsets from constant velocity over ``k_dt`` (H,), s, from ``y``'s HDV."""
    d, h = state.shape[1], k_dt.shape[0]
    inputs = np.empty((state.shape[0], d + action.shape[1]), np.float32)
    inputs[:, :d] = state
    inputs[:, d:] = action / action_scale
    decoded = _mlp(inputs, ws, bs, False)
    out = np.empty((state.shape[0], h), np.float32)
    for r in range(out.shape[0]):
        for k in range(h):
            out[r, k] = y[r, 3] + k_dt[k] * y[r, 4] + decoded[r, k] * target_std[k]
    return out


@njit(**_JIT)
def _with_speeds(z32, y, dt):
    """``(z, v)`` of :meth:`AISInference.trajectory` (np.gradient's central differences, without
    its per-call cost)."""
    n, h = z32.shape
    z, v = z32.astype(np.float64), np.empty((n, h))
    for r in range(n):
        for k in range(h):
            before = y[r, 3] if k == 0 else z[r, k - 1]
            diff = (z[r, k + 1] - before) / (2.0 * dt) if k < h - 1 else (z[r, k] - before) / dt
            v[r, k] = 0.0 if diff < 0.0 else diff  # NaN kept, as np.maximum keeps it
    return z, v
