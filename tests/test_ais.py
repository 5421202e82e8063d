"""The AIS world model: causality, loss, training, checkpoints, the wrapper, shipped models."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents import load_agent
from agents.ais_model import AISModel, CheckpointError, load_checkpoint, make_config
from agents.ais_wrapper import AISWorldModelWrapper
from agents.shipped import AIS_MODELS, load_ais
from train.ais_training import (
    TrainingDiverged,
    episode_batch,
    mmd_surrogate,
    rmse,
    save_checkpoint,
    split_indices,
    train,
    train_from_dataset,
)
from train.dataset import load_dataset
from train.generate import GenerationSpec, generate
from train.training_state import TrainingStateError, state_path


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("ais") / "data"
    generate(GenerationSpec("exploratory", 10, seed=3, chunk_size=10), out, progress=False)
    return out


@pytest.fixture(scope="module")
def tiny(tiny_dir):
    return load_dataset(tiny_dir)


def test_encoder_is_causal():
    torch.manual_seed(0)
    model = AISModel(make_config("paper"))
    y = torch.randn(2, 12, 6)
    changed = y.clone()
    changed[:, 7:] += 5.0
    a, b = model.encode_sequence(y), model.encode_sequence(changed)
    assert torch.equal(a[:, :7], b[:, :7]) and not torch.allclose(a[:, 7:], b[:, 7:])
    # one step at a time gives the same states as the whole sequence
    s = model.initial_state(2)
    for t in range(12):
        s = model.encode(s, y[:, t])
        torch.testing.assert_close(s, a[:, t])


def test_mmd_surrogate_is_mse_minus_a_constant():
    torch.manual_seed(1)
    target = torch.randn(50, 10)
    for _ in range(3):
        pred = torch.randn(50, 10)
        mse = ((pred - target) ** 2).mean()
        torch.testing.assert_close(mmd_surrogate(pred, target), mse - (target**2).mean())


@pytest.mark.slow
def test_tiny_model_overfits_tiny_dataset(tiny):
    from train.ais_training import fit_normalisation, predictions

    torch.manual_seed(0)
    model = AISModel(make_config("default"))
    full = episode_batch(tiny, np.arange(3), model.config)
    batch = type(full)(*(x[:, :30] for x in (full.obs, full.actions, full.targets, full.mask)))
    fit_normalisation(model, batch)
    baseline = float(((batch.targets**2 * batch.mask).sum() / batch.mask.sum()).sqrt())  # constant velocity
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    scale = model.target_std[: model.config.horizon]
    for _ in range(400):
        loss = mmd_surrogate(predictions(model, batch) / scale, batch.targets / scale, batch.mask)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    assert rmse(model, batch)["rmse"] < 0.1 * baseline


def test_training_reduces_the_loss_and_keeps_the_best_validation_model(tiny):
    model, history = train(tiny, make_config("paper"), epochs=6, progress=False)
    losses = [e["loss"] for e in history["epochs"]]
    assert losses[-1] < losses[0]
    assert history["best_val_rmse"] == pytest.approx(min(e["val_rmse"] for e in history["epochs"]))
    val = rmse(model, episode_batch(tiny, split_indices(tiny, "validation"), model.config))["rmse"]
    assert val == pytest.approx(history["best_val_rmse"], rel=1e-5)


def test_checkpoint_round_trip_and_refusals(tiny, tmp_path):
    model, _ = train(tiny, make_config("paper"), epochs=2, progress=False)
    path = save_checkpoint(model, tmp_path / "m.pt", "paper", {"note": "test"})
    loaded, meta = load_checkpoint(path)
    assert meta["preset"] == "paper" and meta["extra"] == {"note": "test"}
    for key, value in model.state_dict().items():
        assert torch.equal(value, loaded.state_dict()[key]), key
    data = path.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"cut\.pt: unreadable"):
        load_checkpoint(tmp_path / "cut.pt")
    payload = torch.load(path, weights_only=True)
    payload["config"]["state_dim"] = 7
    torch.save(payload, tmp_path / "other.pt")
    with pytest.raises(CheckpointError, match="does not match the model code"):
        load_checkpoint(tmp_path / "other.pt")
    payload["version"] = 99
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="version 99"):
        load_checkpoint(tmp_path / "future.pt")
    torch.save({"weights": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not a merge-ramp AIS checkpoint"):
        load_checkpoint(tmp_path / "foreign.pt")


def test_wrapper_state_equals_the_model_over_the_same_history():
    torch.manual_seed(2)
    model = AISModel(make_config("paper"))
    env = AISWorldModelWrapper(gym.make("MergeRamp-v0"), model, record=True)
    obs, info = env.reset(seed=0)
    history = [obs]
    for _ in range(15):
        obs, _, terminated, truncated, info = env.step(np.array([0.5], np.float32))
        history.append(obs)
        if terminated or truncated:
            break
    states = model.encode_sequence(torch.as_tensor(np.array(history))[None])
    np.testing.assert_allclose(info["ais_state"], states[0, -1].detach().numpy(), rtol=1e-5, atol=1e-6)
    z, v = env.predict(0.0)
    assert z.shape == (10,) and v.shape == (10,) and np.all(np.isfinite(z))
    with pytest.raises(ValueError, match="plan"):
        env.predict(np.zeros(3))
    env.reset(seed=1)
    assert len(env.rollouts) == 1 and len(env.rollouts[0]["obs"]) == len(history)


@pytest.mark.parametrize("name", sorted(AIS_MODELS))
def test_shipped_models_load_and_predict(name):
    model = load_ais(name)
    y = torch.tensor([[10.0, 12.0, 0.0, 5.0, 9.0, 0.0]])
    z = model.positions(model.encode(model.initial_state(1), y), y, torch.zeros(1, model.config.action_dim))
    assert z.shape == (1, model.config.horizon) and torch.all(torch.isfinite(z))


def test_impc_ais_agent_runs_an_episode():
    from train.rollouts import run_episode

    env = gym.make("MergeRamp-v0")
    agent = load_agent("impc-ais-safe", env=env)
    record = run_episode(env, agent, seed=2)
    assert agent.fallbacks == 0 and np.all((record.actions >= -3.0) & (record.actions <= 2.0))


def test_ais_agent_plans_over_its_models_horizon_and_refuses_another():
    assert load_agent("impc-ais-safe", config={}, model="safe-h20").mpc.horizon == 20
    with pytest.raises(ValueError, match="predicts 10 steps"):
        load_agent("impc-ais-safe", config={}, horizon=20)


def test_training_on_two_datasets_keeps_each_ones_splits(tmp_path):
    from evaluate.ais_eval import evaluate_ais
    from train.ais_training import train_from_dataset
    from train.dataset import DatasetError, combine_datasets

    a, b = tmp_path / "a", tmp_path / "b"
    generate(GenerationSpec("exploratory", 10, seed=3, chunk_size=10), a, progress=False)
    generate(GenerationSpec("safe", 10, seed=4, chunk_size=10), b, progress=False)
    both = combine_datasets([load_dataset(a), load_dataset(b)])
    assert len(both) == 20 and both.manifest["spec"]["strategy"] == "exploratory+safe"
    assert list(split_indices(both, "test")) == [8, 18]  # each source's episode 8
    first = both.episode(10)
    assert np.array_equal(first["obs"], load_dataset(b).episode(0)["obs"])
    summary = train_from_dataset([str(a), str(b)], "paper", str(tmp_path / "m.pt"), epochs=2, progress=False)
    assert len(summary["dataset_fingerprints"]) == 2
    scored = evaluate_ais(str(tmp_path / "m.pt"), str(b), tmp_path / "f.png", floor=False)
    assert scored["training_data"] and scored["split"] == "test" and scored["episodes"] == 1
    other = load_dataset(a)
    other.manifest = {**other.manifest, "env_config": {**other.manifest["env_config"], "dt": 0.1}}
    with pytest.raises(DatasetError, match="different step lengths"):
        combine_datasets([other, load_dataset(b)])


def _interrupt_after(monkeypatch, epochs: int) -> None:
    """Make training stop with Ctrl-C right after saving its state for the ``epochs``-th time."""
    import train.ais_training as ais_training

    real, calls = ais_training.save_state, []

    def save_then_interrupt(*args, **kwargs):
        real(*args, **kwargs)
        calls.append(1)
        if len(calls) == epochs:
            raise KeyboardInterrupt

    monkeypatch.setattr(ais_training, "save_state", save_then_interrupt)


def test_an_interrupted_training_resumes_to_the_uninterrupted_weights(tiny_dir, tmp_path, monkeypatch):
    straight = train_from_dataset(str(tiny_dir), "paper", str(tmp_path / "a.pt"), epochs=6, progress=False)
    _interrupt_after(monkeypatch, 3)
    with pytest.raises(KeyboardInterrupt):
        train_from_dataset(str(tiny_dir), "paper", str(tmp_path / "b.pt"), epochs=6, progress=False)
    state = state_path(tmp_path / "b.pt")
    assert state.is_file() and not (tmp_path / "b.pt").exists()
    monkeypatch.undo()
    resumed = train_from_dataset(str(tiny_dir), "paper", str(tmp_path / "b.pt"), epochs=6, progress=False)
    assert resumed["epochs"] == straight["epochs"] == 6 and not state.exists()
    a, _ = load_checkpoint(tmp_path / "a.pt")
    b, _ = load_checkpoint(tmp_path / "b.pt")
    for key, value in a.state_dict().items():
        assert torch.equal(value, b.state_dict()[key]), key


def test_a_training_state_of_other_options_is_not_resumed(tiny_dir, tmp_path, monkeypatch):
    _interrupt_after(monkeypatch, 1)
    with pytest.raises(KeyboardInterrupt):
        train_from_dataset(str(tiny_dir), "paper", str(tmp_path / "m.pt"), epochs=4, progress=False)
    monkeypatch.undo()
    with pytest.raises(TrainingStateError, match=r"m\.pt\.training: the unfinished run there had other options"):
        train_from_dataset(str(tiny_dir), "paper", str(tmp_path / "m.pt"), epochs=5, progress=False)


def test_a_loss_turning_non_finite_stops_and_keeps_the_last_good_state(tiny_dir, tmp_path, monkeypatch):
    import train.ais_training as ais_training

    real, calls = ais_training.mmd_surrogate, []

    def diverging(*args, **kwargs):
        calls.append(1)
        loss = real(*args, **kwargs)
        return loss * math.nan if len(calls) > 1 else loss  # the first epoch has one batch

    monkeypatch.setattr(ais_training, "mmd_surrogate", diverging)
    out = tmp_path / "m.pt"
    with pytest.raises(
        TrainingDiverged, match=r"non-finite in epoch 1; the state after epoch 0 is kept in .*m\.pt\.training"
    ):
        train_from_dataset(str(tiny_dir), "paper", str(out), epochs=4, progress=False)
    assert not out.exists() and state_path(out).is_file()


def test_a_regenerated_training_dataset_is_recognised_and_only_unseen_episodes_are_scored(tiny_dir, tmp_path):
    from evaluate.ais_eval import evaluate_ais

    model = tmp_path / "m.pt"
    train_from_dataset(str(tiny_dir), "paper", str(model), epochs=1, progress=False)
    again = tmp_path / "again"  # the same command again: other files, the same episodes
    generate(GenerationSpec("exploratory", 10, seed=3, chunk_size=5), again, progress=False)
    r = evaluate_ais(str(model), str(again), floor=False, progress=False, split="all")
    assert (r["episodes"], r["left_out"]) == (1, 9) and r["training_data"]
    assert r["left_out_why"] == "the model trained or validated on them"
    other = tmp_path / "other"  # the same seeds with another strategy are other episodes
    generate(GenerationSpec("safe", 10, seed=3, chunk_size=10), other, progress=False)
    assert evaluate_ais(str(model), str(other), floor=False, progress=False, split="all")["left_out"] == 0
    seen = tmp_path / "seen"  # only episodes the model trained on
    generate(GenerationSpec("exploratory", 8, seed=3), seen, progress=False)
    with pytest.raises(ValueError, match="the model trained or validated on all 8 episodes of the all split"):
        evaluate_ais(str(model), str(seen), floor=False, progress=False, split="all")
