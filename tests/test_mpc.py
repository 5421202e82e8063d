"""The MPC problem, its solvers, the iterative agent and its registry names."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from agents import load_agent
from agents.mpc_problem import MPCConfig, bound_violation, braking_plan, objective, random_instances
from agents.solvers import CasadiSolver, default_guesses, make_solver

CFG = MPCConfig()


def test_sqp_matches_ipopt_on_300_instances():
    ipopt, sqp = make_solver("ipopt", CFG), make_solver("sqp", CFG)
    for inst in random_instances(300, CFG):
        guesses = default_guesses(CFG) + [np.zeros(CFG.horizon)]
        ref, fast = ipopt.solve(inst, guesses), sqp.solve(inst, guesses)
        assert ref.success and fast.success
        assert fast.objective <= ref.objective + 1e-6 * abs(ref.objective)
        assert bound_violation(fast.u, inst.v0, CFG) <= 1e-8
        assert fast.objective == pytest.approx(objective(fast.u, inst, CFG))


def test_braking_fallback_stays_within_bounds():
    for v0 in (0.0, 0.4, 5.0, 14.0):
        u = braking_plan(v0, CFG)
        assert bound_violation(u, v0, CFG) <= 1e-12
        assert u[0] == max(-3.0, -v0 / CFG.dt)


def test_config_validation():
    with pytest.raises(ValueError, match="horizon"):
        MPCConfig(horizon=0)
    with pytest.raises(ValueError, match="rho"):
        MPCConfig(rho=-1.0)
    with pytest.raises(ValueError, match="unknown MPC solver"):
        make_solver("newton", CFG)


def test_forced_solver_failure_gives_fallback_and_count(monkeypatch):
    env = gym.make("MergeRamp-v0")
    agent = load_agent("mpc-cv", env=env)
    monkeypatch.setattr(CasadiSolver, "solve_from", lambda self, inst, guess: None)
    obs, _ = env.reset(seed=0)
    action, _ = agent.predict(obs, episode_start=np.array([True]))
    assert action[0] == pytest.approx(max(-3.0, -obs[1] / 0.2))
    assert agent.last_info["solver_failed"][0] and agent.fallbacks == 1
    env.step(action)  # the fallback is a valid action


def test_mpc_agent_protocol_single_and_batched():
    env = Monitor(gym.make("MergeRamp-v0"))
    mean, _ = evaluate_policy(load_agent("mpc-cv", env=env, solver="sqp"), env, n_eval_episodes=2)
    assert np.isfinite(mean)
    venv = make_vec_env("MergeRamp-v0", n_envs=2, seed=0)
    agent = load_agent("mpc-cv", config=env.unwrapped.config)
    mean, _ = evaluate_policy(agent, venv, n_eval_episodes=2)
    assert np.isfinite(mean)
    assert agent.last_info["objective"].shape == (2,)


def test_registry_arguments():
    env = gym.make("MergeRamp-v0")
    agent = load_agent("mpc-cv", env=env, rho=0.6, j_max=2, solver="sqp")
    assert agent.mpc.rho == 0.6 and agent.j_max == 2 and agent.solver.name == "sqp"
    with pytest.raises(ValueError, match="needs the env"):
        load_agent("mpc-oracle")


def test_oracle_predictor_is_exact():
    env = gym.make("MergeRamp-v0")
    obs, _ = env.reset(seed=3)
    from agents.predictors import OraclePredictor

    plan = np.linspace(-1.0, 1.0, CFG.horizon)
    z2_hat, v2_hat = OraclePredictor(env).predict(obs, plan)
    for k in range(CFG.horizon):
        _, _, terminated, truncated, info = env.step(plan[k : k + 1].astype(np.float32))
        assert info["state"][3] == pytest.approx(z2_hat[k], abs=1e-5) and info["state"][4] == pytest.approx(v2_hat[k], abs=1e-5)
        if terminated or truncated:
            break


def test_closed_loop_oracle_has_no_collision():
    env = gym.make("MergeRamp-v0")
    agent = load_agent("mpc-oracle", env=env, rho=1.0)
    from evaluate.simulate import run_episode

    for seed in range(24):
        metrics = run_episode(env, agent, seed=1000 + seed).metrics
        assert not metrics["collision"], seed
    assert agent.fallbacks == 0
