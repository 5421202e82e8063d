"""Long jobs stopped by Ctrl-C, SIGTERM or SIGKILL: finished work is kept, workers go with the job."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.skipif(sys.platform != "linux", reason="reads /proc")]

CLI = [sys.executable, "-m", "evaluate.cli"]


def _workers(parent: int) -> list[int]:
    """The pool workers (spawned processes) whose parent is ``parent``."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == parent and b"spawn_main" in cmdline:
            pids.append(int(entry.name))
    return pids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start(args, tmp_path, wait_for):
    """Start ``merge-ramp args``, wait until ``wait_for()`` holds and its workers are up."""
    proc = subprocess.Popen(
        CLI + args,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])},
    )
    deadline = time.monotonic() + 240
    while not (wait_for() and len(_workers(proc.pid)) == 2):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the job did not start"
        time.sleep(0.1)
    return proc, _workers(proc.pid)


def _chunks(directory: Path) -> list[Path]:
    return sorted(directory.glob("*.json")) if directory.exists() else []


BENCHMARK = ["benchmark", "--agents", "mpc-cv", "--rho", "0.6", "--episodes", "3000", "--workers", "2"]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_an_interrupted_benchmark_stops_keeps_its_chunks_and_resumes(tmp_path, sig):
    out = tmp_path / "bench"
    proc, workers = _start(BENCHMARK + ["--out", str(out)], tmp_path, lambda: len(_chunks(out / "chunks")) >= 1)
    kept = {p.name: p.read_bytes() for p in _chunks(out / "chunks")}
    sent = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    stopped = time.monotonic() - sent
    assert proc.returncode == 130, err
    assert err.strip().splitlines()[-1] == "merge-ramp benchmark: interrupted; rerun the same command to resume"
    assert not any(_alive(p) for p in workers)
    after = {p.name: p.read_bytes() for p in _chunks(out / "chunks")}
    assert all(after[name] == data for name, data in kept.items())
    assert len(after) < 30, f"{len(after)} chunks: the queue ran on after the signal ({stopped:.1f} s)"


def test_killing_the_parent_kills_its_workers(tmp_path):
    out = tmp_path / "bench"
    proc, workers = _start(BENCHMARK + ["--out", str(out)], tmp_path, lambda: True)
    proc.kill()
    proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in workers)


def test_an_interrupted_generation_resumes_to_the_same_bytes(tmp_path):
    args = ["generate", "--strategy", "safe", "--episodes", "60", "--chunk-size", "10", "--workers", "2"]
    out = tmp_path / "data"
    proc, workers = _start(args + ["--out", str(out)], tmp_path, lambda: len(list(out.glob("chunk-*.npz"))) >= 1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted; rerun the same command to resume" in err
    assert not any(_alive(p) for p in workers)
    assert not list(out.glob(".chunk-*")), "a half-written chunk was left behind"
    subprocess.run(CLI + args + ["--out", str(out)], cwd=tmp_path, check=True, capture_output=True)
    clean = tmp_path / "clean"
    subprocess.run(CLI + args + ["--workers", "1", "--out", str(clean)], cwd=tmp_path, check=True, capture_output=True)
    for chunk in sorted(clean.glob("chunk-*.npz")):
        assert (out / chunk.name).read_bytes() == chunk.read_bytes(), chunk.name
