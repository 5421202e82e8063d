"""The ``merge-ramp`` command line.

Every sub-command prints a human-readable summary and, with ``--json PATH``, writes the same
figures as JSON (atomically).  Outputs are checked before any work starts; an error is one line
on stderr with exit status 2 (``--debug`` shows the traceback); Ctrl-C or SIGTERM stops a long
job at once, keeps what it finished, and exits with status 130.
"""

from __future__ import annotations

import argparse
import math
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

import gymnasium as gym
from gymnasium.wrappers import RenderCollection

from agents import agent_spec, available_agents, benchmark_agents, load_agent
from agents.mpc_problem import MAX_HORIZON, RHO_RANGE
from agents.shipped import AIS_MODELS
from evaluate.benchmark import DRIVERS as BENCHMARK_DRIVERS
from evaluate.benchmark import ENVS as BENCHMARK_ENVS
from evaluate.benchmark import benchmark
from evaluate.closed_loop import closed_loop
from evaluate.falsify import falsify
from evaluate.plots import episode_figure
from evaluate.report import markdown_table
from evaluate.traffic_benchmark import traffic_benchmark
from merge_env import __version__
from merge_env.driver import PRESETS, W3, preset
from merge_env.registration import TRAFFIC_ENV_ID
from train.families import driver_setting as family_setting
from train.generate import DEFAULT_SEED, STRATEGIES, GenerationSpec, generate
from train.jobs import allocator
from train.jobs.executor import BACKENDS, available_cpus, stop_on_signals
from train.jobs.files import save_animation, save_figure, write_json
from train.jobs.outputs import OutputDir, check_output_file
from train.jobs.threads import DEFAULT_THREADS, use_threads
from train.ngsim.fixture import fixture_files
from train.ngsim.format import NGSIM_LOCATIONS
from train.rollouts import run_episode

INTERRUPTED = 130
DESCRIPTION = (
    "merge-ramp: a CAV merging with human drivers. Each command prints a summary, and with --json PATH "
    "writes it as JSON; an error is one line with exit status 2 (--debug shows the traceback); Ctrl-C "
    "stops a long job and keeps what it finished (benchmark, generate, falsify and train-ais resume on a rerun)."
)
RHO_HELP = (
    f"the MPC's look-ahead rho, s, in [{RHO_RANGE[0]:g}, {RHO_RANGE[1]:g}]: its conflict term measures each "
    "vehicle's distance to the conflict point rho seconds ahead at its current speed"
)


# Upper bounds of the count and size options, far above any run here (the paper's benchmark is
# 5000 episodes a row), so that a typo is refused before it takes the machine's memory; each
# option's help states its range (docs/limits.md).
MAX_SEED = 2**32 - 1  # numpy's and SUMO's seeds
MAX_EPISODES = 100_000
MAX_CHUNK = 10_000
MAX_POPULATION = 1_000
MAX_WORKERS = 1_024
MAX_BENCHMARK_WORKERS = 8  # the default's cap: each worker holds its own torch and kernels (about 0.6 GB)
MAX_ENVS = 10_000
MAX_EPOCHS = 100_000
MAX_TIMESTEPS = 10**9
MAX_LANE = 1_000


# -- argument types: each refuses a bad value with one line -------------------------------------
def int_in(lo: int, hi: int):
    """The argparse type of an integer in ``[lo, hi]``."""

    def parse(text: str) -> int:
        value = _int(text)
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}], got {text}")
        return value

    return parse


episode_count = int_in(1, MAX_EPISODES)
seed_value = int_in(0, MAX_SEED)
SEED_HELP = f"episode i is reset(seed=SEED + i), SEED 0 to {MAX_SEED} (default: 0)"


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def flow(text: str) -> float:
    """A flow, vehicles an hour, in [0, 36000] (the traffic config refuses one too dense for its
    least headway)."""
    value = finite_float(text)
    if not 0.0 <= value <= 36000.0:
        raise argparse.ArgumentTypeError(f"must be a flow in [0, 36000] vehicles an hour, got {text}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text}")
    return value


def rho_value(text: str) -> float:
    value = finite_float(text)
    if not RHO_RANGE[0] <= value <= RHO_RANGE[1]:
        raise argparse.ArgumentTypeError(f"must be in [{RHO_RANGE[0]:g}, {RHO_RANGE[1]:g}] s, got {text}")
    return value


