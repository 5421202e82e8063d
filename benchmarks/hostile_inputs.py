"""The hostile inputs of docs/limits.md, each run as a user would, with its exit status, its one
line, its wall time and the peak memory of its process.

    python benchmarks/hostile_inputs.py [--out docs/results/limits/hostile_inputs.json]

Builds each hostile file from a fresh 10-episode dataset and the shipped models in a temporary
directory, runs the command in a child process (the ``merge-ramp`` command line, or one call of
the Python API where no command reads that file), and records ``ru_maxrss`` of that child. Every
case is expected to end with exit status 2 and one line; the script exits 1 if one does not.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np
import torch

from agents.ais_model import tensors_sha256
from agents.shipped import ais_path, sb3_policy_dir
from train.dataset import MANIFEST, chunk_name, sha256
from train.generate import GenerationSpec, generate
from train.jobs.files import write_json

ROOT = Path(__file__).resolve().parents[1]
API = "import sys\ntry:\n    {call}\nexcept ValueError as err:\n    print(err, file=sys.stderr); sys.exit(2)\n"


# The child reports its own peak: ru_maxrss would carry over this process's at fork and exec, but
# VmHWM is its address space's alone.
PEAK = (
    "import atexit, os\n"
    "def _peak():\n"
    "    kb = [l.split()[1] for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
    "    open(os.environ['PEAK_FILE'], 'w').write(kb)\n"
    "atexit.register(_peak)\n"
)


def measured(argv: list[str], peak_file: Path) -> dict:
    """Run ``argv`` to the end: exit status, last stderr line, wall seconds, peak RSS in MB."""
    start = time.perf_counter()
    env = {**os.environ, "PEAK_FILE": str(peak_file)}
    done = subprocess.run(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env)
    lines = [line for line in done.stderr.strip().splitlines() if "it/s]" not in line and "%|" not in line]
    return {
        "exit": done.returncode,
        "lines": len(lines),
        "message": lines[-1] if lines else "",
        "seconds": round(time.perf_counter() - start, 2),
        "peak_rss_mb": round(int(peak_file.read_text()) / 1024, 1),
    }


def cli(*argv: str) -> list[str]:
    code = f"import runpy, sys\nsys.argv = ['merge-ramp', *{list(argv)!r}]\n"
    code += "runpy.run_module('evaluate.cli', run_name='__main__')"
    return [sys.executable, "-c", PEAK + code]


def api(imports: str, call: str) -> list[str]:
    return [sys.executable, "-c", PEAK + imports + "\n" + API.format(call=call)]


def load_policy(path: Path) -> list[str]:
    return api(
        "from agents.sb3_policy import load_sb3_agent; from merge_env.config import default_config",
        f"load_sb3_agent({str(path)!r}, default_config())",
    )


def policy_with(work: Path, name: str, change) -> Path:
    out = work / name
    shutil.copytree(sb3_policy_dir("ppo"), out)
    change(out)
    return out


def meta_change(**values):
    def change(out: Path) -> None:
        meta = json.loads((out / "policy.json").read_text())
        meta.update(values)
        (out / "policy.json").write_text(json.dumps(meta))

    return change


def checkpoint_with(work: Path, name: str, change) -> Path:
    payload = torch.load(ais_path("safe"), weights_only=True)
    change(payload)
    path = work / name
    torch.save(payload, path)
    return path


def dataset_copy(source: Path, work: Path, name: str) -> Path:
    out = work / name
    shutil.copytree(source, out)
    return out


def rewrite_chunk(out: Path, data: bytes) -> Path:
    (out / chunk_name(0)).write_bytes(data)
    manifest = json.loads((out / MANIFEST).read_text())
    manifest["chunks"][chunk_name(0)] = sha256(data)  # a matching checksum
    (out / MANIFEST).write_text(json.dumps(manifest))
    return out


def npz(arrays: dict, compression=zipfile.ZIP_STORED, extra: dict | None = None) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", compression) as archive:
        for name, values in {**arrays, **(extra or {})}.items():
            entry = io.BytesIO()
            np.lib.format.write_array(entry, values)
            archive.writestr(f"{name}.npy", entry.getvalue())
    return buffer.getvalue()


def cases(work: Path) -> list[tuple[str, list[str]]]:
    data = work / "data"
    generate(GenerationSpec("exploratory", 10, seed=5, chunk_size=10), data, progress=False)
    with np.load(data / chunk_name(0)) as f:
        arrays = {k: f[k] for k in f.files}
    evaluate = ("evaluate-ais", "--model", "safe", "--no-floor", "--out", str(work / "eval"), "--dataset")

    def link_weights(out: Path) -> None:
        (out / "policy.safetensors").unlink()
        (out / "policy.safetensors").symlink_to("/dev/zero")

    def fifo_weights(out: Path) -> None:
        (out / "policy.safetensors").unlink()
        os.mkfifo(out / "policy.safetensors")

    def nan_weight(p: dict) -> None:
        p["state_dict"]["gru.weight_hh_l0"][0, 0] = math.nan
        p["tensors_sha256"] = tensors_sha256(p["state_dict"])

    linked = dataset_copy(data, work, "linked")
    (linked / chunk_name(0)).unlink()
    (linked / chunk_name(0)).symlink_to("/dev/zero")
    huge = dataset_copy(data, work, "huge")
    manifest = json.loads((huge / MANIFEST).read_text())
    (huge / MANIFEST).write_text(json.dumps({**manifest, "num_chunks": 10**10}))
    obs = arrays["obs"].copy()
    obs[0, 0] = np.nan
    nan_obs = {**arrays, "obs": obs}
    offsets = arrays["offsets"].copy()
    offsets[1], offsets[2] = offsets[2], offsets[1]
    deflated = zipfile.ZipFile(work / "deflated.pt", "w", zipfile.ZIP_DEFLATED)
    with zipfile.ZipFile(ais_path("safe")) as src, deflated:
        for info in src.infolist():
            deflated.writestr(info.filename, src.read(info))
        deflated.writestr("safe/data/bomb", bytes(2**28))  # 256 MB of zeros in about 256 kB
    small = work / "small"
    generate(GenerationSpec("exploratory", 5, seed=5, chunk_size=5), small, progress=False)
    return [
        ("policy weights linked to /dev/zero", load_policy(policy_with(work, "p_zero", link_weights))),
        ("policy weights a FIFO", load_policy(policy_with(work, "p_fifo", fifo_weights))),
        (
            "policy.json net_arch [6000, 6000, 6000]",
            load_policy(policy_with(work, "p_arch", meta_change(net_arch=[6000] * 3))),
        ),
        ("policy.json negative obs_var", load_policy(policy_with(work, "p_var", meta_change(obs_var=[-1.0] * 6)))),
        ("policy.json NaN clip_obs", load_policy(policy_with(work, "p_clip", meta_change(clip_obs=math.nan)))),
        ("policy.json obs_mean of 5", load_policy(policy_with(work, "p_mean", meta_change(obs_mean=[0.0] * 5)))),
        (
            "policy.json '[' x 200 000",
            load_policy(policy_with(work, "p_deep", lambda o: (o / "policy.json").write_text("[" * 200_000))),
        ),
        (
            "checkpoint encoder (20000, 20000)",
            cli(
                *evaluate[:2],
                str(checkpoint_with(work, "wide.pt", lambda p: p["config"].update(encoder=(20000, 20000)))),
                *evaluate[3:],
                str(data),
            ),
        ),
        (
            "checkpoint encoder ()",
            cli(
                *evaluate[:2],
                str(checkpoint_with(work, "empty.pt", lambda p: p["config"].update(encoder=()))),
                *evaluate[3:],
                str(data),
            ),
        ),
        (
            "checkpoint dt NaN",
            cli(
                *evaluate[:2],
                str(checkpoint_with(work, "dt.pt", lambda p: p["config"].update(dt=math.nan))),
                *evaluate[3:],
                str(data),
            ),
        ),
        (
            "checkpoint state_dict {'a': 5}",
            cli(
                *evaluate[:2],
                str(checkpoint_with(work, "a5.pt", lambda p: p.update(state_dict={"a": 5}))),
                *evaluate[3:],
                str(data),
            ),
        ),
        (
            "checkpoint NaN weight, valid checksum",
            cli(*evaluate[:2], str(checkpoint_with(work, "nan.pt", nan_weight)), *evaluate[3:], str(data)),
        ),
        (
            "checkpoint deflated (256 MB inflated)",
            cli(*evaluate[:2], str(work / "deflated.pt"), *evaluate[3:], str(data)),
        ),
        ("chunk linked to /dev/zero", cli(*evaluate, str(linked))),
        ("manifest num_chunks 10^10", cli(*evaluate, str(huge))),
        (
            "chunk deflated npz (512 MB inflated)",
            cli(
                *evaluate,
                str(
                    rewrite_chunk(
                        dataset_copy(data, work, "bomb"), npz(arrays, zipfile.ZIP_DEFLATED, {"bomb": np.zeros(2**26)})
                    )
                ),
            ),
        ),
        (
            "chunk of 0 bytes, matching checksum",
            cli(*evaluate, str(rewrite_chunk(dataset_copy(data, work, "empty"), b""))),
        ),
        ("chunk with NaN in obs", cli(*evaluate, str(rewrite_chunk(dataset_copy(data, work, "nan"), npz(nan_obs))))),
        (
            "chunk with non-monotonic offsets",
            cli(
                *evaluate, str(rewrite_chunk(dataset_copy(data, work, "offsets"), npz({**arrays, "offsets": offsets})))
            ),
        ),
        (
            "chunk with a 0-d seed",
            cli(
                *evaluate,
                str(
                    rewrite_chunk(
                        dataset_copy(data, work, "seed0"), npz({**arrays, "seed": np.array(arrays["seed"][0])})
                    )
                ),
            ),
        ),
        ("train-ais on NaN data", cli("train-ais", "--dataset", str(work / "nan"), "--out", str(work / "m.pt"))),
        ("train-ais on 5 episodes", cli("train-ais", "--dataset", str(small), "--out", str(work / "m.pt"))),
        ("simulate --horizon 100000", cli("simulate", "--agent", "mpc-cv", "--horizon", "100000")),
        ("benchmark --episodes 10^12", cli("benchmark", "--episodes", str(10**12))),
        (
            "generate --episodes 10^12",
            cli("generate", "--strategy", "safe", "--out", str(work / "g"), "--episodes", str(10**12)),
        ),
        ("falsify --population 10^9", cli("falsify", "--agent", "idm", "--population", str(10**9))),
        ("falsify --population 1", cli("falsify", "--agent", "idm", "--population", "1")),
        ("simulate --seed 2^32", cli("simulate", "--seed", str(2**32))),
        ("train-ais --out /proc/x/m.pt", cli("train-ais", "--dataset", str(data), "--out", "/proc/x/m.pt")),
        ("benchmark --json /proc/x/a.json", cli("benchmark", "--json", "/proc/x/a.json")),
        ("simulate --figure a.xyz", cli("simulate", "--figure", str(work / "a.xyz"))),
        ("closed-loop --agents idm --horizon 5", cli("closed-loop", "--agents", "idm", "--horizon", "5")),
        ("closed-loop --agents idm --solver ipopt", cli("closed-loop", "--agents", "idm", "--solver", "ipopt")),
        ("benchmark --agents idm --check-ipopt 2", cli("benchmark", "--agents", "idm", "--check-ipopt", "2")),
        (
            "generate --strategy exploratory --rho 0.5",
            cli("generate", "--strategy", "exploratory", "--rho", "0.5", "--out", str(work / "g")),
        ),
        ("ngsim --location nosuch", cli("ngsim", "--location", "nosuch")),
        ("evaluate-ais on an NGSIM model", cli(*evaluate[:2], str(ngsim_model(work)), *evaluate[3:], str(data))),
    ]


def ngsim_model(work: Path) -> Path:
    from agents.ais_model import AISModel, checkpoint_bytes, make_config

    path = work / "ngsim.pt"
    path.write_bytes(checkpoint_bytes(AISModel(make_config("ngsim")), "ngsim", {}))
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/results/limits/hostile_inputs.json", help="the results file")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, argv in cases(Path(tmp)):
            row = {"case": name, **measured(argv, Path(tmp) / "peak")}
            row["message"] = row["message"].replace(tmp, "TMP")
            rows.append(row)
            figures = f"exit {row['exit']} {row['seconds']:6.2f} s {row['peak_rss_mb']:7.1f} MB"
            print(f"{name:42s} {figures} {row['message'][:80]}")
    write_json(args.out, {"cases": rows})
    bad = [r["case"] for r in rows if r["exit"] != 2 or r["lines"] != 1]
    if bad:
        print(f"not one line with exit 2: {bad}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
