"""The safety shield's trade-off: unsafe episodes against travel time as its window grows.

    python benchmarks/shield_tradeoff.py [--agent mpc-oracle] [--windows 10 15 20 25 30] [--episodes 1000]
        [--rho 0.6] [--figure PATH] [--json PATH]

Runs ``--agent`` on seeds ``0..episodes-1`` plain at H = 10, plain at H = 20, and shielded with
each window (steps), and prints unsafe count, collisions, mean travel time and energy for each;
``--figure`` draws unsafe count against travel time with every point labelled.
"""

from __future__ import annotations

import argparse

from agents.shield import ShieldConfig
from evaluate.closed_loop import evaluate_agent
from train.jobs.files import save_figure, write_json


def point(label: str, agent: str, episodes: int, window: int | None = None, **options) -> dict:
    """Closed-loop figures of ``agent`` on seeds ``0..episodes-1``, shielded with ``window`` if given."""
    if window is not None:
        options["shield"] = ShieldConfig(window=window)
    r = evaluate_agent(agent, episodes, **options)
    return {
        "label": label,
        "window": window,
        "unsafe": len(r["unsafe_episodes"]),
        "collisions": round(r["collision_pct"] * episodes / 100),
        "unfinished": episodes - r["finished"],
        "travel_time": r["mean_travel_time"],
        "energy": r["mean_energy"],
    }


def figure(points: list[dict], title: str):
    """Travel time (left) and unsafe and unfinished episodes (right) against the shield's window,
    the plain MPC at H = 10 and H = 20 as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shielded = [p for p in points if p.get("window") is not None]
    plain = [p for p in points if p.get("window") is None]
    w = [p["window"] for p in shielded]
    fig, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    left.plot(w, [p["travel_time"] for p in shielded], "o-", color="C0", label="shielded, H = 10")
    right.plot(w, [p["unsafe"] for p in shielded], "o-", color="C3", label="unsafe, shielded")
    right.plot(w, [p["unfinished"] for p in shielded], "s--", color="C1", label="unfinished (40 s), shielded")
    for p, style in zip(plain, (":", "--")):
        left.axhline(p["travel_time"], color="grey", ls=style, label=f"plain MPC, {p['label']}")
        right.axhline(p["unsafe"], color="grey", ls=style, label=f"unsafe, plain MPC {p['label']}")
    left.set_ylabel("mean travel time (s)")
    right.set_ylabel("episodes")
    for ax in (left, right):
        ax.set_xlabel("shield window W (steps of 0.2 s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agent", default="mpc-oracle")
    parser.add_argument("--windows", nargs="+", type=int, default=[10, 15, 20, 25, 30])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--rho", type=float, default=0.6)
    parser.add_argument("--figure")
    parser.add_argument("--json")
    args = parser.parse_args()
    points = [
        point("H = 10", args.agent, args.episodes, rho=args.rho),
        point("H = 20", args.agent, args.episodes, rho=args.rho, horizon=20),
    ]
    for w in args.windows:
        points.append(point(f"shield W = {w}", args.agent, args.episodes, window=w, rho=args.rho))
    print(f"{args.agent}, {args.episodes} episodes at rho = {args.rho}")
    print(f"{'':<16} {'unsafe':>7} {'collisions':>11} {'unfinished':>11} {'travel (s)':>11} {'energy':>8}")
    for p in points:
        print(
            f"{p['label']:<16} {p['unsafe']:>7} {p['collisions']:>11} {p['unfinished']:>11} "
            f"{p['travel_time']:>11.3f} {p['energy']:>8.2f}"
        )
    if args.figure:
        save_figure(figure(points, f"{args.agent}, rho = {args.rho}, {args.episodes} episodes"), args.figure)
    if args.json:
        write_json(args.json, {"agent": args.agent, "rho": args.rho, "episodes": args.episodes, "points": points})


if __name__ == "__main__":
    main()
