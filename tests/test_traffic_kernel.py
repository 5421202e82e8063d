"""The traffic's compiled step (merge_env/traffic/kernel.py) against its numpy reference."""

import gymnasium as gym
import numpy as np
import pytest

import merge_env  # noqa: F401  (registers the envs)
from merge_env.backend import SCALAR
from merge_env.config import default_config
from merge_env.driver import DriverModel, following_action


def _episode(seed: int, compiled: bool, **flows):
    """Every vehicle's state, the observation and the reward after each step of a seeded episode
    with random actions, and the last step's info."""
    env = gym.make("MergeRampTraffic-v0", compiled=compiled, **flows)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    steps = []
    while True:
        obs, reward, terminated, truncated, info = env.step(np.array([rng.uniform(-3.0, 2.0)], np.float32))
        veh = env.unwrapped.sim.vehicles
        steps.append((veh.z.copy(), veh.v.copy(), veh.u.copy(), veh.alive.copy(), obs, reward))
        if terminated or truncated:
            return steps, info


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_compiled_traffic_gives_the_numpy_episode_bit_for_bit(seed):
    flows = dict(q_main=1800.0, q_ramp=1200.0, penetration=0.25)
    (compiled, info), (reference, reference_info) = _episode(seed, True, **flows), _episode(seed, False, **flows)
    assert len(compiled) == len(reference)
    for mine, theirs in zip(compiled, reference):
        for a, b in zip(mine, theirs):
            np.testing.assert_array_equal(a, b)
    assert info["traffic"] == reference_info["traffic"]
    assert max(int(s[3].sum()) for s in reference) >= 5  # traffic, not a pair


def test_compiled_parallel_env_matches_its_numpy_reference():
    pytest.importorskip("pettingzoo")
    from merge_env.traffic import parallel_env

    runs = []
    for compiled in (True, False):
        env = parallel_env(compiled=compiled, penetration=0.4, q_main=1800.0, q_ramp=900.0)
        observations, _ = env.reset(seed=4)
        trace = []
        while env.agents:
            actions = {agent: np.array([0.5], np.float32) for agent in env.agents}
            observations, rewards, *_ = env.step(actions)
            trace.append((sorted(observations), [observations[a].tolist() for a in sorted(observations)], rewards))
        runs.append(trace)
    assert runs[0] == runs[1]


def test_following_action_is_one_equation_on_every_back_end():
    c = default_config()
    model = DriverModel.for_hdv(c)
    rng = np.random.default_rng(0)
    n = 400
    z, z_o = rng.uniform(-60, 80, (2, n))
    v, v_o = rng.uniform(0, 16, (2, n))
    d = c.driver_distribution
    x = rng.uniform(d.lows, d.highs, (n, 3))
    slack = np.where(rng.random(n) < 0.7, rng.uniform(-10, 10, n), np.inf)
    args = (z, v, z_o, v_o, 10 ** x[:, 0], 10 ** x[:, 1], np.full(n, d.w3), x[:, 2], slack)
    batch = following_action(model, *args, 50.0)
    scalar = [following_action(model, *(float(a[i]) for a in args), 50.0, SCALAR) for i in range(n)]
    np.testing.assert_array_equal(batch, scalar)
