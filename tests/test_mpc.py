"""The MPC problem, its solvers, the iterative agent and its registry names."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor

from agents import load_agent
from agents.batched_solver import BatchedSolver, batched_cholesky_solve
from agents.mpc_problem import (
    MPCConfig,
    MPCInstance,
    bound_violation,
    braking_plan,
    conflict_offset,
    leader_cost,
    leader_derivatives,
    leader_row,
    objective,
    random_instances,
    stage_cost,
    stage_cost_derivatives,
)
from agents.solvers import CasadiSolver, default_guesses, make_solver

CFG = MPCConfig.from_env()


def _arrays(instances):
    return tuple(np.array([getattr(i, f) for i in instances]) for f in ("z0", "v0", "z2_hat", "v2_hat"))


def test_fast_solvers_match_ipopt_on_300_instances():
    instances = random_instances(300, CFG)
    guesses = np.array([default_guesses(CFG) + [np.zeros(CFG.horizon)]] * len(instances))
    ipopt, sqp = make_solver("ipopt", CFG), make_solver("sqp", CFG)
    batched = make_solver("batched", CFG).solve_batch(*_arrays(instances), guesses)
    assert batched.success.all()
    for i, inst in enumerate(instances):
        ref = ipopt.solve(inst, list(guesses[i]))
        assert ref.success
        for u, j in ((sqp.solve(inst, list(guesses[i])).u, None), (batched.u[i], batched.objective[i])):
            assert objective(u, inst, CFG) <= ref.objective + 1e-6 * abs(ref.objective), i
            assert bound_violation(u, inst.v0, CFG) <= 1e-8
            if j is not None:
                assert j == pytest.approx(objective(u, inst, CFG), rel=1e-12)


def _two_hdvs(n: int, seed: int) -> list[MPCInstance]:
    """Random instances against two HDVs (the second from another draw of the first's kind)."""
    first, second = random_instances(n, CFG, seed=seed), random_instances(n, CFG, seed=seed + 1)
    return [
        MPCInstance(a.z0, a.v0, np.stack([a.z2_hat, b.z2_hat]), np.stack([a.v2_hat, b.v2_hat]))
        for a, b in zip(first, second)
    ]


def test_solvers_weigh_several_hdvs_as_ipopt_does():
    cfg = dataclasses.replace(CFG, partners=2)
    instances = _two_hdvs(60, seed=11)
    guesses = np.array([default_guesses(cfg)] * len(instances))
    compiled = make_solver("batched", cfg).solve_batch(*_arrays(instances), guesses)
    reference = BatchedSolver(cfg, compiled=False).solve_batch(*_arrays(instances), guesses)
    np.testing.assert_allclose(compiled.u, reference.u, atol=1e-8)
    ipopt = make_solver("ipopt", cfg)
    for i, inst in enumerate(instances):
        ref = ipopt.solve(inst, list(guesses[i]))
        assert ref.success and ref.objective == pytest.approx(objective(ref.u, inst, cfg), rel=1e-12)
        assert compiled.objective[i] <= ref.objective + 1e-6 * abs(ref.objective), i
        assert compiled.objective[i] == pytest.approx(objective(compiled.u[i], inst, cfg), rel=1e-12)
        assert bound_violation(compiled.u[i], inst.v0, cfg) <= 1e-8
    with pytest.raises(ValueError, match="weighs 1 HDV"):
        make_solver("ipopt", CFG).solve(instances[0], list(guesses[0]))


def _with_leader(instances, cfg, seed: int, far: bool = False) -> list[MPCInstance]:
    """``instances`` with a leader row: 5-40 m ahead of the CAV at 0-14 m/s (``far``: 1e6 m)."""
    rng = np.random.default_rng(seed)
    steps = cfg.dt * np.arange(1, cfg.horizon + 1)
    out = []
    for a in instances:
        z_lead = 1e6 + steps if far else a.z0 + rng.uniform(5.0, 40.0) + rng.uniform(0.0, 14.0) * steps
        z, v = leader_row(z_lead, cfg)
        out.append(MPCInstance(a.z0, a.v0, np.stack([a.z2_hat, z]), np.stack([a.v2_hat, v])))
    return out


def test_solvers_plan_behind_a_leader_as_ipopt_does():
    cfg = dataclasses.replace(CFG, leader=True)
    plain = random_instances(60, CFG, seed=3)
    instances = _with_leader(plain, cfg, seed=4)
    guesses = np.array([default_guesses(cfg)] * len(instances))
    compiled = make_solver("batched", cfg).solve_batch(*_arrays(instances), guesses)
    reference = BatchedSolver(cfg, compiled=False).solve_batch(*_arrays(instances), guesses)
    np.testing.assert_allclose(compiled.u, reference.u, atol=1e-8)
    ipopt, binding = make_solver("ipopt", cfg), 0
    for i, inst in enumerate(instances):
        ref = ipopt.solve(inst, list(guesses[i]))
        assert ref.success and ref.objective == pytest.approx(objective(ref.u, inst, cfg), rel=1e-12)
        assert compiled.objective[i] <= ref.objective + 1e-6 * abs(ref.objective), i
        assert compiled.objective[i] == pytest.approx(objective(compiled.u[i], inst, cfg), rel=1e-12)
        binding += objective(compiled.u[i], plain[i], CFG) != compiled.objective[i]
    assert binding >= 20  # the leader's term is not zero along many of the plans
    with pytest.raises(ValueError, match="weighs 1 HDV"):
        make_solver("ipopt", cfg).solve(plain[0], list(guesses[0]))


def test_a_leader_far_ahead_changes_no_plan_by_a_bit():
    cfg = dataclasses.replace(CFG, leader=True)
    plain = random_instances(40, CFG, seed=7)
    guesses = np.array([default_guesses(CFG)] * len(plain))
    for compiled in (True, False):
        alone = BatchedSolver(CFG, compiled=compiled).solve_batch(*_arrays(plain), guesses)
        far = _arrays(_with_leader(plain, cfg, 0, far=True))
        led = BatchedSolver(cfg, compiled=compiled).solve_batch(*far, guesses)
        np.testing.assert_array_equal(alone.u, led.u)
        np.testing.assert_array_equal(alone.objective, led.objective)


def test_the_leader_term_is_a_squared_hinge_with_its_derivatives():
    cfg = dataclasses.replace(CFG, leader=True)
    bound, own = 3.0, np.array([-5.0, 2.9, 3.0, 3.5, 8.0])
    np.testing.assert_array_equal(leader_cost(own, bound, cfg), cfg.omega4 * np.maximum(own - bound, 0.0) ** 2)
    h = 1e-6
    d, dd = leader_derivatives(own, bound, cfg)
    for x, g, c in zip(own, d, dd):
        if abs(x - bound) > 1e-3:  # off the hinge, where it is twice differentiable
            slope = (leader_cost(x + h, bound, cfg) - leader_cost(x - h, bound, cfg)) / (2 * h)
            assert g == pytest.approx(slope, rel=1e-6)
            assert c == (2.0 * cfg.omega4 if x > bound else 0.0)
    u, v, other = 0.5, 10.0, -4.0
    with_leader = stage_cost(u, v, 8.0, [other, bound], cfg)
    assert with_leader == stage_cost(u, v, 8.0, [other], CFG) + leader_cost(8.0, bound, cfg)
    with pytest.raises(ValueError, match="leader must be True or False"):
        dataclasses.replace(CFG, leader=1)


def test_one_hdv_in_a_list_is_the_papers_problem_to_the_last_bit():
    instances = random_instances(40, CFG, seed=3)
    z0, v0, z2_hat, v2_hat = _arrays(instances)
    guesses = np.array([default_guesses(CFG)] * len(instances))
    for compiled in (True, False):
        solver = BatchedSolver(CFG, compiled=compiled)
        plain, listed = (
            solver.solve_batch(z0, v0, z2_hat, v2_hat, guesses),
            solver.solve_batch(z0, v0, z2_hat[:, None], v2_hat[:, None], guesses),
        )
        np.testing.assert_array_equal(plain.u, listed.u)
        np.testing.assert_array_equal(plain.objective, listed.objective)
    u, v, own, other = 0.7, 11.0, -12.0, 3.5  # the paper's stage cost, as written in eq. 6
    paper = CFG.omega1 * u * u + CFG.omega2 * (v - CFG.v_max) ** 2 - CFG.omega3 * np.log(own**2 + other**2 + CFG.eps)
    assert stage_cost(u, v, own, [other], CFG) == paper


def test_batched_solver_gives_each_problem_its_own_answer():
    # 50 problems: enough columns that a batch's line searches take other paths than a lone
    # problem's (several halvings of a column evaluated together only once few are left).
    instances = random_instances(50, CFG, seed=5)
    solver = make_solver("batched", CFG)
    guesses = np.array([default_guesses(CFG)] * len(instances))
    together = solver.solve_batch(*_arrays(instances), guesses)
    for i, inst in enumerate(instances):
        alone = solver.solve(inst, list(guesses[i]))
        np.testing.assert_allclose(alone.u, together.u[i], atol=1e-9)  # BLAS rounds by batch size


def test_batched_answers_do_not_depend_on_the_blas_threads():
    # Multi-threaded BLAS rounds a product by its thread count; the solver runs it on one thread,
    # so that a dataset's bytes do not depend on the machine or the number of workers.
    from threadpoolctl import threadpool_limits

    instances = random_instances(300, CFG)
    guesses = np.array([default_guesses(CFG)] * len(instances))
    answers = []
    for threads in (1, 2):
        with threadpool_limits(threads, user_api="blas"):
            answers.append(BatchedSolver(CFG).solve_batch(*_arrays(instances), guesses).u)
    np.testing.assert_array_equal(answers[0], answers[1])


def test_projected_steps_cut_the_newton_steps_of_a_braking_start_at_the_same_optima():
    instances = random_instances(200, CFG, seed=3)
    braking = np.full((len(instances), 1, CFG.horizon), CFG.u_min)
    results = {}
    for projection in (None, 0.01):
        solver = BatchedSolver(CFG, projection=projection)
        results[projection] = solver.solve_batch(*_arrays(instances), braking), solver.newton_steps / len(instances)
    (plain, plain_steps), (projected, projected_steps) = results[None], results[0.01]
    assert projected.success.all() and plain.success.all()
    assert projected_steps < 0.8 * plain_steps
    # A local optimum each: mostly the same one, and a different one only where it is better.
    gap = (projected.objective - plain.objective) / np.abs(plain.objective)
    assert np.mean(np.abs(gap) <= 1e-6) >= 0.97 and gap.max() <= 1e-6


def test_patience_abandons_late_starts_but_keeps_each_problem_answered():
    instances = random_instances(100, CFG, seed=6)
    guesses = np.array([default_guesses(CFG)] * len(instances))
    eager = BatchedSolver(CFG, patience=0)  # a start goes as soon as another converges below it
    out = eager.solve_batch(*_arrays(instances), guesses)
    assert out.success.all() and eager.abandoned_starts > 0 and eager.failed_starts == 0
    alone = [BatchedSolver(CFG, patience=None).solve_batch(*_arrays(instances), guesses[:, [k]]) for k in range(2)]
    from_one_start = np.isclose(out.objective, alone[0].objective, rtol=1e-9) | np.isclose(
        out.objective, alone[1].objective, rtol=1e-9
    )
    assert from_one_start.all()


def test_patience_keeps_a_start_still_below_the_one_that_converged():
    # Problems where the start that converges first ends above the other one: abandoning the
    # other start as soon as one converged, whatever its objective, lost every one of them.
    instances = [random_instances(300, CFG, seed=6)[i] for i in (15, 57, 91, 127, 289)]
    guesses = np.array([default_guesses(CFG)] * len(instances))
    eager = BatchedSolver(CFG, patience=0).solve_batch(*_arrays(instances), guesses)
    alone = [BatchedSolver(CFG, patience=None).solve_batch(*_arrays(instances), guesses[:, [k]]) for k in range(2)]
    np.testing.assert_allclose(eager.objective, np.minimum(alone[0].objective, alone[1].objective), rtol=1e-9)


def test_batched_cholesky_solves_and_flags_indefinite_matrices():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 10, 10))
    a = a @ a.transpose(0, 2, 1) + np.eye(10)
    a[7] -= 100 * np.eye(10)  # not positive definite
    b = rng.normal(size=(50, 10))
    lower = np.where(np.tril(np.ones((10, 10), bool)), a, np.nan)  # the upper triangles are never read
    x, ok = batched_cholesky_solve(np.concatenate([lower.transpose(1, 2, 0), b.T[None]]))
    assert ok.sum() == 49 and not ok[7]
    np.testing.assert_allclose(x.T[ok], np.linalg.solve(a[ok], b[ok][..., None])[..., 0], atol=1e-10)


