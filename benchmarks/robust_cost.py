"""The recommended agent's cost: its paper-size run against the plain ``impc-ais-safe``'s, side by side.

    python benchmarks/robust_cost.py [--episodes 5000] [--workers 2] [--driver irl] [--json PATH]

Runs ``merge-ramp benchmark --agents AGENT --episodes N --workers W`` for ``impc-ais-safe`` and
then ``impc-ais-robust`` in fresh output directories, one after the other in this session, and
prints each run's seconds (the summary's, the episodes alone) and their ratio; the JSON also keeps
each row's outcomes. Target: the robust agent's run at most 2 times the plain agent's.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from train.jobs.files import write_json

AGENTS = ("impc-ais-safe", "impc-ais-robust")
TARGET = 2.0
OUTCOMES = ("rho", "safe", "cav_responsible_pct", "collision_pct", "mean_travel_time", "arrived_pct")
"""What the JSON keeps of each row, so that a faster run can be checked to drive the same."""


def run_seconds(agent: str, episodes: int, workers: int, driver: str, out: Path) -> dict:
    """The summary of ``merge-ramp benchmark`` for ``agent`` alone (its ``seconds`` and rows)."""
    command = [sys.executable, "-m", "evaluate.cli", "benchmark", "--agents", agent, "--episodes", str(episodes)]
    command += ["--workers", str(workers), "--out", str(out)] + ([] if driver == "irl" else ["--drivers", driver])
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return json.loads((out / "summary.json").read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5000, help="episodes a row (default: 5000)")
    parser.add_argument("--workers", type=int, default=2, help="benchmark workers (default: 2)")
    parser.add_argument("--driver", default="irl", help="the driver family (default: irl)")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    seconds, rows = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for agent in AGENTS:
            summary = run_seconds(agent, args.episodes, args.workers, args.driver, Path(tmp) / agent)
            seconds[agent] = summary["seconds"]
            rows[agent] = [{k: row[k] for k in OUTCOMES} for row in summary["rows"]]
            print(f"{agent:18s} {seconds[agent]:7.1f} s")
    ratio = seconds[AGENTS[1]] / seconds[AGENTS[0]]
    print(f"ratio {ratio:.2f} ({'met' if ratio <= TARGET else 'NOT met'}, target {TARGET})")
    if args.json:
        options = {k: v for k, v in vars(args).items() if k != "json"}
        write_json(args.json, {**options, "seconds": seconds, "ratio": ratio, "target": TARGET, "rows": rows})


if __name__ == "__main__":
    main()
