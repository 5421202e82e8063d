"""The AIS model's forward pass in numpy, for the agents' decisions.

At one or a few episodes a decision's AIS calls cost torch's per-call overhead (module dispatch,
tensor wrapping) many times over their arithmetic: three calls took most of a 1.3 ms decision.
The same layers as numpy matrix products in float32 take a few microseconds each. The torch
model (:class:`~agents.ais_model.AISModel`) stays the one that is trained and saved, and the
reference these products are tested against (``tests/test_ais_inference.py``): they agree to
float32 rounding, not bit for bit (the two libraries sum in different orders).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.ais_model import AISModel


class AISInference:
    """``encode`` and ``positions`` of an :class:`~agents.ais_model.AISModel`, on numpy arrays.

    Args:
        model: a trained model; its weights are copied (later training does not reach them).
    """

    def __init__(self, model: AISModel):
        self.config = model.config
        weights = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in model.state_dict().items()}
        self._embed = _layers(model.embed, "embed", weights)
        self._decoder = _layers(model.decoder, "decoder", weights)
        w_ih, w_hh = weights["gru.weight_ih_l0"], weights["gru.weight_hh_l0"]  # rows: reset, update, new
        self._w_ih, self._w_hh = w_ih.T.copy(), w_hh.T.copy()
        self._b_ih, self._b_hh = weights["gru.bias_ih_l0"], weights["gru.bias_hh_l0"]
        self._d = self.config.state_dim
        self._obs_mean, self._obs_std = weights["obs_mean"], weights["obs_std"]
        self._action_scale = weights["action_scale"]
        h = self.config.horizon
        self._target_std = weights["target_std"][:h]
        self._k_dt = (self.config.dt * np.arange(1, h + 1)).astype(np.float32)

    def initial_state(self, n: int) -> np.ndarray:
        """``s_{-1}`` for ``n`` episodes: zeros (n, state_dim), float32."""
        return np.zeros((n, self.config.state_dim), np.float32)

    def encode(self, state: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``s_t = psi(s_{t-1}, y_t)``: (n, state_dim) from (n, state_dim) and (n, obs_dim)."""
        x = _forward(self._embed, (np.asarray(y, np.float32) - self._obs_mean) / self._obs_std, last_relu=True)
        gi, gh = x @ self._w_ih + self._b_ih, state @ self._w_hh + self._b_hh
        d = self._d
        reset = _sigmoid(gi[:, :d] + gh[:, :d])
        update = _sigmoid(gi[:, d : 2 * d] + gh[:, d : 2 * d])
        new = np.tanh(gi[:, 2 * d :] + reset * gh[:, 2 * d :])
        return (1.0 - update) * new + update * state

    def positions(self, state: np.ndarray, y: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Predicted HDV positions (n, H) in metres at steps t+1..t+H, float32, for ``action``
        (n, action_dim), m/s^2."""
        y = np.asarray(y, np.float32)
        inputs = np.concatenate([state, np.asarray(action, np.float32) / self._action_scale], axis=-1)
        decoded = _forward(self._decoder, inputs, last_relu=False)[:, : self.config.horizon]
        return y[:, 3:4] + self._k_dt * y[:, 4:5] + decoded * self._target_std


def _layers(sequential: Any, prefix: str, weights: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (W^T, b) of each linear layer of an ``nn.Sequential`` of linear layers and ReLUs."""
    return [
        (weights[f"{prefix}.{i}.weight"].T.copy(), weights[f"{prefix}.{i}.bias"])
        for i, layer in enumerate(sequential)
        if hasattr(layer, "weight")
    ]


def _forward(layers: list, x: np.ndarray, last_relu: bool) -> np.ndarray:
    for k, (w, b) in enumerate(layers):
        x = x @ w + b
        if last_relu or k < len(layers) - 1:
            x = np.maximum(x, 0.0)
    return x


def _sigmoid(x: np.ndarray) -> np.ndarray:
    # the logistic function through tanh, which cannot overflow as exp(-x) does for x << 0
    return 0.5 + 0.5 * np.tanh(0.5 * x)
