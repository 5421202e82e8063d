"""The ``merge-ramp`` command line.

Every sub-command prints a human-readable summary and, with ``--json PATH``, writes the same
figures as JSON (atomically).
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from evaluate import allocator


def _mpc_options(args: argparse.Namespace) -> dict:
    """The MPC agent options given on the command line (``--rho``, ``--horizon``, ``--model``)."""
    from evaluate.benchmark import AIS_AGENTS, MPC_AGENTS

    given = {k: v for k, v in (("rho", args.rho), ("horizon", args.horizon), ("model", args.model)) if v is not None}
    if given and args.agent not in MPC_AGENTS:
        raise ValueError(f"--{'/--'.join(given)}: only for the MPC agents ({', '.join(sorted(MPC_AGENTS))}), not {args.agent}")
    if "model" in given and args.agent not in AIS_AGENTS:
        raise ValueError(f"--model is for the AIS agents, not {args.agent}")
    return given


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
    agent = load_agent(args.agent, env=env, **_mpc_options(args))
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


def _generate(args: argparse.Namespace) -> int:
    from evaluate.io import write_json
    from train.generate import GenerationSpec, generate

    config: dict = {}
    for name in ("init_z1", "init_v1", "init_z2", "init_v2"):
        if getattr(args, name) is not None:
            config[name] = tuple(getattr(args, name))
    distribution = {k: tuple(getattr(args, k)) for k in ("log10_w1", "log10_w2", "v_ref") if getattr(args, k) is not None}
    if distribution:
        config["driver_distribution"] = distribution
    spec = GenerationSpec(args.strategy, args.episodes, seed=args.seed, chunk_size=args.chunk_size, rho=args.rho, config=config)
    summary = generate(spec, args.out, workers=args.workers)
    print(f"{summary['strategy']} dataset {summary['path']}: {summary['episodes']} episodes, {summary['steps']} steps, "
          f"unsafe {summary['unsafe_pct']:.1f} %, collision {summary['collision_pct']:.1f} %, "
          f"mean travel time {summary['mean_travel_time']:.2f} s")
    if args.json:
        write_json(args.json, summary)
    return 0


def _add_generate(sub) -> None:
    from train.generate import DEFAULT_SEED

    gen = sub.add_parser("generate", help="generate a dataset of episodes for the AIS model (resumable)")
    gen.add_argument("--strategy", required=True, choices=["safe", "exploratory"],
                     help="safe: MPC against an online IRL estimate; exploratory: the CAV as a random IRL driver")
    gen.add_argument("--episodes", type=int, default=2000, help="number of episodes (default: 2000)")
    gen.add_argument("--seed", type=int, default=DEFAULT_SEED, help=f"episode e is reset(seed=SEED + e) (default: {DEFAULT_SEED})")
    gen.add_argument("--workers", type=int, default=1, help="processes; the result does not depend on it (default: 1)")
    gen.add_argument("--out", required=True, help="dataset directory; an unfinished one with the same options resumes")
    gen.add_argument("--chunk-size", type=int, default=100, help="episodes per chunk file (default: 100)")
    gen.add_argument("--rho", type=float, default=1.0, help="look-ahead of the safe strategy's MPC, s (default: 1.0)")
    for name, unit in (("log10-w1", ""), ("log10-w2", ""), ("v-ref", " (m/s)")):
        gen.add_argument(f"--{name}", nargs=2, type=float, metavar=("LOW", "HIGH"),
                         help=f"range of the HDV drivers' {name.replace('-', '_')}{unit}")
    for name, unit in (("z1", "m"), ("v1", "m/s"), ("z2", "m"), ("v2", "m/s")):
        gen.add_argument(f"--{name}", dest=f"init_{name}", nargs=2, type=float, metavar=("LOW", "HIGH"),
                         help=f"range of the initial {name} ({unit})")
    gen.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    gen.set_defaults(run=_generate)


def _train_ais(args: argparse.Namespace) -> int:
    from train.ais_training import train_from_dataset

    s = train_from_dataset(args.dataset, args.preset, args.out, epochs=args.epochs, seed=args.seed,
                           condition_on_plan=args.condition_on_plan, patience=args.patience, log_dir=args.tensorboard,
                           horizon=args.horizon)
    print(f"{args.preset} AIS model ({s['parameters']} parameters) on {s['strategy']} data: {s['epochs']} epochs in "
          f"{s['train_seconds']:.0f} s; validation RMSE {s['best_val_rmse']:.4f} m, test RMSE {s['test_rmse']:.4f} m")
    print(f"checkpoint: {args.out}")
    return 0


def _evaluate_ais(args: argparse.Namespace) -> int:
    from evaluate.ais_eval import evaluate_ais
    from evaluate.io import write_json

    r = evaluate_ais(args.model, args.dataset, args.figure, floor_samples=args.floor_samples)
    print(f"{r['model']} ({r['preset']}) on {r['dataset']}, {r['split']}: {r['episodes']} episodes, RMSE {r['rmse']:.4f} m")
    print("  per horizon step (m): " + " ".join(f"{x:.3f}" for x in r["rmse_per_step"]))
    print(f"  without the predictions at t = 0 (no HDV action seen yet): {r['rmse_after_first_step']:.4f} m")
    print("  of the predictions made at t = 0, 1, 2, ... steps (m): " + " ".join(f"{x:.3f}" for x in r["rmse_per_time"][:8]))
    if args.floor_samples:
        print(f"  floor, a predictor perfect but at t = 0 ({args.floor_samples} drivers an episode): {r['rmse_floor']:.4f} m")
    if args.figure:
        print(f"figure: {args.figure}")
    if args.json:
        write_json(args.json, r)
    return 0


def _add_ais(sub) -> None:
    from agents.shipped import AIS_MODELS

    tr = sub.add_parser("train-ais", help="train the AIS world model on a generated dataset")
    tr.add_argument("--dataset", required=True, help="dataset directory (merge-ramp generate)")
    tr.add_argument("--preset", default="paper", choices=["paper", "default"], help="model sizes (default: paper)")
    tr.add_argument("--out", required=True, help="checkpoint path (.pt)")
    tr.add_argument("--epochs", type=int, default=300, help="most epochs; early stopping on validation RMSE (default: 300)")
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--patience", type=int, default=30, help="epochs without a better validation RMSE before stopping (default: 30)")
    tr.add_argument("--condition-on-plan", action="store_true",
                    help="give the decoder the CAV's H planned actions instead of its first one")
    tr.add_argument("--tensorboard", metavar="DIR", help="write TensorBoard logs to DIR (needs tensorboard)")
    tr.add_argument("--horizon", type=int, help="predicted steps H, for an MPC of that horizon (default: the preset's 10)")
    tr.set_defaults(run=_train_ais)
    ev = sub.add_parser("evaluate-ais", help="RMSE of an AIS model's HDV predictions on held-out episodes")
    ev.add_argument("--model", required=True, help=f"checkpoint path, or a shipped model: {', '.join(sorted(AIS_MODELS))}")
    ev.add_argument("--dataset", required=True, help="dataset directory")
    ev.add_argument("--figure", default="ais_predictions.png", help="Fig. 3-style figure (default: ais_predictions.png)")
    ev.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    ev.add_argument("--floor-samples", type=int, default=0, metavar="K",
                    help="also the RMSE floor set by the first step, from K drivers an episode (0: skip; 32 is enough)")
    ev.set_defaults(run=_evaluate_ais)


def _train_sb3(args: argparse.Namespace) -> int:
    from train.sb3_training import train_sb3

    s = train_sb3(args.algo, args.timesteps, args.n_envs, args.seed, args.out, tensorboard=args.tensorboard,
                  eval_every=args.eval_every)
    last = s["curve"][-1] if s["curve"] else {}
    print(f"{args.algo.upper()}: {args.timesteps} steps in {s['train_seconds']:.0f} s; last evaluation: "
          f"return {last.get('mean_return', float('nan')):.1f}, unsafe {last.get('unsafe_pct', float('nan')):.0f} %")
    print(f"model: {args.out}/model.zip, learning curve: {args.out}/curve.png")
    return 0


def _add_sb3(sub) -> None:
    sb = sub.add_parser("train-sb3", help="train a stable-baselines3 PPO or SAC baseline on MergeRamp-v0")
    sb.add_argument("--algo", required=True, choices=["ppo", "sac"])
    sb.add_argument("--timesteps", type=int, default=300_000, help="env steps (default: 300000)")
    sb.add_argument("--n-envs", type=int, default=8, help="parallel envs (default: 8)")
    sb.add_argument("--seed", type=int, default=0)
    sb.add_argument("--out", required=True, help="output directory (model.zip, vecnormalize.pkl, curve.png, checkpoints)")
    sb.add_argument("--eval-every", type=int, default=20_000, help="steps between evaluations and checkpoints")
    sb.add_argument("--tensorboard", action="store_true", help="write TensorBoard logs under OUT/tb (needs tensorboard)")
    sb.set_defaults(run=_train_sb3)


def _benchmark(args: argparse.Namespace) -> int:
    from evaluate.benchmark import benchmark, markdown_table
    from evaluate.io import write_json

    summary = benchmark(args.agents, args.rho, args.episodes, args.seed, args.workers, args.out, check_ipopt=args.check_ipopt,
                        backend=args.backend, ray_address=args.ray_address)
    print(markdown_table(summary["rows"]))
    check = summary.get("ipopt_check")
    if check and "skipped" not in check:
        print(f"IPOPT loop on {check['episodes']} episodes of {check['agent']} rho={check['rho']}: "
              f"{check['same_outcomes']}/{check['episodes']} same outcomes, {check['speed_ratio']:.1f}x slower than the batched path")
    print(f"{args.episodes} episodes a row in {summary['seconds']:.0f} s; table, records and figures in {args.out}/")
    if args.json:
        write_json(args.json, summary)
    return 0


def _add_benchmark(sub) -> None:
    from evaluate.benchmark import DEFAULT_AGENTS

    b = sub.add_parser("benchmark", help="every agent on common episodes: the paper's Table I and more")
    b.add_argument("--agents", nargs="+", default=list(DEFAULT_AGENTS), help="registered agents (default: all rows)")
    b.add_argument("--rho", nargs="+", type=float, default=[0.6, 0.8, 1.0], help="rho of the MPC agents (default: 0.6 0.8 1.0)")
    b.add_argument("--episodes", type=int, default=100, help="episodes a row (default: 100; the paper used 5000)")
    b.add_argument("--seed", type=int, default=0, help="episode i is reset(seed=SEED + i) (default: 0)")
    b.add_argument("--workers", type=int, default=1,
                   help="processes, or CPUs of a local Ray instance; the table does not depend on it (default: 1)")
    b.add_argument("--backend", choices=["process", "ray"], default="process",
                   help="run chunks in a local process pool or as Ray tasks (the ray extra); same table (default: process)")
    b.add_argument("--ray-address", metavar="ADDRESS",
                   help="with --backend ray, a running Ray cluster (e.g. auto, or ray://HOST:10001); default: start a local one")
    b.add_argument("--out", default="benchmark", help="output directory; a rerun resumes it (default: benchmark)")
    b.add_argument("--check-ipopt", type=int, default=0, metavar="N",
                   help="also run N episodes of the first MPC row through the per-episode IPOPT loop and compare")
    b.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    b.set_defaults(run=_benchmark)


def _ngsim(args: argparse.Namespace) -> int:
    from evaluate.io import write_json
    from evaluate.ngsim_validation import validate_ngsim
    from train.ngsim_fixture import fixture_files

    args.data = args.data or fixture_files()
    s = validate_ngsim(args.data, args.out, epochs=args.epochs, patience=args.patience, seed=args.seed,
                       location=None if args.location == "all" else args.location, ramp_lane=args.ramp_lane,
                       target_lane=args.target_lane)
    t, b = s["test"], s["baseline"]
    r = s["report"]
    print(f"{s['mergers']} mergers in {len(args.data)} file(s) ({r['rows_read']} rows, {r['duplicates_dropped']} duplicates "
          f"dropped; of {r['candidates']} tracks from the ramp lane to the target lane, {r['without_neighbours']} had no lead "
          f"or lag and {r['too_short']} too few common frames); split {s['split']}")
    print(f"test RMSE: lateral {t['rmse_lateral']:.3f} m (train-mean baseline {b['rmse_lateral_train_mean']:.3f}), "
          f"longitudinal {t['rmse_longitudinal']:.3f} m (constant velocity {b['rmse_longitudinal_constant_velocity']:.3f})")
    for v in t["vehicles"]:
        print(f"  vehicle {v['ramp_id']} ({v['frames']} frames): lateral {v['rmse_lateral']:.3f} m, "
              f"longitudinal {v['rmse_longitudinal']:.3f} m")
    print(f"model, mergers.csv, ngsim_predictions.png and summary.json in {args.out}/")
    if args.json:
        write_json(args.json, s)
    return 0


def _add_ngsim(sub) -> None:
    n = sub.add_parser("ngsim", help="train and score the AIS model on NGSIM I-80 merging vehicles (the paper's Fig. 2)")
    n.add_argument("--data", action="append", metavar="FILE",
                   help="a raw NGSIM trajectories-*.txt file or the NGSIM CSV; repeat for several "
                        "(default: the shipped synthetic fixture, in raw form)")
    n.add_argument("--out", default="ngsim", help="output directory (default: ngsim)")
    n.add_argument("--location", default="i-80", help="CSV rows of this Location only, or 'all' (default: i-80)")
    n.add_argument("--ramp-lane", type=int, default=7, help="Lane_ID of the on-ramp (default: 7, I-80's)")
    n.add_argument("--target-lane", type=int, default=6, help="Lane_ID the ramp merges into (default: 6, I-80's)")
    n.add_argument("--epochs", type=int, default=300, help="most epochs; early stopping on validation RMSE (default: 300)")
    n.add_argument("--patience", type=int, default=30, help="epochs without a better validation RMSE before stopping (default: 30)")
    n.add_argument("--seed", type=int, default=0, help="the vehicle split and the training (default: 0)")
    n.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    n.set_defaults(run=_ngsim)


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
    sim.add_argument("--rho", type=float, help="an MPC agent's look-ahead rho, s (default: 1.0)")
    sim.add_argument("--horizon", type=int, help="an MPC agent's horizon, steps (default: 10; an AIS agent's: its model's)")
    sim.add_argument("--model", help="an AIS agent's model: a shipped name (e.g. safe-h20) or a checkpoint")
    sim.add_argument("--figure", default="simulate.png", help="figure path (default: simulate.png)")
    sim.add_argument("--json", metavar="PATH", help="also write the metrics as JSON")
    sim.set_defaults(run=_simulate)
    _add_generate(sub)
    _add_ais(sub)
    _add_sb3(sub)
    _add_benchmark(sub)
    _add_ngsim(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``merge-ramp`` console script."""
    args = build_parser().parse_args(argv)
    allocator.keep_freed_memory()
    try:
        return args.run(args)
    except ValueError as err:  # invalid input named by the library: report it without a traceback
        print(f"merge-ramp {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
