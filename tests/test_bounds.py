"""Hostile files: each is refused with one error naming the file and the field, quickly, within a
memory cap.

Every case runs in a child process under ``RLIMIT_DATA`` and a time limit, so that a regression
(a loader that inflates an archive, allocates what a header declares, or blocks on a FIFO) fails
this test with a MemoryError or a timeout instead of taking the machine.
"""

from __future__ import annotations

import io
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from agents.ais_model import AISModel, checkpoint_bytes, make_config, tensors_sha256
from agents.shipped import ais_path, sb3_policy_dir
from train.dataset import MANIFEST, chunk_bytes, chunk_name, sha256
from train.generate import GenerationSpec, generate

MEMORY_CAP = 1536 * 2**20  # bytes of data segment: the loaders need about 500 MB with torch
TIME_LIMIT = 120  # s; each case takes a few seconds, mostly the imports
ROOT = Path(__file__).resolve().parents[1]


def _capped(code: str) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter under the memory cap and the time limit."""

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_DATA, (MEMORY_CAP, MEMORY_CAP))

    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=TIME_LIMIT,
        preexec_fn=cap,
    )


def _refused(call: str, error: str, expected: str) -> None:
    """``call`` raises ``error`` whose one-line message contains ``expected``, under the cap."""
    done = _capped(
        f"""
        import sys
        {call.split(":", 1)[0]}
        try:
            {call.split(":", 1)[1].strip()}
        except {error} as err:
            print(err)
            sys.exit(2)
        """
    )
    assert done.returncode == 2, (done.returncode, done.stderr[-2000:])
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], lines


# -- policies ------------------------------------------------------------------------------------
LOAD_POLICY = (
    "from agents.sb3_policy import PolicyFileError, load_sb3_agent; from merge_env.config import default_config"
    ": load_sb3_agent({path!r}, default_config())"
)


def _policy_dir(tmp_path: Path, **meta_changes) -> Path:
    out = tmp_path / "policy"
    shutil.copytree(sb3_policy_dir("ppo"), out)
    meta = json.loads((out / "policy.json").read_text())
    meta.update(meta_changes)
    (out / "policy.json").write_text(json.dumps(meta))
    return out


def _load_policy(out: Path, expected: str) -> None:
    _refused(LOAD_POLICY.format(path=str(out)), "PolicyFileError", expected)


def test_a_policy_weights_file_linked_to_a_device_is_refused(tmp_path):
    out = _policy_dir(tmp_path)
    (out / "policy.safetensors").unlink()
    (out / "policy.safetensors").symlink_to("/dev/zero")
    _load_policy(out, "policy.safetensors: not a regular file")


def test_a_policy_weights_file_that_is_a_fifo_does_not_hang(tmp_path):
    out = _policy_dir(tmp_path)
    (out / "policy.safetensors").unlink()
    os.mkfifo(out / "policy.safetensors")
    _load_policy(out, "policy.safetensors: not a regular file")


@pytest.mark.parametrize(
    ("changes", "expected"),
    [
        ({"net_arch": [6000, 6000, 6000]}, "net_arch must list 1 to 8 layer widths in [1, 4096]"),
        ({"net_arch": []}, "net_arch must list"),
        ({"obs_var": [-1.0] * 6}, "obs_var must be >= 0"),
        ({"clip_obs": math.nan}, "clip_obs and epsilon must be numbers > 0"),
        (
            {"obs_mean": [0.0] * 5},
            "observation_low, observation_high, obs_mean, obs_var must be lists of one length, 1 to 6144, "
            "got lengths [6, 6, 5, 6]",
        ),
        ({"epsilon": True}, "clip_obs and epsilon must be numbers > 0"),
    ],
)
def test_policy_metadata_out_of_range_is_refused_on_load(tmp_path, changes, expected):
    _load_policy(_policy_dir(tmp_path, **changes), f"policy.json: {expected}")


def test_deeply_nested_policy_metadata_is_a_policy_error(tmp_path):
    out = _policy_dir(tmp_path)
    (out / "policy.json").write_text("[" * 200_000)
    _load_policy(out, "policy.json: unreadable policy metadata")


# -- AIS checkpoints -----------------------------------------------------------------------------
LOAD_CHECKPOINT = "from agents.ais_model import CheckpointError, load_checkpoint: load_checkpoint({path!r})"


def _checkpoint(tmp_path: Path, change) -> Path:
    payload = torch.load(ais_path("safe"), weights_only=True)
    change(payload)
    path = tmp_path / "hostile.pt"
    torch.save(payload, path)
    return path


def _with_nan_weight(payload: dict) -> None:
    payload["state_dict"]["gru.weight_hh_l0"][0, 0] = math.nan
    payload["tensors_sha256"] = tensors_sha256(payload["state_dict"])  # a valid checksum


def _with_state(state) -> callable:
    def change(payload: dict) -> None:
        payload["state_dict"] = state

    return change


def _with_config(**values) -> callable:
    def change(payload: dict) -> None:
        payload["config"].update(values)

    return change


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (_with_config(encoder=(20000, 20000)), "encoder width must be an integer in [1, 4096], got 20000"),
        (_with_config(encoder=()), "encoder must be a tuple of 1 to 16 layer widths"),
        (_with_config(dt=math.nan), "dt must be a number of seconds in (0, 10]"),
        (_with_config(horizon=True), "horizon must be an integer in [1, 1000]"),
        (_with_state({"a": 5}), "its state_dict is not a mapping of names to tensors"),
        (_with_nan_weight, "weights ['gru.weight_hh_l0'] hold NaN or infinite values"),
    ],
)
def test_a_checkpoint_out_of_range_is_refused_before_a_model_is_built(tmp_path, change, expected):
    path = _checkpoint(tmp_path, change)
    _refused(LOAD_CHECKPOINT.format(path=str(path)), "CheckpointError", expected)


def test_a_compressed_checkpoint_is_refused_before_it_is_inflated(tmp_path):
    path = tmp_path / "deflated.pt"
    with zipfile.ZipFile(ais_path("safe")) as src, zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            dst.writestr(info.filename, src.read(info))
        dst.writestr("deflated/data/bomb", bytes(64 * 2**20))  # 64 MB of zeros in about 64 kB
    _refused(LOAD_CHECKPOINT.format(path=str(path)), "CheckpointError", "is compressed")


# -- datasets ------------------------------------------------------------------------------------
LOAD_DATASET = "from train.dataset import DatasetError, load_dataset: load_dataset({path!r})"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bounds") / "data"
    generate(GenerationSpec("exploratory", 10, seed=5, chunk_size=10), out, progress=False)
    return out


def _copy(dataset: Path, tmp_path: Path) -> Path:
    out = tmp_path / "data"
    shutil.copytree(dataset, out)
    return out


def _rewrite_chunk(out: Path, data: bytes) -> None:
    """Replace chunk 0 by ``data`` and record its checksum, as a hostile author would."""
    (out / chunk_name(0)).write_bytes(data)
    manifest = json.loads((out / MANIFEST).read_text())
    manifest["chunks"][chunk_name(0)] = sha256(data)
    (out / MANIFEST).write_text(json.dumps(manifest))


def _arrays(out: Path) -> dict[str, np.ndarray]:
    with np.load(out / chunk_name(0)) as npz:
        return {k: npz[k] for k in npz.files}


def _load_dataset(out: Path, expected: str) -> None:
    _refused(LOAD_DATASET.format(path=str(out)), "DatasetError", expected)


def test_a_chunk_linked_to_a_device_is_refused(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    (out / chunk_name(0)).unlink()
    (out / chunk_name(0)).symlink_to("/dev/zero")
    _load_dataset(out, "chunk-00000.npz: not a regular file")


def test_a_manifest_with_ten_billion_chunks_is_refused(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    manifest = json.loads((out / MANIFEST).read_text())
    manifest["num_chunks"] = 10_000_000_000
    (out / MANIFEST).write_text(json.dumps(manifest))
    _load_dataset(out, "num_chunks must be an integer in [1, 100000]")


def test_a_deflated_chunk_is_refused_before_it_is_inflated(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    arrays = _arrays(out)
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, values in arrays.items():
            entry = io.BytesIO()
            np.lib.format.write_array(entry, values)
            archive.writestr(f"{name}.npy", entry.getvalue())
        entry = io.BytesIO()
        np.lib.format.write_array(entry, np.zeros(2**26))  # 512 MB of zeros in under 1 MB
        archive.writestr("bomb.npy", entry.getvalue())
    _rewrite_chunk(out, buffer.getvalue())
    _load_dataset(out, "is compressed")


def test_an_array_header_declaring_more_than_its_bytes_is_refused(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    data = bytearray(chunk_bytes(_arrays(out)))
    header = b"'shape': ("
    at = data.index(header, data.index(b"obs.npy")) + len(header)
    rows = data[at : data.index(b",", at)]
    data[at : at + len(rows)] = b"9" * len(rows)  # the same header length, many more rows
    _rewrite_chunk(out, bytes(data))
    _load_dataset(out, "array 'obs' is unreadable (its header declares")


def test_an_empty_chunk_with_a_matching_checksum_is_a_dataset_error(dataset, tmp_path):
    out = _copy(dataset, tmp_path)
    _rewrite_chunk(out, b"")
    _load_dataset(out, "chunk-00000.npz: unreadable, not a zip archive")


def _altered(key: str, change) -> callable:
    def alter(arrays: dict) -> None:
        arrays[key] = change(arrays[key].copy())

    return alter


def _set_first(value: float):
    def change(a: np.ndarray) -> np.ndarray:
        a.reshape(-1)[0] = value
        return a

    return change


@pytest.mark.parametrize(
    ("alter", "expected"),
    [
        (_altered("obs", _set_first(math.nan)), "obs holds values that are not finite or exceed 100000"),
        (_altered("obs", _set_first(math.inf)), "obs holds values that are not finite"),
        (_altered("obs", _set_first(3e38)), "obs holds values that are not finite or exceed 100000"),
        (_altered("u1", _set_first(math.nan)), "u1 holds values that are not finite"),
        (_altered("offsets", lambda o: np.concatenate([[0], o[2:3], o[1:2], o[3:]])), "offsets must start at 0"),
        (_altered("seed", lambda s: np.array(s[0])), "arrays ['seed'] have the wrong number of dimensions"),
    ],
)
def test_chunk_values_no_episode_can_have_are_refused_on_load(dataset, tmp_path, alter, expected):
    out = _copy(dataset, tmp_path)
    arrays = _arrays(out)
    alter(arrays)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)  # uncompressed; unlike chunk_bytes, it keeps a 0-d array 0-d
    _rewrite_chunk(out, buffer.getvalue())
    _load_dataset(out, f"chunk-00000.npz: {expected}")


# -- the CLI on hostile files: one line, exit 2 --------------------------------------------------
def _cli(*argv: str) -> subprocess.CompletedProcess:
    return _capped(f"import sys; from evaluate.cli import main; sys.exit(main({list(argv)!r}))")


def _one_line(done: subprocess.CompletedProcess, expected: str) -> None:
    lines = [line for line in done.stderr.strip().splitlines() if "it/s]" not in line and "%|" not in line]
    assert done.returncode == 2 and len(lines) == 1 and expected in lines[0], (done.returncode, lines)


def test_train_ais_refuses_a_dataset_too_small_to_split(tmp_path):
    generate(GenerationSpec("exploratory", 5, seed=5, chunk_size=5), tmp_path / "small", progress=False)
    done = _cli("train-ais", "--dataset", str(tmp_path / "small"), "--out", str(tmp_path / "m.pt"))
    _one_line(done, "5 episodes leave the validation and test split empty")
    assert not (tmp_path / "m.pt").exists()


def test_evaluate_ais_refuses_an_ngsim_model(dataset, tmp_path):
    path = tmp_path / "ngsim.pt"
    path.write_bytes(checkpoint_bytes(AISModel(make_config("ngsim")), "ngsim", {}))
    done = _cli("evaluate-ais", "--model", str(path), "--dataset", str(dataset), "--no-floor", "--out", str(tmp_path))
    _one_line(done, "ngsim.pt: a model of 9 inputs and 2 outputs a step (NGSIM's shape) cannot score")


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["simulate", "--agent", "mpc-cv", "--horizon", "100000"], "--horizon: must be an integer in [1, 200]"),
        (["benchmark", "--episodes", "1000000000000"], "--episodes: must be an integer in [1, 100000]"),
        (["generate", "--strategy", "safe", "--out", "d", "--episodes", "1000000000000"], "--episodes: must be"),
        (["falsify", "--agent", "idm", "--population", "1000000000"], "--population: must be an integer in [2, 1000]"),
        (["falsify", "--agent", "idm", "--population", "1"], "--population: must be an integer in [2, 1000]"),
        (["simulate", "--seed", str(2**32)], "--seed: must be an integer in [0, 4294967295]"),
        (["benchmark", "--seed", str(2**63)], "--seed: must be an integer in [0, 4294967295]"),
    ],
)
def test_counts_and_sizes_past_their_bounds_are_refused_before_any_work(tmp_path, argv, expected):
    done = _cli(*(str(tmp_path / a) if a == "d" else a for a in argv))
    _one_line(done, expected)
    assert not any(tmp_path.iterdir()), "nothing is written for a refused command"