@pytest.mark.parametrize("hdvs", [1, 3])
def test_stage_cost_derivatives_match_finite_differences(hdvs):
    rng = np.random.default_rng(1)
    u, v, own = rng.normal(size=(3, 200)) * np.array([[2], [5], [3]]) + np.array([[0], [7], [0]])
    others = rng.normal(size=(hdvs, 200)) * 3
    d_u, d_v, d_own, dd_own = stage_cost_derivatives(u, v, own, others, CFG)
    h = 1e-6

    def cost(du=0, dv=0, do=0):
        return stage_cost(u + du, v + dv, own + do, others, CFG)

    np.testing.assert_allclose(d_u, (cost(du=h) - cost(du=-h)) / (2 * h), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(d_v, (cost(dv=h) - cost(dv=-h)) / (2 * h), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(d_own, (cost(do=h) - cost(do=-h)) / (2 * h), rtol=1e-5, atol=1e-3)
    num = (
        stage_cost_derivatives(u, v, own + h, others, CFG)[2] - stage_cost_derivatives(u, v, own - h, others, CFG)[2]
    ) / (2 * h)
    np.testing.assert_allclose(dd_own, num, rtol=1e-5, atol=1e-3)


def test_braking_fallback_stays_within_bounds():
    for v0 in (0.0, 0.4, 5.0, 14.0):
        u = braking_plan(v0, CFG)
        assert bound_violation(u, v0, CFG) <= 1e-12
        assert u[0] == max(-3.0, -v0 / CFG.dt)


def test_config_validation():
    with pytest.raises(ValueError, match="horizon"):
        MPCConfig.from_env(horizon=0)
    with pytest.raises(ValueError, match="rho"):
        MPCConfig.from_env(rho=-1.0)
    with pytest.raises(ValueError, match="unknown MPC solver"):
        make_solver("newton", CFG)


def _no_start_converges(self, z0, v0, z2_hat, v2_hat, guesses):
    return guesses[:, 0].copy(), np.full(len(guesses), np.inf), guesses.shape[1] * len(guesses)


@pytest.mark.parametrize("solver", ["ipopt", "batched"])
def test_forced_solver_failure_gives_fallback_and_count(monkeypatch, solver):
    env = gym.make("MergeRamp-v0")
    agent = load_agent("mpc-cv", env=env, solver=solver)
    monkeypatch.setattr(CasadiSolver, "_start", lambda self, instance, guess: None)
    monkeypatch.setattr(BatchedSolver, "_best_starts", _no_start_converges)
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
    agent = load_agent("mpc-cv", config=env.unwrapped.config, solver="batched")
    mean, _ = evaluate_policy(agent, venv, n_eval_episodes=2)
    assert np.isfinite(mean)
    assert agent.last_info["objective"].shape == (2,)


def test_an_unchanged_prediction_skips_the_iteration():
    env = gym.make("MergeRamp-v0")
    once, thrice = (load_agent("mpc-cv", env=env, j_max=j, solver="batched") for j in (1, 3))
    obs, _ = env.reset(seed=4)
    start = np.array([True])
    for _ in range(5):
        a1, _ = once.predict(obs, episode_start=start)
        a3, _ = thrice.predict(obs, episode_start=start)
        assert a1 == a3  # cv ignores the plan: iterations 2 and 3 would re-solve the same problem
        obs, *_ = env.step(a1)
        start = np.array([False])
    assert thrice.solves == once.solves == 5
    oracle = load_agent("mpc-oracle", env=env, j_max=3, solver="batched")
    oracle.predict(obs, episode_start=np.array([True]))
    assert oracle.solves >= 2  # its prediction follows the plan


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
    z2_hat, v2_hat = OraclePredictor(env).predict(obs[None], plan[None])
    for k in range(CFG.horizon):
        _, _, terminated, truncated, info = env.step(plan[k : k + 1].astype(np.float32))
        assert info["state"][3] == pytest.approx(z2_hat[0, k], abs=1e-5)
        assert info["state"][4] == pytest.approx(v2_hat[0, k], abs=1e-5)
        if terminated or truncated:
            break


def test_closed_loop_oracle_has_no_collision():
    from merge_env.config import default_config
    from train.rollouts import run_vectorised

    agents = []

    def make(env):
        agents.append(load_agent("mpc-oracle", env=env, rho=1.0))
        return agents[-1]

    metrics = run_vectorised(make, range(1000, 1036), default_config(), n_envs=36, progress=False)
    assert not any(m["collision"] for m in metrics)
    assert agents[0].fallbacks == 0


def test_vector_and_single_env_paths_give_the_same_episodes():
    from merge_env.config import default_config
    from train.rollouts import run_sequential, run_vectorised

    seeds = range(20, 26)
    vector = run_vectorised(
        lambda env: load_agent("mpc-cv", env=env, rho=0.6), seeds, default_config(), n_envs=3, progress=False
    )
    single = run_sequential(
        lambda env: load_agent("mpc-cv", env=env, rho=0.6, solver="ipopt"), seeds, default_config(), progress=False
    )
    for a, b in zip(vector, single):
        assert a["order"] == b["order"] and a["unsafe"] == b["unsafe"]
        assert a["travel_time"] == pytest.approx(b["travel_time"], abs=1e-4)


def test_closed_loop_reports_each_unsafe_episodes_closest_approach():
    from evaluate.closed_loop import evaluate_agent
    from merge_env.metrics import conflict_distance
    from train.rollouts import run_episode

    result = evaluate_agent("idm", episodes=40, n_envs=8)
    unsafe = result["unsafe_episodes"]
    assert len(unsafe) == round(result["unsafe_pct"] * 40 / 100) > 0
    for u in unsafe:
        z1, _, _, z2, _, _ = u["state"]
        assert conflict_distance(z1, z2, 70.0) == pytest.approx(u["min_conflict_distance"], abs=2e-3)
        assert u["min_conflict_distance"] < 10.0
        assert u["kind"] in ("hdv_stopped", "hdv_behind", "cav_behind")
    alone = run_episode(gym.make("MergeRamp-v0"), load_agent("idm"), seed=unsafe[0]["seed"])
    assert alone.metrics["min_conflict_distance"] == pytest.approx(unsafe[0]["min_conflict_distance"], rel=1e-12)


def test_a_casadi_solver_survives_pickling_with_its_own_buffer():
    import copy
    import pickle

    instance = random_instances(1, CFG, seed=4)[0]
    solver = make_solver("sqp", CFG)
    expected = solver.solve(instance, default_guesses(CFG))
    for twin in (copy.deepcopy(solver), pickle.loads(pickle.dumps(solver))):
        assert twin._args["p"] is not solver._args["p"]
        found = twin.solve(
            instance, default_guesses(CFG)
        )  # a fresh solver memory may differ from a used one in the last bits
        np.testing.assert_allclose(found.u, expected.u, atol=1e-9)
    np.testing.assert_allclose(solver.solve(instance, default_guesses(CFG)).u, expected.u, atol=1e-9)


def test_a_non_finite_or_infeasible_casadi_answer_is_refused():
    solver = make_solver("ipopt", CFG)
    at_rest = MPCInstance(0.0, 0.0, np.zeros(CFG.horizon), np.zeros(CFG.horizon))
    for plan in (
        np.full(CFG.horizon, np.nan),
        np.full(CFG.horizon, 2.0),
    ):  # NaN is refused; accelerating from rest is not
        solver._evaluate = lambda params, guess, plan=plan: (plan.copy(), 0.0, True)
        found = solver._start(at_rest, np.zeros(CFG.horizon))
        assert (found is None) == bool(np.isnan(plan).any())
    solver._evaluate = lambda params, guess: (
        np.full(CFG.horizon, -3.0),
        0.0,
        True,
    )  # braking from rest: speeds below v_min
    assert solver._start(at_rest, np.zeros(CFG.horizon)) is None
    solver._evaluate = lambda params, guess: (np.zeros(CFG.horizon), 0.0, False)  # the solver's own failure flag
    assert solver._start(at_rest, np.zeros(CFG.horizon)) is None


@pytest.mark.parametrize(
    "options", [{}, {"projection": None, "patience": None}, {"patience": 0}, {"max_iter": 3}], ids=str
)
def test_compiled_solver_matches_its_numpy_reference(options):
    instances = random_instances(300, CFG, seed=4)
    guesses = np.array([default_guesses(CFG) + [np.zeros(CFG.horizon)]] * len(instances))
    numpy_solver, compiled = BatchedSolver(CFG, compiled=False, **options), BatchedSolver(CFG, **options)
    ref, out = (s.solve_batch(*_arrays(instances), guesses) for s in (numpy_solver, compiled))
    np.testing.assert_array_equal(out.fallback, ref.fallback)
    np.testing.assert_allclose(out.u, ref.u, rtol=0, atol=1e-8)
    np.testing.assert_allclose(out.objective, ref.objective, rtol=1e-12)
    # The same iterations, but for a rare stop one step apart where float64 rounding differs.
    assert abs(compiled.newton_steps - numpy_solver.newton_steps) <= 0.002 * numpy_solver.newton_steps
    assert (compiled.abandoned_starts, compiled.failed_starts) == (
        numpy_solver.abandoned_starts,
        numpy_solver.failed_starts,
    )


def test_compiled_solver_loads_from_the_disk_cache_in_a_fresh_process():
    import subprocess
    import sys

    make_solver("batched", CFG).solve(random_instances(1, CFG)[0], default_guesses(CFG))  # compiled or cached now
    probe = (
        "from agents import ipm_kernel as K; from agents.solvers import make_solver, default_guesses;"
        "from agents.mpc_problem import MPCConfig, random_instances; c = MPCConfig.from_env();"
        "make_solver('batched', c).solve(random_instances(1, c)[0], default_guesses(c));"
        "s = K.solve_problems.stats; print(sum(s.cache_hits.values()), sum(s.cache_misses.values()))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["1", "0"]


def test_compiled_choice_of_the_best_start_is_numpys_argmin():
    from agents import ipm_kernel

    rng = np.random.default_rng(0)
    value = rng.choice([0.5, 1.0, 2.0, np.inf, np.nan], size=(400, 4))  # ties, unconverged, NaN
    u = rng.normal(size=(400, 4, CFG.horizon))
    plans, objective, unconverged = ipm_kernel.best_starts(u, value)
    rows, best = np.arange(len(value)), value.argmin(axis=1)
    np.testing.assert_array_equal(plans, u[rows, best])
    np.testing.assert_array_equal(objective, value[rows, best])
    assert unconverged == np.count_nonzero(np.isinf(value))


def test_compiled_solver_gives_the_same_plans_on_any_number_of_threads():
    from agents import ipm_kernel

    instances = random_instances(150, CFG, seed=8)
    solver = BatchedSolver(CFG)
    z0, v0, z2_hat, v2_hat = _arrays(instances)
    guesses = np.array([default_guesses(CFG)] * len(instances))
    other = np.ascontiguousarray(conflict_offset(z2_hat, v2_hat, CFG)[:, None])  # one HDV a problem
    outputs = []
    for blocks in (None, 1, 3, 7):  # None: the serial kernel
        out = np.empty_like(guesses), np.empty(guesses.shape[:2]), np.zeros(2, np.int64)
        args = (z0, v0, other, None, guesses, solver._kernel_args, solver._maps, *out)
        ipm_kernel.solve_problems(*args) if blocks is None else ipm_kernel.solve_problems_parallel(*args, blocks)
        outputs.append(out)
    for out in outputs[1:]:
        for mine, serial in zip(out, outputs[0]):
            np.testing.assert_array_equal(mine, serial)
