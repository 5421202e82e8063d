"""How well IRL recovers synthetic drivers: the figures of the IRL issue.

    python -m train.irl_recovery [--drivers 100] [--seed 0] [--json out.json]

Each of ``--drivers`` drivers, drawn from the default distribution, is observed for one 40 s
episode against a CAV that keeps its speed (it never yields); the episode runs past the usual
exit so that it lasts the full 40 s, unless the two collide.  Offline maximum-entropy IRL then
estimates ``(w1, w2, v_ref)`` from the HDV's states and actions alone.  Reported: the median and
90th percentile of ``|log10 w_hat - log10 w|`` and ``|v_ref_hat - v_ref|`` over the drivers where
that parameter is identifiable (and how many were not), and the RMS difference between the
estimated and the true driver's actions on held-out states (those of the other drivers' episodes).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from agents import load_agent
from merge_env.config import make_config
from merge_env.scenario import Scenario
from merge_env.vector_env import MergeRampVectorEnv
from train.irl import MaxEntIRL, Transitions
from train.jobs.files import write_json


def observe_drivers(n: int, seed: int, steps: int = 200):
    """States (n, steps+1, 6), validity (n, steps+1) and true drivers (4, n) of ``n`` episodes."""
    config = make_config(exit_distance=1e4, max_episode_steps=steps)
    env = MergeRampVectorEnv(n, config)
    agent = load_agent("constant-speed", config=config)
    obs, info = env.reset(seed=seed)
    drivers = env.driver_parameters
    states, valid, done = [info["state"]], [np.ones(n, bool)], np.zeros(n, bool)
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(agent.predict(obs)[0])
        states.append(info["state"])
        valid.append(~done)
        done |= terminated | truncated
    return np.stack(states, 1), np.stack(valid, 1), drivers, Scenario(config)


def recovery(n: int = 100, seed: int = 0) -> dict:
    """The recovery figures for ``n`` drivers (see the module's docstring)."""
    states, valid, truth, scenario = observe_drivers(n, seed)
    irl = MaxEntIRL.for_hdv(scenario.config)
    start = time.perf_counter()
    est = irl.fit(Transitions.from_states(states, valid))
    seconds = time.perf_counter() - start
    errors = {
        "log10_w1": np.abs(np.log10(est.w1) - np.log10(truth[0])),
        "log10_w2": np.abs(np.log10(est.w2) - np.log10(truth[1])),
        "v_ref": np.abs(est.v_ref - truth[3]),
    }
    out = {"drivers": n, "seed": seed, "fit_seconds": seconds}
    for k, (name, err) in enumerate(errors.items()):
        ok = est.identifiable[:, k]
        out[name] = {
            "identifiable": int(ok.sum()),
            "not_identifiable": int((~ok).sum()),
            "median_abs_error": float(np.median(err[ok])) if ok.any() else None,
            "p90_abs_error": float(np.percentile(err[ok], 90)) if ok.any() else None,
        }
    out["action_rms_held_out"] = held_out_action_rms(scenario, states, valid, truth, est)
    return out


def held_out_action_rms(scenario: Scenario, states, valid, truth, est) -> dict:
    """RMS (m/s^2) of true minus estimated driver actions, driver ``i`` on driver ``i+1``'s states."""
    s = np.roll(states, 1, axis=0)[:, :-1]
    mask = np.roll(valid, 1, axis=0)[:, :-1]
    args = (s[..., 3], s[..., 4], s[..., 0], s[..., 1])
    true = scenario.hdv.action(*args, *(x[:, None] for x in truth))
    guess = scenario.hdv.action(*args, est.w1[:, None], est.w2[:, None], truth[2][:, None], est.v_ref[:, None])
    per_driver = np.sqrt(np.nanmean(np.where(mask, (true - guess) ** 2, np.nan), axis=1))
    return {
        "median": float(np.median(per_driver)),
        "p90": float(np.percentile(per_driver, 90)),
        "overall": float(np.sqrt(np.mean((true - guess)[mask] ** 2))),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drivers", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", metavar="PATH")
    args = parser.parse_args()
    out = recovery(args.drivers, args.seed)
    print(f"{out['drivers']} drivers, one 40 s episode each, fitted in {out['fit_seconds']:.1f} s")
    for name in ("log10_w1", "log10_w2", "v_ref"):
        r = out[name]
        if r["identifiable"]:
            print(
                f"  |{name} error|: median {r['median_abs_error']:.4f}, p90 {r['p90_abs_error']:.4f} "
                f"over {r['identifiable']} drivers; not identifiable from the episode: {r['not_identifiable']}"
            )
        else:
            print(f"  {name}: not identifiable for any driver")
    a = out["action_rms_held_out"]
    print(f"  held-out action RMS (m/s^2): median {a['median']:.4f}, p90 {a['p90']:.4f}, overall {a['overall']:.4f}")
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
