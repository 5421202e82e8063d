"""The exploratory CAV: the human driver model with roles swapped, and no safety consideration."""

from __future__ import annotations

import numpy as np

from agents.base import Agent
from merge_env.config import MergeRampConfig
from merge_env.driver import DriverDistribution, DriverModel


class IRLDriverAgent(Agent):
    """The CAV drives like an IRL human driver (docs/specification.md, section 2) within the CAV's bounds,
    treating the HDV as the other vehicle, with weights drawn afresh for every episode.

    Args:
        config: the scenario.
        distribution: where each episode's ``(w1, w2, v_ref)`` are drawn from (``w3`` fixed).
        seed: seeds the draws of episodes whose weights are not set with :meth:`set_drivers`.
    """

    def __init__(
        self, config: MergeRampConfig, distribution: DriverDistribution | None = None, seed: int | None = None
    ):
        super().__init__(config)
        self.distribution = distribution or config.driver_distribution
        self.model = DriverModel.for_cav(config)
        self._rng = np.random.default_rng(seed)
        self.drivers = np.zeros((4, 0))  # (w1, w2, w3, v_ref) of each episode slot
        self._preset = np.zeros(0, bool)

    def set_drivers(self, drivers: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Use ``drivers`` ``(w1, w2, w3, v_ref)`` (4, k) for the next episodes of the slots in
        ``mask`` (n,) bools with k True; without ``mask``, for all n = k slots."""
        drivers = np.array(drivers, float).reshape(4, -1)
        if mask is None:
            self.drivers, self._preset = drivers, np.ones(drivers.shape[1], bool)
            return
        mask = np.asarray(mask, bool)
        if self.drivers.shape[1] != len(mask):
            self.drivers, self._preset = np.zeros((4, len(mask))), np.zeros(len(mask), bool)
        self.drivers[:, mask] = drivers
        self._preset[mask] = True

    def act(self, observations: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
        n = len(observations)
        if self.drivers.shape[1] != n:
            self.drivers, self._preset = np.zeros((4, n)), np.zeros(n, bool)
            episode_start = np.ones(n, bool)
        draw = episode_start & ~self._preset
        if draw.any():
            d = self.distribution
            x = self._rng.uniform(d.lows, d.highs, size=(int(draw.sum()), 3)).T
            self.drivers[:, draw] = np.stack([10.0 ** x[0], 10.0 ** x[1], np.full(len(x[0]), d.w3), x[2]])
        self._preset[episode_start] = False
        z1, v1, _, z2, v2, _ = observations.T
        return self.model.action(z1, v1, z2, v2, *self.drivers)
