"""The AIS model's compiled forward pass against the torch model it is copied from."""

import numpy as np
import pytest
import torch

from agents.ais_inference import AISInference
from agents.ais_model import AISModel, make_config
from agents.shipped import load_ais


def _random_model(preset: str, seed: int, **overrides) -> AISModel:
    torch.manual_seed(seed)
    model = AISModel(make_config(preset, **overrides)).eval()
    with torch.no_grad():  # normalisation away from the identity, as a trained model's
        model.obs_mean.copy_(torch.tensor([50.0, 10.0, 0.0, 50.0, 10.0, 0.0]))
        model.obs_std.copy_(torch.tensor([30.0, 4.0, 1.5, 30.0, 4.0, 1.5]))
        model.action_scale.fill_(2.5)
        model.target_std.uniform_(0.5, 3.0)
    return model


def _observations(rng, steps: int, n: int) -> np.ndarray:
    lo, hi = [0, 0, -3, 0, 0, -5], [120, 20, 2, 120, 20, 3]
    return rng.uniform(lo, hi, (steps, n, 6)).astype(np.float32)


@pytest.mark.parametrize(
    "model",
    [
        _random_model("paper", 0),
        _random_model("default", 1),
        _random_model("default", 2, condition_on_plan=True),
        load_ais("safe"),
    ],
    ids=["paper", "default", "plan", "shipped-safe"],
)
def test_compiled_forward_pass_agrees_with_torch_to_float32_rounding(model):
    inference, rng = AISInference(model), np.random.default_rng(0)
    y = _observations(rng, 30, 64)
    s_torch, s_numpy = model.initial_state(64), inference.initial_state(64)
    for t in range(len(y)):
        with torch.no_grad():
            s_torch = model.encode(s_torch, torch.as_tensor(y[t]))
        s_numpy = inference.encode(s_numpy, y[t])
        np.testing.assert_allclose(s_numpy, s_torch.numpy(), rtol=0, atol=2e-5)
    action = rng.uniform(-3.0, 2.0, (64, model.config.action_dim)).astype(np.float32)
    with torch.no_grad():
        z_torch = model.positions(s_torch, torch.as_tensor(y[-1]), torch.as_tensor(action)).numpy()
    z_numpy = inference.positions(s_numpy, y[-1], action)
    assert z_numpy.dtype == np.float32 and z_numpy.shape == (64, model.config.horizon)
    np.testing.assert_allclose(z_numpy, z_torch, rtol=0, atol=1e-4)  # m; a float32 step at 100 m is 8e-6


def test_forward_pass_of_a_row_does_not_depend_on_its_batch():
    """No BLAS: an episode's predictions are the same bits alone or among 300 (a threaded BLAS
    would split the products by the thread count)."""
    inference, rng = AISInference(_random_model("default", 3, condition_on_plan=True)), np.random.default_rng(1)
    y = _observations(rng, 5, 300)
    action = rng.uniform(-3.0, 2.0, (300, 10)).astype(np.float32)
    s, alone = inference.initial_state(300), inference.initial_state(1)
    for t in range(len(y)):
        s, alone = inference.encode(s, y[t]), inference.encode(alone, y[t, 3:4])
    np.testing.assert_array_equal(alone[0], s[3])
    z = inference.positions(s, y[-1], action)
    np.testing.assert_array_equal(inference.positions(alone, y[-1, 3:4], action[3:4])[0], z[3])


def test_forward_pass_copies_the_weights():
    model = _random_model("paper", 4)
    inference = AISInference(model)
    y = _observations(np.random.default_rng(2), 1, 4)[0]
    before = inference.encode(inference.initial_state(4), y)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(1.0)
    np.testing.assert_array_equal(inference.encode(inference.initial_state(4), y), before)
