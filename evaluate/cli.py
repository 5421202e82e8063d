"""The ``merge-ramp`` command line.

Every sub-command prints a human-readable summary and, with ``--json PATH``, writes the same
figures as JSON (atomically).
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence


def _simulate(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import merge_env  # noqa: F401
    from agents import load_agent
    from evaluate.io import write_json
    from evaluate.plots import episode_figure, save_figure
    from evaluate.simulate import run_episode

    options = {}
    if args.weights is not None:
        w1, w2, v_ref = args.weights
        options["driver"] = {"w1": w1, "w2": w2, "w3": 1e3, "v_ref": v_ref}
    elif args.driver is not None:
        options["driver"] = merge_env.preset(args.driver).to_dict()
    if args.state is not None:
        options["state"] = tuple(args.state)
    env = gym.make("MergeRamp-v0")
    agent = load_agent(args.agent, env=env)
    record = run_episode(env, agent, seed=args.seed, options=options or None)
    m = record.metrics
    d = record.driver
    print(f"agent {args.agent}, seed {args.seed}, driver w1={d['w1']:.3g} w2={d['w2']:.3g} "
          f"w3={d['w3']:.3g} v_ref={d['v_ref']:.2f} m/s, {len(record.actions)} steps")
    for name, value in m.items():
        print(f"  {name:22s} {value:.4g}" if isinstance(value, float) else f"  {name:22s} {value}")
    title = f"{args.agent} vs driver w1={d['w1']:.3g}, w2={d['w2']:.3g}, v_ref={d['v_ref']:.1f} (seed {args.seed})"
    save_figure(episode_figure(record, env.unwrapped.config, title), args.figure)
    print(f"figure: {args.figure}")
    if args.json:
        write_json(args.json, {"agent": args.agent, "seed": args.seed, "driver": d,
                               "steps": len(record.actions), "metrics": m})
        print(f"json: {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from agents import available_agents
    from merge_env.driver import PRESETS

    parser = argparse.ArgumentParser(prog="merge-ramp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="run one episode and plot it (the paper's Fig. 4-5 style)")
    sim.add_argument("--agent", default="idm", choices=available_agents(), help="CAV policy (default: idm)")
    group = sim.add_mutually_exclusive_group()
    group.add_argument("--driver", choices=sorted(PRESETS), help="HDV driver preset (default: sampled from the seed)")
    group.add_argument("--weights", nargs=3, type=float, metavar=("W1", "W2", "V_REF"),
                       help="HDV driver weights and desired speed (m/s); w3 = 1e3")
    sim.add_argument("--state", nargs=4, type=float, metavar=("Z1", "V1", "Z2", "V2"),
                     help="initial state, m and m/s (default: sampled from the seed)")
    sim.add_argument("--seed", type=int, default=0, help="episode seed (default: 0)")
    sim.add_argument("--figure", default="simulate.png", help="figure path (default: simulate.png)")
    sim.add_argument("--json", metavar="PATH", help="also write the metrics as JSON")
    sim.set_defaults(run=_simulate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``merge-ramp`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return args.run(args)
    except ValueError as err:  # invalid input named by the library: report it without a traceback
        print(f"merge-ramp {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
