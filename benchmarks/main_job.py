"""The README's main job, ``merge-ramp benchmark`` on its defaults, timed as a new user meets it.

    python benchmarks/main_job.py [--json docs/results/benchmark_default/wall_times.json]

Runs the command twice in fresh processes sharing a new, empty numba cache directory: the first
run compiles every kernel (counted, as on a first install), the second loads them from the
cache. Prints each run's wall time against the target of 60 s and the workers it used.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from train.jobs.executor import available_cpus
from train.jobs.files import write_json

TARGET_S = 60.0


def timed_run(out: Path, cache: Path) -> float:
    """Wall seconds of ``merge-ramp benchmark --out OUT`` with numba's cache in ``cache``."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    start = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "evaluate.cli", "benchmark", "--out", str(out)],
        env=env,
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "numba-cache"
        first = timed_run(Path(tmp) / "first", cache)
        second = timed_run(Path(tmp) / "second", cache)
        shutil.rmtree(cache, ignore_errors=True)
    result = {"first_run_s": first, "cached_run_s": second, "target_s": TARGET_S, "cpus": available_cpus()}
    for name, seconds in (("first run (compiles)", first), ("second run (cached kernels)", second)):
        print(f"{name:28s} {seconds:6.1f} s  {'met' if seconds <= TARGET_S else 'NOT met'} (target {TARGET_S:.0f} s)")
    print(f"on {result['cpus']} CPUs (the default --workers)")
    if args.json:
        write_json(args.json, result)


if __name__ == "__main__":
    main()