def non_empty(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (its default prints the usage first)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


# -- simulate ------------------------------------------------------------------------------------
def _mpc_options(args: argparse.Namespace) -> dict:
    """The MPC agent options given on the command line (``--rho``, ``--horizon``, ``--model``)."""
    given = {k: v for k, v in (("rho", args.rho), ("horizon", args.horizon), ("model", args.model)) if v is not None}
    spec = agent_spec(args.agent)
    if given and not spec.takes_rho:
        mpc = ", ".join(a for a in available_agents() if agent_spec(a).takes_rho)
        raise ValueError(f"--{'/--'.join(given)}: only for the MPC agents ({mpc}), not {args.agent}")
    if "model" in given and not spec.takes_model:
        raise ValueError(f"--model is for the AIS agents, not {args.agent}")
    return given


def _simulate(args: argparse.Namespace) -> int:
    options = {}
    if args.weights is not None:
        w1, w2, v_ref = args.weights
        options["driver"] = {"w1": w1, "w2": w2, "w3": W3, "v_ref": v_ref}
    elif args.driver in PRESETS:
        options["driver"] = preset(args.driver).to_dict()
    env_id, fields = family_setting(args.driver if args.driver in BENCHMARK_DRIVERS else "irl")
    if args.state is not None:
        options["state"] = tuple(args.state)
    figure = check_output_file(args.figure or Path(args.out) / f"{args.agent}_seed{args.seed}.png", "--figure", True)
    if args.video and Path(args.video).suffix.lower() != ".gif":
        raise ValueError(f"--video {args.video}: the animation is a GIF; give a path ending in .gif")
    video = args.video and check_output_file(args.video, "--video")
    env = gym.make(env_id, config=fields, render_mode="rgb_array" if video else None)
    if video:
        env = RenderCollection(env)  # a frame after the reset and after every step
    agent = load_agent(args.agent, env=env, **_mpc_options(args))
    record = run_episode(env, agent, seed=args.seed, options=options or None)
    if video:
        save_animation(env.render(), video, fps=env.metadata["render_fps"])
    m, d = record.metrics, record.driver
    described = ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}" for k, v in d.items())
    print(f"agent {args.agent}, seed {args.seed}, driver {described}, {len(record.actions)} steps")
    for name, value in m.items():
        print(f"  {name:22s} {value:.4g}" if isinstance(value, float) else f"  {name:22s} {value}")
    title = f"{args.agent} vs {args.driver or 'irl'} driver (seed {args.seed})"
    save_figure(episode_figure(record, env.unwrapped.config, title), figure)
    print(f"figure: {figure}" + (f", animation: {video} ({len(record.actions) + 1} frames)" if video else ""))
    if args.json:
        write_json(
            args.json, {"agent": args.agent, "seed": args.seed, "driver": d, "steps": len(record.actions), "metrics": m}
        )
        print(f"json: {args.json}")
    return 0


def _add_simulate(sub) -> None:
    sim = sub.add_parser("simulate", help="run one episode and plot it (the paper's Fig. 4-5 style)")
    sim.add_argument("--agent", default="idm", choices=available_agents(), help="CAV policy (default: idm)")
    group = sim.add_mutually_exclusive_group()
    group.add_argument(
        "--driver",
        choices=[*sorted(PRESETS), *BENCHMARK_DRIVERS],
        metavar="DRIVER",
        help=f"an IRL preset ({', '.join(sorted(PRESETS))}) or a driver family ({', '.join(BENCHMARK_DRIVERS)}); "
        "default: an IRL driver drawn from the seed",
    )
    group.add_argument(
        "--weights",
        nargs=3,
        type=finite_float,
        metavar=("W1", "W2", "V_REF"),
        help=f"HDV driver weights and desired speed (m/s); w3 = {W3:g}",
    )
    sim.add_argument(
        "--state",
        nargs=4,
        type=finite_float,
        metavar=("Z1", "V1", "Z2", "V2"),
        help="initial state, m and m/s (default: sampled from the seed)",
    )
    sim.add_argument("--seed", type=seed_value, default=0, help=f"episode seed, 0 to {MAX_SEED} (default: 0)")
    sim.add_argument("--rho", type=rho_value, help=RHO_HELP + " (default: 1.0)")
    sim.add_argument(
        "--horizon",
        type=int_in(1, MAX_HORIZON),
        help=f"an MPC agent's horizon, 1 to {MAX_HORIZON} steps (default: 10; an AIS agent's: its model's)",
    )
    sim.add_argument(
        "--model", type=non_empty, help="an AIS agent's model: a shipped name (e.g. safe-h20) or a checkpoint"
    )
    sim.add_argument("--out", default="simulate", help="directory of the figure AGENT_seedSEED.png (default: simulate)")
    sim.add_argument("--figure", help="figure path instead (the format follows its suffix)")
    sim.add_argument("--json", metavar="PATH", help="also write the metrics as JSON")
    sim.add_argument(
        "--video", metavar="PATH", help="also write the episode as a GIF animation, a frame a step, in real time"
    )
    sim.set_defaults(run=_simulate)


# -- generate ------------------------------------------------------------------------------------
def _generate(args: argparse.Namespace) -> int:
    config: dict = {}
    for name in ("init_z1", "init_v1", "init_z2", "init_v2"):
        if getattr(args, name) is not None:
            config[name] = tuple(getattr(args, name))
    distribution = {
        k: tuple(getattr(args, k)) for k in ("log10_w1", "log10_w2", "v_ref") if getattr(args, k) is not None
    }
    if distribution:
        config["driver_distribution"] = distribution
    env = args.env
    if args.driver is not None:
        if distribution and args.driver != "irl":
            raise ValueError(
                "--log10-w1/--log10-w2/--v-ref: the IRL driver's ranges, not the " + args.driver + " driver's"
            )
        if env != BENCHMARK_ENVS[0]:
            raise ValueError("--driver names its env itself (sumo: MergeRampSumo-v0); leave --env out")
        env, fields = family_setting(args.driver)
        config.update(fields)
    _check_backend(args)
    if args.rho is not None and args.strategy != "safe":
        raise ValueError(f"--rho is the safe strategy's MPC look-ahead; the {args.strategy} strategy has no MPC")
    spec = GenerationSpec(
        args.strategy,
        args.episodes,
        seed=args.seed,
        chunk_size=args.chunk_size,
        rho=1.0 if args.rho is None else args.rho,
        config=config,
        env=env,
    )
    s = generate(spec, args.out, workers=args.workers, backend=args.backend, ray_address=args.ray_address)
    print(
        f"{s['strategy']} dataset {s['path']}: {s['episodes']} episodes, {s['steps']} steps, "
        f"unsafe {s['unsafe_pct']:.1f} %, collision {s['collision_pct']:.1f} %, "
        f"mean travel time {s['mean_travel_time']:.2f} s"
    )
    if args.json:
        write_json(args.json, s)
    return 0


