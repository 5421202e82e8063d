"""The shield's compiled check (agents/shield_kernel.py) against its numpy reference."""

import dataclasses

import numpy as np
import pytest

from agents.shield import SafetyShield, ShieldConfig
from merge_env.config import MergeRampConfig
from merge_env.scenario import Scenario


def _instances(seed: int, n: int = 120, k: int = 16, candidates: int = 5, window: int = 30):
    """States around the merge, posterior-like drivers and plans from braking to full throttle."""
    rng = np.random.default_rng(seed)
    c = MergeRampConfig()
    z_c = c.conflict_point
    states = np.column_stack(
        [
            rng.uniform(z_c - 60, z_c + 15, n),
            rng.uniform(0, 16, n),
            rng.uniform(-3, 2, n),
            rng.uniform(z_c - 60, z_c + 15, n),
            rng.uniform(0, 16, n),
            rng.uniform(-3, 2, n),
        ]
    )
    d = c.driver_distribution
    x = rng.uniform(d.lows, d.highs, (n, k, 3))
    drivers = np.stack([10 ** x[..., 0], 10 ** x[..., 1], np.full((n, k), d.w3), x[..., 2]])
    plans = rng.uniform(*c.cav_accel, (n, candidates, window))
    plans[:, 0] = c.cav_accel[1]  # full throttle: the CAV passes, where the kernel stops early
    plans[:, 1] = c.cav_accel[0]  # braking: it waits, where every step counts
    return states, drivers, plans


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("cav_may_stand", [True, False])
def test_compiled_check_gives_the_numpy_check_bit_for_bit(seed, cav_may_stand):
    config = MergeRampConfig() if cav_may_stand else MergeRampConfig(cav_speed=(1.0, 14.0))
    scenario = Scenario(config)
    compiled, reference = (
        SafetyShield(scenario, None, dataclasses.replace(ShieldConfig(), compiled=flag)) for flag in (True, False)
    )
    states, drivers, plans = _instances(seed)
    mine, theirs = compiled.check(states, drivers, plans), reference.check(states, drivers, plans)
    for a, b in zip(mine, theirs):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    worst, live, safe = theirs
    # the instances reach every answer: live, not, safe but waiting for ever (only for a CAV that
    # may stand), and a pass within r_safe
    assert live.any() and (~live).any() and (worst < config.r_safe).any()
    assert (safe & ~live).any() == cav_may_stand


def test_compiled_check_does_not_depend_on_the_batch():
    shield = SafetyShield(Scenario(MergeRampConfig()), None)
    states, drivers, plans = _instances(3, n=40)
    whole = shield.check(states, drivers, plans)
    for i in (0, 17, 39):
        alone = shield.check(states[i : i + 1], drivers[:, i : i + 1], plans[i : i + 1])
        for a, b in zip(alone, whole):
            np.testing.assert_array_equal(a[0], b[i])


def test_shield_compiled_flag_is_checked():
    with pytest.raises(ValueError, match="compiled must be True or False"):
        ShieldConfig(compiled=1)
