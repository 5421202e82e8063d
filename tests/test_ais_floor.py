"""The information floor of HDV prediction at an episode's first step."""

import numpy as np
import pytest

from evaluate.ais_floor import first_step_floor
from train.dataset import load_dataset
from train.generate import GenerationSpec, generate

ONE_DRIVER = {"driver_distribution": {"log10_w1": (0.5, 0.5), "log10_w2": (-1.0, -1.0), "v_ref": (13.0, 13.0)}}


def _dataset(tmp_path, name, **spec):
    generate(GenerationSpec("exploratory", 6, seed=5, chunk_size=6, **spec), tmp_path / name, progress=False)
    return load_dataset(tmp_path / name)


def test_one_possible_driver_leaves_no_spread(tmp_path):
    data = _dataset(tmp_path, "one", config=ONE_DRIVER)
    floor = first_step_floor(data, np.arange(len(data)), horizon=10, samples=4, progress=False)
    assert floor["sum_squared"] == pytest.approx(0.0, abs=1e-18)


def test_spread_grows_over_the_horizon_and_is_reproducible(tmp_path):
    data = _dataset(tmp_path, "many")
    episodes = np.arange(len(data))
    a = first_step_floor(data, episodes, horizon=10, samples=16, seed=1, batch=2, progress=False)
    b = first_step_floor(data, episodes, horizon=10, samples=16, seed=1, batch=6, progress=False)
    assert a == b  # nor does the batching change the draws
    spread = np.asarray(a["mse_per_step"])
    assert spread[0] > 0 and np.all(np.diff(spread) > 0)
    with pytest.raises(ValueError, match="samples"):
        first_step_floor(data, episodes, horizon=10, samples=1)