def _add_parallel(parser, default: int = 1, default_help: str = "1") -> None:
    parser.add_argument(
        "--workers",
        type=int_in(1, MAX_WORKERS),
        default=default,
        help=f"processes, or CPUs of a local Ray instance, at most {MAX_WORKERS}; the result does not depend on it "
        f"(default: {default_help})",
    )
    parser.add_argument(
        "--backend",
        choices=BACKENDS,
        default="process",
        help="a local process pool or Ray tasks (the ray extra); the same result (default: process)",
    )
    parser.add_argument(
        "--ray-address",
        metavar="ADDRESS",
        help="with --backend ray, a running Ray cluster (e.g. auto, or ray://HOST:10001)",
    )


def _check_backend(args: argparse.Namespace) -> None:
    if args.ray_address is not None and args.backend != "ray":
        raise ValueError("--ray-address is for --backend ray")


def _add_generate(sub) -> None:
    gen = sub.add_parser("generate", help="generate a dataset of episodes for the AIS model (resumable)")
    gen.add_argument(
        "--strategy",
        required=True,
        choices=STRATEGIES,
        help="safe: MPC against an online IRL estimate; exploratory: the CAV as a random IRL driver",
    )
    gen.add_argument(
        "--episodes",
        type=episode_count,
        default=2000,
        help=f"number of episodes, at most {MAX_EPISODES} (default: 2000)",
    )
    gen.add_argument(
        "--driver",
        choices=BENCHMARK_DRIVERS,
        metavar="FAMILY",
        help=f"the HDVs' driver family: {', '.join(BENCHMARK_DRIVERS)} (default: irl; sumo runs MergeRampSumo-v0)",
    )
    gen.add_argument(
        "--env",
        choices=BENCHMARK_ENVS,
        default=BENCHMARK_ENVS[0],
        help="the env: MergeRamp-v0, or MergeRampSumo-v0 with SUMO's human drivers (the sumo extra)",
    )
    gen.add_argument(
        "--seed",
        type=seed_value,
        default=DEFAULT_SEED,
        help=f"episode e is reset(seed=SEED + e), SEED 0 to {MAX_SEED} (default: {DEFAULT_SEED})",
    )
    _add_parallel(gen)
    gen.add_argument("--out", required=True, help="dataset directory; an unfinished one with the same options resumes")
    gen.add_argument(
        "--chunk-size",
        type=int_in(1, MAX_CHUNK),
        default=100,
        help=f"episodes per chunk file, at most {MAX_CHUNK} (default: 100)",
    )
    gen.add_argument("--rho", type=rho_value, help="with --strategy safe, " + RHO_HELP + " (default: 1.0)")
    for name, unit in (("log10-w1", ""), ("log10-w2", ""), ("v-ref", " (m/s)")):
        gen.add_argument(
            f"--{name}",
            nargs=2,
            type=finite_float,
            metavar=("LOW", "HIGH"),
            help=f"range of the HDV drivers' {name.replace('-', '_')}{unit}",
        )
    for name, unit in (("z1", "m"), ("v1", "m/s"), ("z2", "m"), ("v2", "m/s")):
        gen.add_argument(
            f"--{name}",
            dest=f"init_{name}",
            nargs=2,
            type=finite_float,
            metavar=("LOW", "HIGH"),
            help=f"range of the initial {name} ({unit})",
        )
    gen.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    gen.set_defaults(run=_generate)


# -- the AIS model -------------------------------------------------------------------------------
def _train_ais(args: argparse.Namespace) -> int:
    from train.ais_training import check_checkpoint_path, train_from_dataset  # torch

    check_checkpoint_path(args.out)
    s = train_from_dataset(
        args.dataset[0] if len(args.dataset) == 1 else args.dataset,
        args.preset,
        args.out,
        epochs=args.epochs,
        seed=args.seed,
        condition_on_plan=args.condition_on_plan,
        patience=args.patience,
        log_dir=args.tensorboard,
        horizon=args.horizon,
        batch_size=args.batch_size,
        minutes=args.minutes,
    )
    print(
        f"{args.preset} AIS model ({s['parameters']} parameters) on {s['strategy']} data: {s['epochs']} epochs in "
        f"{s['train_seconds']:.0f} s; validation RMSE {s['best_val_rmse']:.4f} m, test RMSE {s['test_rmse']:.4f} m"
    )
    print(f"checkpoint: {args.out}")
    if args.json:
        write_json(args.json, s)
    return 0


