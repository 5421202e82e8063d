"""The disk size of an extra's packages as installed here, from their installed file lists.

    python benchmarks/install_size.py [--extra sumo] [--out docs/results/sumo/install_size.json]

Sums the sizes of the files that ``importlib.metadata`` lists for each distribution the extra
names in pyproject.toml (for ``sumo``: eclipse-sumo and libsumo), as pip installed them.
"""

from __future__ import annotations

import argparse
import importlib.metadata as metadata
import re
from pathlib import Path

from train.jobs.files import write_json

ROOT = Path(__file__).resolve().parents[1]


def extra_requirements(extra: str) -> list[str]:
    """The distribution names of ``extra`` in pyproject.toml."""
    import tomllib

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    return [re.split(r"[<>=!~ \[]", r, maxsplit=1)[0] for r in project["optional-dependencies"][extra]]


def installed_bytes(name: str) -> int:
    dist = metadata.distribution(name)
    return sum(f.size or 0 for f in dist.files or [])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--extra", default="sumo", help="an extra of pyproject.toml (default: sumo)")
    parser.add_argument("--out", default="docs/results/sumo/install_size.json", help="the results file")
    args = parser.parse_args()
    sizes = {name: installed_bytes(name) for name in extra_requirements(args.extra)}
    total = sum(sizes.values())
    for name, size in sizes.items():
        print(f"{name:20s} {size / 1e6:8.1f} MB")
    print(f"{'total':20s} {total / 1e6:8.1f} MB")
    write_json(args.out, {"extra": args.extra, "bytes": sizes, "total_bytes": total, "total_mb": total / 1e6})


if __name__ == "__main__":
    main()
