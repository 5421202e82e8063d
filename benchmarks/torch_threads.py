"""torch's thread count for the small models, side by side: one thread against one per core, on a
quiet machine and on one kept busy.

    python benchmarks/torch_threads.py [--out docs/results/threads.json]

Runs ``merge-ramp --threads T ngsim`` (its defaults: the shipped fixture) and ``merge-ramp
--threads T train-ais`` (the default preset, 30 epochs on 200 exploratory episodes) for T = 1 and
T = the number of cores (torch's own default), first alone, then beside as many busy processes as
there are cores. Prints each wall time and writes them to ``--out`` as ``{job: {quiet|busy:
{threads: seconds}}}``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from train.generate import GenerationSpec, generate
from train.jobs.files import write_json

ROOT = Path(__file__).resolve().parents[1]


def _busy() -> None:
    while True:
        pass


def wall(argv: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "evaluate.cli", *argv], cwd=ROOT, check=True, capture_output=True)
    return round(time.perf_counter() - start, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/results/threads.json", help="the results file")
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        generate(GenerationSpec("exploratory", 200, seed=3), data, progress=False)
        jobs = {
            "ngsim": ["ngsim", "--out", str(Path(tmp) / "ngsim")],
            "train-ais": ["train-ais", "--dataset", str(data), "--epochs", "30", "--out", str(Path(tmp) / "m.pt")],
        }
        for load in ("quiet", "busy"):
            hogs = [multiprocessing.Process(target=_busy, daemon=True) for _ in range(cores if load == "busy" else 0)]
            for h in hogs:
                h.start()
            try:
                for job, argv in jobs.items():
                    for threads in (1, cores):
                        (Path(tmp) / "m.pt").unlink(missing_ok=True)
                        seconds = wall(["--threads", str(threads), *argv])
                        rows.append({"job": job, "machine": load, "threads": threads, "seconds": seconds})
                        print(f"{job:10s} {load:6s} {threads} thread(s): {seconds:6.1f} s", flush=True)
            finally:
                for h in hogs:
                    h.terminate()
    write_json(args.out, {"cores": cores, "busy_processes": cores, **by_job(rows)})


def by_job(rows: list[dict]) -> dict:
    """``{job: {machine: {threads: seconds}}}``, the shape the pages quote from."""
    out: dict = {}
    for r in rows:
        out.setdefault(r["job"], {}).setdefault(r["machine"], {})[str(r["threads"])] = r["seconds"]
    return out


if __name__ == "__main__":
    main()