def _evaluate_ais(args: argparse.Namespace) -> int:
    from evaluate.ais_eval import evaluate_ais  # torch

    name = Path(args.model).stem if args.model not in AIS_MODELS else args.model
    figure = check_output_file(
        args.figure or Path(args.out) / f"{name}_on_{Path(args.dataset).name}.png", "--figure", True
    )
    r = evaluate_ais(
        args.model, args.dataset, figure, floor=not args.no_floor, particles=args.particles, split=args.split
    )
    left = f"; {r['left_out']} left out: {r['left_out_why']}" if r["left_out"] else ""
    print(
        f"{r['model']} ({r['preset']}) on {r['dataset']} ({r['driver_family']} drivers), {r['split']} split: "
        f"{r['episodes']} episodes the model never saw{left}"
    )
    for name, m in r["metrics"].items():
        print(
            f"  {name:18s} RMSE {m['rmse']:.3f} m, ADE {m['ade']:.3f} m, FDE {m['fde']:.3f} m, "
            f"miss rate (FDE > 2 m) {100 * m['miss_rate_2m']:.1f} %"
        )
    print("  model RMSE per horizon step (m): " + " ".join(f"{x:.3f}" for x in r["rmse_per_step"]))
    if "floor_skipped" in r:
        print(f"  {r['floor_skipped']}")
    if "floor" in r:
        for part, label in (("overall", "all targets"), ("after_first_step", "without t = 0")):
            f = r["floor"][part]
            print(
                f"  {label}: model {f['rmse']:.3f} m, Bayes floor {f['floor']:.3f} m "
                f"(95 % {f['floor_ci95'][0]:.3f}-{f['floor_ci95'][1]:.3f}), "
                f"ratio {f['ratio']:.2f} (95 % {f['ratio_ci95'][0]:.2f}-{f['ratio_ci95'][1]:.2f})"
            )
        print(f"  constant velocity: {r['floor']['constant_velocity']['ratio']:.2f} times the floor")
        steps = r["floor"]["per_episode_step"]
        print(
            "  floor per episode step t = 0, 1, 2, 3, 5, 10 (m): "
            + " ".join(f"{steps['floor'][t]:.3f}" for t in (0, 1, 2, 3, 5, 10) if t < len(steps["floor"]))
        )
        c = r["calibration"]
        print(
            f"  posterior calibration: mean squared error {c['mse']:.4f} m^2, "
            f"mean variance {c['mean_variance']:.4f} m^2"
        )
    print(f"figures: {figure}, {r['figure_by_step']}")
    if args.json:
        write_json(args.json, r)
    return 0


def _add_ais(sub) -> None:
    tr = sub.add_parser("train-ais", help="train the AIS world model on a generated dataset")
    tr.add_argument(
        "--dataset",
        required=True,
        nargs="+",
        metavar="DIR",
        help="dataset directory (merge-ramp generate); several are combined, each keeping its splits",
    )
    tr.add_argument(
        "--preset",
        default="default",
        choices=["paper", "default", "large"],
        help="model sizes: the paper's, the larger default the shipped agents use, or twice the default's "
        "widths (default: default)",
    )
    tr.add_argument("--out", required=True, help="checkpoint path (.pt)")
    tr.add_argument(
        "--epochs",
        type=int_in(1, MAX_EPOCHS),
        default=300,
        help=f"most epochs, at most {MAX_EPOCHS}; early stopping on validation RMSE (default: 300)",
    )
    tr.add_argument(
        "--seed", type=seed_value, default=0, help=f"initial weights and batch order, 0 to {MAX_SEED} (default: 0)"
    )
    tr.add_argument(
        "--patience",
        type=int_in(1, MAX_EPOCHS),
        default=30,
        help="epochs without a better validation RMSE before stopping (default: 30)",
    )
    tr.add_argument(
        "--condition-on-plan",
        action="store_true",
        help="give the decoder the CAV's H planned actions instead of its first one",
    )
    tr.add_argument(
        "--batch-size",
        type=episode_count,
        default=32,
        help=f"episodes per gradient step, at most {MAX_EPISODES} (default: 32)",
    )
    tr.add_argument(
        "--minutes", type=positive_float, help="wall-clock budget; no epoch starts after it (default: no limit)"
    )
    tr.add_argument("--tensorboard", metavar="DIR", help="write TensorBoard logs to DIR (needs tensorboard)")
    tr.add_argument("--json", metavar="PATH", help="also write the training summary as JSON")
    tr.add_argument(
        "--horizon",
        type=int_in(1, MAX_HORIZON),
        help=f"predicted steps H, 1 to {MAX_HORIZON}, for an MPC of that horizon (default: the preset's 10)",
    )
    tr.set_defaults(run=_train_ais)
    ev = sub.add_parser("evaluate-ais", help="RMSE of an AIS model's HDV predictions on held-out episodes")
    ev.add_argument(
        "--model",
        required=True,
        type=non_empty,
        help=f"checkpoint path, or a shipped model: {', '.join(sorted(AIS_MODELS))}",
    )
    ev.add_argument("--dataset", required=True, help="dataset directory")
    ev.add_argument("--out", default="ais-eval", help="directory of the Fig. 3-style figure (default: ais-eval)")
    ev.add_argument("--figure", help="figure path instead")
    ev.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    ev.add_argument(
        "--split",
        choices=["auto", "test", "all"],
        default="auto",
        help="episodes scored: auto (the test split of the model's own training data, else all), test "
        "(episode_index %% 10 == 8) or all (default: auto)",
    )
    ev.add_argument("--no-floor", action="store_true", help="skip the Bayes floor (about a minute per 200 episodes)")
    ev.add_argument(
        "--particles",
        type=int_in(1, MAX_ENVS),
        default=256,
        metavar="K",
        help=f"posterior particles per episode for the floor, at most {MAX_ENVS} (default: 256)",
    )
    ev.set_defaults(run=_evaluate_ais)


