"""MergeRampSumo-v0: the scenario with a SUMO-driven HDV (needs the sumo extra, which CI installs)."""

import sys

import gymnasium as gym
import numpy as np
import pytest

import merge_env  # noqa: F401  (registers the envs)

libsumo = pytest.importorskip("libsumo")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from merge_env.sumo.drivers import SumoDriver, SumoDriverDistribution  # noqa: E402
from merge_env.sumo.env import MergeRampSumoEnv  # noqa: E402


def _run(env, actions, **reset) -> tuple[np.ndarray, dict]:
    obs, _ = env.reset(**reset)
    rows, info = [obs], {}
    for a in actions:
        obs, _, terminated, truncated, info = env.step(np.array([a], np.float32))
        rows.append(obs)
        if terminated or truncated:
            break
    return np.array(rows), info


def test_check_env_passes():
    env = gym.make("MergeRampSumo-v0")
    check_env(env.unwrapped, skip_render_check=True)


def test_same_seed_same_episode_whatever_came_before():
    env = MergeRampSumoEnv()
    actions = np.random.default_rng(0).uniform(-3, 2, 60)
    first, info_first = _run(env, actions, seed=11)
    _run(env, actions[::-1], seed=12)
    _run(env, actions)  # an unseeded episode in between
    again, info_again = _run(env, actions, seed=11)
    assert np.array_equal(first, again)
    assert info_first["driver"] == info_again["driver"]


def test_cav_moves_as_the_double_integrator_inside_sumo():
    env = MergeRampSumoEnv()
    env.reset(seed=3)
    for a in np.linspace(-1, 2, 30):
        env.step(np.array([a], np.float32))
        assert env.cav_position() == pytest.approx(env.state[0], abs=1e-9)


def test_hdv_yields_to_a_cav_that_arrives_first_and_goes_before_one_far_behind():
    env = MergeRampSumoEnv()
    driver = SumoDriver(model="Krauss", sigma=0.0, desired_speed=13.0, timegap_minor=1.5)
    # CAV 2 s from the conflict point, HDV 3 s from it: the ramp yields.
    rows, info = _run(env, [0.0] * 200, options={"state": (45.0, 12.0, 40.0, 10.0), "driver": driver})
    assert info["order"] == "cav_first"
    assert rows[:, 4].min() < 10.0 - 3.0  # it braked for the CAV
    # CAV 70 m away at 8 m/s, HDV 20 m from the conflict point: the HDV goes first.
    _, info = _run(env, [0.0] * 200, options={"state": (0.0, 8.0, 50.0, 12.0), "driver": driver})
    assert info["order"] == "hdv_first"


def test_positions_on_both_roads_are_measured_to_the_same_conflict_point():
    env = MergeRampSumoEnv()
    env.reset(seed=0)
    net = env._network
    z_c = env.config.conflict_point
    out_start = np.array(libsumo.lane.getShape("out.0_0")[0])
    for road in ("main", "ramp"):
        assert net.z(road, "out.0", 0.0) == pytest.approx(z_c)
        internal = next(link[4] for link in libsumo.lane.getLinks(f"{road}.0_0") if link[0] == "out.0_0")
        # the road's lane through the junction ends where the shared lane starts
        assert np.allclose(libsumo.lane.getShape(internal)[-1], out_start, atol=1e-6)
        lane, pos = net.lane_position(road, 0.0)
        assert libsumo.lane.getLength(lane) - pos + libsumo.lane.getLength(internal) == pytest.approx(z_c)


def test_one_env_per_process_and_bad_options():
    a, b = MergeRampSumoEnv(), MergeRampSumoEnv()
    a.reset(seed=0)
    b.reset(seed=1)
    with pytest.raises(RuntimeError, match=r"one\s+simulation per process"):
        a.step(np.array([0.0], np.float32))
    with pytest.raises(ValueError, match="model must be one of"):
        b.reset(options={"driver": {"model": "Wiedemann"}})
    with pytest.raises(ValueError, match="timegap_minor"):
        SumoDriver(timegap_minor=0.7)


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        ({"drivers": "x"}, "drivers must be a SumoDriverDistribution"),
        ({"drivers": SumoDriverDistribution}, "drivers must be a SumoDriverDistribution"),
        ({"dt": 0.0001}, "dt must be a whole number of milliseconds"),
    ],
)
def test_the_sumo_env_checks_its_options_when_made(options, expected):
    with pytest.raises(ValueError, match=expected):
        gym.make("MergeRampSumo-v0", **options)


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({"accel": (5.0, 1.0)}, "accel must be a \\(low, high\\) pair with 0.1 <= low <= high <= 3"),
        ({"accel": True}, "accel must be a \\(low, high\\) pair"),
        ({"sigma": (0.0, float("nan"))}, "sigma must be a \\(low, high\\) pair"),
        ({"models": ()}, "models must be a non-empty tuple"),
    ],
)
def test_a_sumo_driver_distribution_checks_its_ranges(fields, expected):
    with pytest.raises(ValueError, match=expected):
        SumoDriverDistribution(**fields)
    with pytest.raises(ValueError, match="accel must be in"):
        SumoDriver(accel=True)


def test_missing_extra_is_named(monkeypatch):
    from merge_env import sumo

    monkeypatch.setitem(sys.modules, "libsumo", None)
    with pytest.raises(ImportError, match=r"sumo extra: pip install -e \"\.\[sumo\]\""):
        sumo.require_libsumo()


def test_generate_and_benchmark_in_the_sumo_env(tmp_path):
    from evaluate.benchmark import benchmark
    from train.dataset import load_dataset
    from train.generate import GenerationSpec, generate

    spec = GenerationSpec("exploratory", 4, chunk_size=2, env="MergeRampSumo-v0")
    generate(spec, tmp_path / "data", progress=False)
    data = load_dataset(tmp_path / "data")
    assert len(data) == 4 and data.manifest["spec"]["env"] == "MergeRampSumo-v0"
    assert np.isnan(data.episodes["driver"]).all()  # SUMO drivers have no IRL weights
    generate(spec, tmp_path / "again", progress=False)
    assert load_dataset(tmp_path / "again").manifest["chunks"] == data.manifest["chunks"]  # the same bytes
    summary = benchmark(["idm"], episodes=3, out=tmp_path / "bench", progress=False, env="MergeRampSumo-v0")
    assert summary["env"] == "MergeRampSumo-v0" and summary["rows"][0]["episodes"] == 3
    with pytest.raises(ValueError, match="mpc-oracle read the IRL driver"):
        benchmark(["mpc-oracle"], episodes=1, out=tmp_path / "b2", progress=False, env="MergeRampSumo-v0")
