"""What the safety shield costs: an MPC agent's closed loop with and without it, side by side.

    python benchmarks/shield_cost.py [--agents mpc-oracle impc-ais-safe] [--episodes 500] [--rho 0.6]

Each agent runs the same seeded episodes (a vector env of 250) plain and as ``NAME-shielded``,
alternately, ``--repeats`` times; the ratio of the best wall times is printed with the unsafe
counts and mean travel times, so that the cost is read beside what it buys.
"""

from __future__ import annotations

import argparse

import numpy as np

from evaluate.closed_loop import evaluate_agent


def closed_loop(agent: str, episodes: int, rho: float) -> dict:
    """:func:`evaluate.closed_loop.evaluate_agent` of ``agent`` on seeds ``0..episodes-1``."""
    return evaluate_agent(agent, episodes, rho=rho)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", nargs="+", default=["mpc-oracle", "impc-ais-safe"])
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--rho", type=float, default=0.6)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    print(f"{args.episodes} episodes at rho = {args.rho}, best of {args.repeats}")
    print(f"{'agent':<24} {'s plain':>8} {'s shielded':>11} {'ratio':>6} {'unsafe':>9} {'travel (s)':>13}")
    for agent in args.agents:
        best = {"": np.inf, "-shielded": np.inf}
        runs = {}
        for _ in range(args.repeats):
            for suffix in best:
                runs[suffix] = closed_loop(agent + suffix, args.episodes, args.rho)
                best[suffix] = min(best[suffix], runs[suffix]["seconds"])
        unsafe = [len(runs[s]["unsafe_episodes"]) for s in best]
        travel = [runs[s]["mean_travel_time"] for s in best]
        print(
            f"{agent:<24} {best['']:>8.1f} {best['-shielded']:>11.1f} {best['-shielded'] / best['']:>6.2f} "
            f"{unsafe[0]:>4} / {unsafe[1]:<3} {travel[0]:>6.2f} / {travel[1]:.2f}"
        )


if __name__ == "__main__":
    main()