# -- stable-baselines3 ---------------------------------------------------------------------------
def _train_sb3(args: argparse.Namespace) -> int:
    from train.sb3_training import train_sb3  # stable-baselines3 and torch

    if args.eval_every > args.timesteps:
        raise ValueError(
            f"--eval-every {args.eval_every} is more than --timesteps {args.timesteps}: no evaluation would run"
        )

    s = train_sb3(
        args.algo,
        args.timesteps,
        args.n_envs,
        args.seed,
        args.out,
        tensorboard=args.tensorboard,
        eval_every=args.eval_every,
        env_id=args.env,
    )
    last = s["curve"][-1] if s["curve"] else {}
    print(
        f"{args.algo.upper()}: {args.timesteps} steps in {s['train_seconds']:.0f} s; last evaluation: "
        f"return {last.get('mean_return', float('nan')):.1f}, unsafe {last.get('unsafe_pct', float('nan')):.0f} %"
    )
    print(f"policy: {args.out}/policy.safetensors, learning curve: {args.out}/curve.png")
    if args.json:
        write_json(args.json, s)
    return 0


def _add_sb3(sub) -> None:
    sb = sub.add_parser("train-sb3", help="train a stable-baselines3 PPO or SAC baseline on MergeRamp-v0")
    sb.add_argument("--algo", required=True, choices=["ppo", "sac"], help="the algorithm: ppo or sac")
    sb.add_argument(
        "--env",
        choices=("MergeRamp-v0", TRAFFIC_ENV_ID),
        default="MergeRamp-v0",
        help="the env: MergeRamp-v0 (default), or MergeRampTraffic-v0's ego at its default flows",
    )
    sb.add_argument(
        "--timesteps",
        type=int_in(1, MAX_TIMESTEPS),
        default=300_000,
        help=f"env steps, at most {MAX_TIMESTEPS} (default: 300000)",
    )
    sb.add_argument(
        "--n-envs", type=int_in(1, MAX_WORKERS), default=8, help=f"parallel envs, at most {MAX_WORKERS} (default: 8)"
    )
    sb.add_argument("--seed", type=seed_value, default=0, help=f"SB3's seed, 0 to {MAX_SEED} (default: 0)")
    sb.add_argument("--out", required=True, help="output directory (the policy, curve.png, SB3 checkpoints)")
    sb.add_argument(
        "--eval-every",
        type=int_in(1, MAX_TIMESTEPS),
        default=20_000,
        help="steps between evaluations and checkpoints (default: 20000)",
    )
    sb.add_argument(
        "--tensorboard", action="store_true", help="write TensorBoard logs under OUT/tb (needs tensorboard)"
    )
    sb.add_argument("--json", metavar="PATH", help="also write the training summary as JSON")
    sb.set_defaults(run=_train_sb3)


# -- benchmark and closed loop -------------------------------------------------------------------
def _benchmark(args: argparse.Namespace) -> int:
    _check_backend(args)
    if args.env == TRAFFIC_ENV_ID:
        return _traffic_benchmark(args)
    traffic_only = [a for a in args.agents or [] if agent_spec(a).traffic]
    if traffic_only:
        raise ValueError(f"{traffic_only} drive {TRAFFIC_ENV_ID}'s ego only: add --env {TRAFFIC_ENV_ID}")
    summary = benchmark(
        args.agents,
        args.rho,
        args.episodes,
        args.seed,
        args.workers,
        args.out,
        check_ipopt=args.check_ipopt,
        backend=args.backend,
        ray_address=args.ray_address,
        env=args.env,
        drivers=args.drivers,
    )
    if args.drivers:
        print((Path(args.out) / "table.md").read_text())
    else:
        print(markdown_table(summary["rows"], paper_column=summary["env"] == BENCHMARK_ENVS[0]))
    check = summary.get("ipopt_check")
    if check and "skipped" not in check:
        print(
            f"IPOPT loop on {check['episodes']} episodes of {check['agent']} rho={check['rho']}: "
            f"{check['same_outcomes']}/{check['episodes']} same outcomes, "
            f"{check['speed_ratio']:.1f}x slower than the batched path"
        )
    print(f"{args.episodes} episodes a row in {summary['seconds']:.0f} s; table, records and figures in {args.out}/")
    if args.json:
        write_json(args.json, summary)
    return 0


