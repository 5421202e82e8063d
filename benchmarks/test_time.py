"""How long the README's test command takes here, and how many tests it runs.

    python benchmarks/test_time.py [--out docs/results/tests.json]

Runs ``python -m pytest -q`` (the README's and CI's command) and the quick subset ``-m "not
slow"``, each timed from start to end, and writes their wall seconds and pass counts.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

from train.jobs.files import write_json

ROOT = Path(__file__).resolve().parents[1]


def timed_run(extra: list[str]) -> dict:
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", *extra], cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    last = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""
    counts = {kind: int(n) for n, kind in re.findall(r"(\d+) (passed|failed|errors?|skipped|deselected)", last)}
    return {"args": extra, "exit": done.returncode, "seconds": round(seconds, 1), "summary": last, **counts}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/results/tests.json", help="the results file")
    args = parser.parse_args()
    runs = {"full": timed_run([]), "quick": timed_run(["-m", "not slow"])}
    for name, r in runs.items():
        print(f"{name:6s} {r['seconds']:7.1f} s  {r['summary']}")
    write_json(args.out, runs)
    return max(r["exit"] for r in runs.values())


if __name__ == "__main__":
    sys.exit(main())
