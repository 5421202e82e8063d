"""Model files from elsewhere: loading runs no code, and an altered weight is caught."""

import json
import pickle
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import torch

from agents import load_agent
from agents.ais_model import AISModel, CheckpointError, load_checkpoint, make_config
from agents.sb3_policy import WEIGHTS, PolicyFileError, load_sb3_agent
from agents.shipped import ais_path, sb3_policy_dir
from merge_env.config import default_config
from train.ais_training import save_checkpoint

OBS = np.array([[10.0, 12.0, 0.0, 5.0, 9.0, 0.0], [40.0, 8.0, -1.0, 60.0, 11.0, 2.0]])


class _Payload:
    """A pickle that runs code when loaded: it writes a file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_shipped_policies_hold_no_pickle():
    for name in ("ppo", "sac"):
        files = sorted(p.name for p in sb3_policy_dir(name).iterdir())
        assert "policy.safetensors" in files and "policy.json" in files
        assert not any(f.endswith((".zip", ".pkl")) for f in files), files


def test_an_sb3_archive_is_refused_without_trust_and_loaded_with_it(tmp_path):
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", gym.make("MergeRamp-v0"), n_steps=64, batch_size=64, seed=0)
    model.save(tmp_path / "model.zip")
    with pytest.raises(PolicyFileError, match="pickle and loading it can run arbitrary code") as err:
        load_agent("ppo", path=str(tmp_path))
    assert "\n" not in str(err.value)
    agent = load_agent("ppo", path=str(tmp_path), trust_pickle=True)
    actions, _ = agent.predict(OBS)
    expected, _ = model.predict(OBS.astype(np.float32), deterministic=True)  # the unscaled policy of Box(-3, 2)
    np.testing.assert_allclose(actions.reshape(-1), np.clip(expected.reshape(-1), -3, 2), rtol=1e-6)


def test_a_hostile_pickle_beside_a_policy_is_never_read(tmp_path):
    marker = tmp_path / "ran"
    shipped = sb3_policy_dir("ppo")
    for name in ("policy.json", WEIGHTS):
        (tmp_path / name).write_bytes((shipped / name).read_bytes())
    (tmp_path / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    with zipfile.ZipFile(tmp_path / "model.zip", "w") as z:
        z.writestr("data", pickle.dumps(_Payload(marker)))
    load_agent("ppo", path=str(tmp_path)).predict(OBS)
    with pytest.raises(PolicyFileError):
        load_sb3_agent(tmp_path / "model.zip", default_config())
    assert not marker.exists()


def test_an_altered_policy_weight_is_caught(tmp_path):
    shipped = sb3_policy_dir("sac")
    (tmp_path / "policy.json").write_bytes((shipped / "policy.json").read_bytes())
    data = bytearray((shipped / WEIGHTS).read_bytes())
    data[-5] ^= 1
    (tmp_path / WEIGHTS).write_bytes(bytes(data))
    with pytest.raises(PolicyFileError, match=f"{WEIGHTS}: checksum mismatch"):
        load_agent("sac", path=str(tmp_path))
    meta = json.loads((shipped / "policy.json").read_text())
    meta["format"] = "something-else"
    (tmp_path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match="not a merge-ramp policy file"):
        load_agent("sac", path=str(tmp_path))


@pytest.mark.parametrize("path", ["", "."])
def test_an_empty_policy_path_is_refused(path):
    with pytest.raises(ValueError, match="path"):
        load_agent("ppo", path=path)


def test_an_altered_ais_weight_in_a_well_formed_file_is_caught(tmp_path):
    payload = torch.load(ais_path("safe-paper"), weights_only=True)
    name = next(iter(payload["state_dict"]))
    payload["state_dict"][name] = payload["state_dict"][name].clone()
    payload["state_dict"][name].view(-1)[0] += 1e-3  # a valid zip and tensors; the recorded hash no longer fits
    torch.save(payload, tmp_path / "tampered.pt")
    with pytest.raises(CheckpointError, match=r"tampered\.pt: checksum mismatch"):
        load_checkpoint(tmp_path / "tampered.pt")


def test_a_checkpoint_holding_code_is_refused_without_running_it_or_advising_to(tmp_path):
    marker = tmp_path / "ran"
    model = AISModel(make_config("paper"))
    path = save_checkpoint(model, tmp_path / "m.pt", "paper", {"hostile": _Payload(marker)})
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path)
    assert not marker.exists()
    assert "weights_only" not in str(err.value) and "\n" not in str(err.value)