TRAFFIC_BENCHMARK_AGENTS = (
    "idm",
    "idm-yielding",
    "mpc-cv",
    "mpc-cv-traffic",
    "mpc-cv-traffic-guarded",
    "impc-ais-safe",
    "impc-ais-traffic",
    "mpc-bayes-traffic",
    "impc-ais-robust",
    "ppo-traffic",
)


def _traffic_benchmark(args: argparse.Namespace) -> int:
    if args.drivers or args.check_ipopt or args.backend != "process":
        raise ValueError("MergeRampTraffic-v0's benchmark takes neither --drivers, --check-ipopt nor --backend ray")
    agents = args.agents or list(TRAFFIC_BENCHMARK_AGENTS)
    summary = traffic_benchmark(
        agents, args.rho, args.q_ramp, args.episodes, args.seed, args.workers, args.out, q_main=args.q_main
    )
    print((Path(args.out) / "table.md").read_text())
    print(f"{args.episodes} episodes a row in {summary['seconds']:.0f} s; table and figure in {args.out}/")
    if args.json:
        write_json(args.json, summary)
    return 0


def _add_benchmark(sub) -> None:
    b = sub.add_parser("benchmark", help="every agent on common episodes: the paper's Table I and more")
    b.add_argument(
        "--agents",
        nargs="+",
        choices=available_agents(include_traffic=True),
        metavar="AGENT",
        help=f"registered agents (default: {' '.join(benchmark_agents())}; in MergeRampSumo-v0 less mpc-oracle; "
        f"in {TRAFFIC_ENV_ID}: {' '.join(TRAFFIC_BENCHMARK_AGENTS)})",
    )
    b.add_argument(
        "--env",
        choices=(*BENCHMARK_ENVS, TRAFFIC_ENV_ID),
        default=BENCHMARK_ENVS[0],
        help="the env: MergeRamp-v0, MergeRampSumo-v0 with SUMO's human drivers (the sumo extra), or "
        "MergeRampTraffic-v0 with streams of vehicles (a row per agent and --q-ramp)",
    )
    b.add_argument(
        "--q-ramp",
        nargs="+",
        type=flow,
        default=[300.0, 600.0, 900.0],
        help="MergeRampTraffic-v0: the ramp flows swept, vehicles an hour (default: 300 600 900)",
    )
    b.add_argument(
        "--q-main",
        type=flow,
        default=1200.0,
        help="MergeRampTraffic-v0: the main road's flow, vehicles an hour (default: 1200)",
    )
    b.add_argument(
        "--drivers",
        nargs="+",
        choices=BENCHMARK_DRIVERS,
        metavar="FAMILY",
        help=f"run every agent against each human-driver family ({', '.join(BENCHMARK_DRIVERS)}; sumo needs the "
        "sumo extra) and report one table with a block per family and a heat map of safe %%",
    )
    b.add_argument(
        "--rho",
        nargs="+",
        type=rho_value,
        default=[0.6, 0.8, 1.0],
        help=RHO_HELP + "; a row per value for the MPC agents (default: 0.6 0.8 1.0)",
    )
    b.add_argument(
        "--episodes",
        type=episode_count,
        default=100,
        help=f"episodes a row, at most {MAX_EPISODES} (default: 100; the paper used 5000)",
    )
    b.add_argument("--seed", type=seed_value, default=0, help=SEED_HELP)
    workers = min(available_cpus(), MAX_BENCHMARK_WORKERS)
    _add_parallel(b, workers, f"the CPUs available, at most {MAX_BENCHMARK_WORKERS}: {workers} here")
    b.add_argument("--out", default="benchmark", help="output directory; a rerun resumes it (default: benchmark)")
    b.add_argument(
        "--check-ipopt",
        type=int_in(0, MAX_EPISODES),
        default=0,
        metavar="N",
        help="also run N episodes of the first MPC row through the per-episode IPOPT loop and compare "
        "(an MPC agent among --agents; default: 0)",
    )
    b.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    b.set_defaults(run=_benchmark)


def _closed_loop(args: argparse.Namespace) -> int:
    if args.model is not None and not any(agent_spec(a).takes_model for a in args.agents):
        raise ValueError("--model is for the AIS agents, and none is among --agents")
    given = [f"--{k}" for k in ("solver", "horizon") if getattr(args, k) is not None]
    if given and not any(agent_spec(a).takes_rho for a in args.agents):
        raise ValueError(f"{'/'.join(given)}: only for the MPC agents, and none is among --agents")
    others = [a for a in args.agents if not agent_spec(a).takes_rho]
    if others and any(agent_spec(a).takes_rho for a in args.agents):
        print(f"--rho, --solver and --horizon apply to the MPC agents only; {', '.join(others)} run once each")
    result = closed_loop(
        args.agents,
        args.rho,
        args.episodes,
        args.seed,
        args.solver or "auto",
        args.horizon,
        args.model,
        args.n_envs,
        report=lambda line: print(line, flush=True),
    )
    if args.json:
        write_json(args.json, result)
    return 0


