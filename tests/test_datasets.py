"""Dataset generation: determinism across workers, resumption, and the loader's checks."""

import json
from pathlib import Path

import numpy as np
import pytest

from train.dataset import DatasetError, load_dataset
from train.generate import GenerationInterrupted, GenerationSpec, generate


def _bytes(path: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(path.iterdir())}


@pytest.fixture(scope="module")
def exploratory(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "exploratory"
    generate(GenerationSpec("exploratory", 12, seed=5, chunk_size=4), out, progress=False)
    return out


def test_same_bytes_whatever_the_workers_and_after_an_interruption(exploratory, tmp_path):
    spec = GenerationSpec("exploratory", 12, seed=5, chunk_size=4)
    generate(spec, tmp_path / "parallel", workers=2, progress=False)
    assert _bytes(tmp_path / "parallel") == _bytes(exploratory)
    with pytest.raises(GenerationInterrupted):
        generate(spec, tmp_path / "resumed", progress=False, stop_after=1)
    assert len(json.loads((tmp_path / "resumed" / "manifest.json").read_text())["chunks"]) == 1
    with pytest.raises(DatasetError, match="unfinished"):
        load_dataset(tmp_path / "resumed")
    summary = generate(spec, tmp_path / "resumed", progress=False)
    assert summary["episodes"] == 12
    assert _bytes(tmp_path / "resumed") == _bytes(exploratory)


@pytest.mark.slow
def test_safe_strategy_is_deterministic_across_workers(tmp_path):
    spec = GenerationSpec("safe", 4, seed=11, chunk_size=2)
    generate(spec, tmp_path / "a", progress=False)
    generate(spec, tmp_path / "b", workers=2, progress=False)
    assert _bytes(tmp_path / "a") == _bytes(tmp_path / "b")
    data = load_dataset(tmp_path / "a")
    assert np.all(data.episodes["cav_params"][:, 0] == 1.0)


def test_dataset_contents(exploratory):
    data = load_dataset(exploratory)
    assert len(data) == 12
    ep = data.episode(3)
    assert ep["seed"] == 5 + 3 and np.all(ep["t"] == np.arange(len(ep["t"])))
    assert np.isnan(ep["u1"][-1]) and np.all(np.isfinite(ep["u1"][:-1]))
    # the recorded action is what the next observation reports as the previous action
    np.testing.assert_allclose(ep["u1"][:-1], ep["obs"][1:, 2], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(ep["u2"][:-1], ep["obs"][1:, 5], rtol=1e-6, atol=1e-6)
    assert data.episodes["driver"].shape == (12, 4) and data.episodes["cav_params"].shape == (12, 4)
    assert set(data.as_torch()) == {"obs", "u1", "u2", "plan", "episode", "t"}
    # the exploratory CAV plans one step: its action, held over the horizon
    np.testing.assert_array_equal(ep["plan"][:-1], np.repeat(ep["u1"][:-1, None], 10, axis=1))


def test_the_safe_strategys_plans_are_recorded_and_begin_with_the_applied_action(tmp_path):
    out = tmp_path / "safe"
    generate(GenerationSpec("safe", 4, seed=3, chunk_size=4), out, progress=False)
    data = load_dataset(out)
    ep = data.episode(1)
    assert ep["plan"].shape == (len(ep["obs"]), 10) and np.all(np.isnan(ep["plan"][-1]))
    np.testing.assert_allclose(ep["plan"][:-1, 0], ep["u1"][:-1], atol=1e-9)  # within the speed bounds
    assert not np.allclose(ep["plan"][:-1, 1:], ep["u1"][1:, None][: len(ep["u1"]) - 1])  # not the future


def test_altered_truncated_and_foreign_files_are_refused(exploratory, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(exploratory, bad)
    chunk = bad / "chunk-00001.npz"
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 1
    chunk.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"chunk-00001\.npz: checksum mismatch"):
        load_dataset(bad)
    chunk.write_bytes(bytes(data[: len(data) // 3]))
    with pytest.raises(DatasetError, match=r"chunk-00001\.npz"):
        load_dataset(bad)
    (bad / "manifest.json").write_text('{"format": "something-else"}')
    with pytest.raises(DatasetError, match="not a merge-ramp dataset"):
        load_dataset(bad)
    with pytest.raises(DatasetError, match=r"no manifest\.json"):
        load_dataset(tmp_path)
    with pytest.raises(DatasetError, match="different dataset"):
        generate(GenerationSpec("exploratory", 12, seed=6, chunk_size=4), exploratory, progress=False)


def test_invalid_spec_is_refused():
    with pytest.raises(ValueError, match="strategy"):
        GenerationSpec("reckless", 10)
    with pytest.raises(ValueError, match="init_v1"):
        GenerationSpec("safe", 10, config={"init_v1": (20.0, 10.0)})