def _add_closed_loop(sub) -> None:
    c = sub.add_parser(
        "closed-loop", help="agents on the same seeded episodes, with each unsafe episode's closest approach"
    )
    c.add_argument(
        "--agents",
        nargs="+",
        choices=available_agents(),
        default=["mpc-cv", "mpc-oracle", "idm"],
        metavar="AGENT",
        help="registered agents (default: mpc-cv mpc-oracle idm)",
    )
    c.add_argument("--rho", nargs="+", type=rho_value, default=[0.6, 1.0], help=RHO_HELP + " (default: 0.6 1.0)")
    c.add_argument(
        "--episodes", type=episode_count, default=1000, help=f"episodes a row, at most {MAX_EPISODES} (default: 1000)"
    )
    c.add_argument("--seed", type=seed_value, default=0, help=SEED_HELP)
    c.add_argument(
        "--solver",
        choices=["auto", "ipopt", "sqp", "batched"],
        help="the MPC agents' solver (default: auto, the batched solver, compiled)",
    )
    c.add_argument(
        "--horizon",
        type=int_in(1, MAX_HORIZON),
        help=f"the MPC agents' horizon, 1 to {MAX_HORIZON} steps (default: 10; an AIS agent's: its model's)",
    )
    c.add_argument(
        "--model", type=non_empty, help="the AIS agents' model: a shipped name (e.g. safe-h20) or a checkpoint"
    )
    c.add_argument(
        "--n-envs",
        type=int_in(1, MAX_ENVS),
        default=250,
        help=f"episodes stepped together, at most {MAX_ENVS} (default: 250)",
    )
    c.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    c.set_defaults(run=_closed_loop)


def _falsify(args: argparse.Namespace) -> int:
    out = args.out or Path("falsify") / (args.agent + (f"_vs_{args.driver}" if args.driver else ""))
    used = args.budget // args.population * args.population
    if used != args.budget:
        print(
            f"--budget {args.budget} runs {used} episodes: {args.budget // args.population} whole generations of "
            f"--population {args.population}"
        )
    s = falsify(
        args.agent,
        args.rho,
        args.budget,
        args.seed,
        out,
        args.population,
        random_budget=args.random_budget,
        env=args.env,
        driver=args.driver,
    )
    print(f"{s['agent']} against {s['driver']} drivers")
    for name, label in (("cma", "CMA-ES"), ("random", "random sampling")):
        r = s[name]
        if not r["episodes"]:
            continue
        first = r["episodes_to_first_unsafe"]
        found = f"the first after {first} episodes" if first else "none within the budget"
        print(
            f"{label:16s} smallest min_conflict_distance {r['best_distance']:.3f} m; "
            f"{_count(r['unsafe_found'], 'unsafe episode')} of {r['episodes']} ({found}); "
            f"{_count(r['collisions_found'], 'collision')}, {r['cav_responsible_found']} unsafe by the CAV's doing"
        )
    w = s["worst"][0]
    print(
        f"worst episode: reset(seed={w['seed']}, options={w['options']}) -> "
        f"{w['metrics']['min_conflict_distance']:.3f} m, {w['metrics']['order']}"
    )
    print(f"summary.json, evaluations.json, progress.png and worst_episode.png in {out}/")
    if args.json:
        write_json(args.json, s)
    return 0


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}" + ("" if n == 1 else "s")


def _add_falsify(sub) -> None:
    f = sub.add_parser("falsify", help="search the benchmark's initial states and drivers for an agent's worst episode")
    f.add_argument("--agent", required=True, choices=available_agents(), metavar="AGENT", help="a registered agent")
    f.add_argument(
        "--driver",
        choices=BENCHMARK_DRIVERS,
        metavar="FAMILY",
        help=f"the human-driver family whose parameters are searched: {', '.join(BENCHMARK_DRIVERS)} "
        "(default: irl; for replay, which log and its time offset; sumo runs MergeRampSumo-v0)",
    )
    f.add_argument("--rho", type=rho_value, help="for an MPC agent, " + RHO_HELP + " (default: 1.0)")
    f.add_argument(
        "--budget",
        type=episode_count,
        default=2000,
        help=f"episodes the search may run, at most {MAX_EPISODES} (default: 2000)",
    )
    f.add_argument(
        "--population",
        type=int_in(2, MAX_POPULATION),
        default=32,
        help=f"episodes a CMA-ES generation, 2 to {MAX_POPULATION} (default: 32)",
    )
    f.add_argument(
        "--random-budget",
        type=int_in(0, MAX_EPISODES),
        help="episodes of the random-sampling baseline run beside it; 0 runs none (default: the budget)",
    )
    f.add_argument("--seed", type=seed_value, default=0, help=f"the search's seed, 0 to {MAX_SEED} (default: 0)")
    f.add_argument(
        "--env",
        choices=BENCHMARK_ENVS,
        default=BENCHMARK_ENVS[0],
        help="the env searched, whose HDV's numbers are searched over (default: MergeRamp-v0)",
    )
    f.add_argument(
        "--out",
        help="output directory; a rerun resumes it, and another search's is refused "
        "(default: falsify/AGENT, or falsify/AGENT_vs_FAMILY with --driver)",
    )
    f.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    f.set_defaults(run=_falsify)


# -- NGSIM ---------------------------------------------------------------------------------------
def _ngsim(args: argparse.Namespace) -> int:
    from evaluate.ngsim_validation import validate_ngsim  # torch

    OutputDir(args.out, "ngsim")  # checked before the data is read
    data = args.data or fixture_files()
    s = validate_ngsim(
        data,
        args.out,
        epochs=args.epochs,
        patience=args.patience,
        seed=args.seed,
        location=None if args.location == "all" else args.location,
        ramp_lane=args.ramp_lane,
        target_lane=args.target_lane,
    )
    t, b, r = s["test"], s["baseline"], s["report"]
    print(
        f"{s['mergers']} mergers in {len(data)} file(s) ({r['rows_read']} rows, {r['duplicates_dropped']} duplicates "
        f"dropped; of {r['candidates']} tracks from the ramp lane to the target lane, {r['without_neighbours']} had no "
        f"lead or lag and {r['too_short']} too few common frames); split {s['split']}"
    )
    print(
        f"test RMSE: lateral {t['rmse_lateral']:.3f} m (train-mean baseline {b['rmse_lateral_train_mean']:.3f}), "
        f"longitudinal {t['rmse_longitudinal']:.3f} m "
        f"(constant velocity {b['rmse_longitudinal_constant_velocity']:.3f})"
    )
    for v in t["vehicles"]:
        print(
            f"  vehicle {v['ramp_id']} ({v['frames']} frames): lateral {v['rmse_lateral']:.3f} m, "
            f"longitudinal {v['rmse_longitudinal']:.3f} m"
        )
    print(f"model, mergers.csv, ngsim_predictions.png and summary.json in {args.out}/")
    if args.json:
        write_json(args.json, s)
    return 0


def _add_ngsim(sub) -> None:
    n = sub.add_parser(
        "ngsim", help="train and score the AIS model on NGSIM I-80 merging vehicles (the paper's Fig. 2)"
    )
    n.add_argument(
        "--data",
        action="append",
        metavar="FILE",
        help="a raw NGSIM trajectories-*.txt file or the NGSIM CSV; repeat for several "
        "(default: the shipped synthetic fixture, in raw form)",
    )
    n.add_argument("--out", default="ngsim", help="output directory (default: ngsim)")
    n.add_argument(
        "--location",
        default="i-80",
        choices=[*NGSIM_LOCATIONS, "all"],
        help="CSV rows of this Location only, or all (default: i-80)",
    )
    n.add_argument(
        "--ramp-lane", type=int_in(0, MAX_LANE), default=7, help="Lane_ID of the on-ramp (default: 7, I-80's)"
    )
    n.add_argument(
        "--target-lane", type=int_in(0, MAX_LANE), default=6, help="Lane_ID the ramp merges into (default: 6, I-80's)"
    )
    n.add_argument(
        "--epochs",
        type=int_in(1, MAX_EPOCHS),
        default=300,
        help=f"most epochs, at most {MAX_EPOCHS}; early stopping on validation RMSE (default: 300)",
    )
    n.add_argument(
        "--patience",
        type=int_in(1, MAX_EPOCHS),
        default=30,
        help="epochs without a better validation RMSE before stopping (default: 30)",
    )
    n.add_argument(
        "--seed", type=seed_value, default=0, help=f"the vehicle split and the training, 0 to {MAX_SEED} (default: 0)"
    )
    n.add_argument("--json", metavar="PATH", help="also write the summary as JSON")
    n.set_defaults(run=_ngsim)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="merge-ramp", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"merge-ramp {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error")
    parser.add_argument(
        "--threads",
        type=int_in(1, MAX_WORKERS),
        default=DEFAULT_THREADS,
        help=f"torch's and the compiled MPC solver's threads in this process (default: {DEFAULT_THREADS}: the "
        "models are small, and more threads slow them on a busy machine; see docs/performance.md)",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for add in (
        _add_simulate,
        _add_generate,
        _add_ais,
        _add_sb3,
        _add_benchmark,
        _add_closed_loop,
        _add_falsify,
        _add_ngsim,
    ):
        add(sub)
    for command in sub.choices.values():
        command.set_defaults(parser=command)  # so an unknown option is reported with its command's help
    return parser


def _check_file_options(args: argparse.Namespace) -> None:
    """Refuse, before any work, a ``--json`` or ``--figure`` path that cannot be written."""
    for option in ("json", "figure"):
        if getattr(args, option, None):
            check_output_file(getattr(args, option), f"--{option}", figure=option == "figure")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``merge-ramp`` console script."""
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:
        args.parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    allocator.keep_freed_memory()
    use_threads(args.threads)
    prog = f"merge-ramp {args.command}"
    try:
        _check_file_options(args)
        with stop_on_signals():
            return args.run(args)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; rerun the same command to resume", file=sys.stderr)
        return INTERRUPTED
    except Exception as err:  # one line for the user; --debug for the traceback
        if args.debug:
            traceback.print_exc()
        named = isinstance(err, ValueError)  # the library's errors name what is wrong
        text = str(err) if named else f"{type(err).__name__}: {err}"
        hint = "" if args.debug or named else " (rerun with --debug for the traceback)"
        print(f"{prog}: error: {text.splitlines()[0] if text else type(err).__name__}{hint}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
