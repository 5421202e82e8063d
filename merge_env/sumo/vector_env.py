"""MergeRampSumo-v0 batched: N vehicle pairs in one SUMO simulation, one copy of the junction each.

libsumo holds one simulation per process, so the vector env builds a network of ``num_envs``
copies of the junction, far apart, and steps all pairs with one SUMO step. Each lane has a random
number generator of its own, seeded from SUMO's seed and its place in the network
(:mod:`merge_env.sumo.network`), so sub-env ``i`` of ``reset(seed=s)`` drives exactly as a single
:class:`~merge_env.sumo.env.MergeRampSumoEnv` reset with ``seed=s + i``, and after a reset
without a seed as that env after ``reset()``.

SUMO inserts vehicles in a simulation step, which moves every pair already running, so all
sub-envs reset together: autoreset is ``DISABLED`` and the sub-envs whose episodes have ended are
held (stepped on with their outputs masked out) until the next ``reset``.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from merge_env.backend import NUMPY
from merge_env.config import MergeRampConfig
from merge_env.dynamics import bounded_step
from merge_env.env import checked_seed
from merge_env.scenario import StepOutcome
from merge_env.sumo.drivers import SumoDriver, SumoDriverDistribution
from merge_env.sumo.env import as_driver, checked_sumo_options, place_pairs, simulation
from merge_env.sumo.network import SEED_PERIOD, build_network, lanes_per_copy, sumo_seed
from merge_env.vector_env import MergeRampVectorEnv


class MergeRampSumoVectorEnv(MergeRampVectorEnv):
    """``num_envs`` MergeRampSumo-v0 episodes in one SUMO simulation (see the module's docstring).

    ``reset`` takes ``seed`` (an int, or ``num_envs`` consecutive ints) and the options of
    MergeRampSumo-v0: ``"state"`` ((4,) or (N, 4)) and ``"driver"`` (a :class:`SumoDriver`, a dict
    of its fields, or a list of N of them). ``options["reset_mask"]``, if given, must be all True.

    Args:
        num_envs: vehicle pairs, each on its own copy of the junction.
        config: a :class:`~merge_env.config.MergeRampConfig` or a dict of its fields.
        drivers: the distribution SUMO drivers are drawn from.
        cache: where the network is built (default: :func:`merge_env.sumo.network.cache_root`).
        autoreset_mode: only ``DISABLED`` (see the module's docstring).
        render_mode: only ``None``.
        **overrides: fields of the config.
    """

    holds_ended = True

    def __init__(
        self,
        num_envs: int,
        config: MergeRampConfig | dict | None = None,
        drivers: SumoDriverDistribution | None = None,
        cache: str | os.PathLike | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.DISABLED,
        render_mode: str | None = None,
        **overrides: Any,
    ):
        if AutoresetMode(autoreset_mode) is not AutoresetMode.DISABLED:
            raise ValueError(
                "MergeRampSumoVectorEnv resets all pairs together (SUMO inserts vehicles in a simulation step, "
                "which would move the running pairs): autoreset_mode must be DISABLED"
            )
        super().__init__(num_envs, config, AutoresetMode.DISABLED, render_mode, **overrides)
        self.drivers = checked_sumo_options(self.config, self.human, drivers)
        self._directory = build_network(self.config, None if cache is None else Path(cache), copies=self.num_envs)
        self._lanes = lanes_per_copy(self._directory)
        self._sim = simulation()
        self._network = None
        self._ids: list[tuple[str, str]] = []
        self._sumo_drivers: list[SumoDriver] = []
        self._in_sumo = np.zeros(self.num_envs, bool)  # pairs whose vehicles are in the simulation

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict | None = None):
        options = dict(options or {})
        mask = options.get("reset_mask")
        if mask is not None and not np.all(mask):
            raise ValueError(
                "MergeRampSumoVectorEnv resets all sub-envs together (SUMO inserts vehicles in a simulation step, "
                "which would move the running pairs); options['reset_mask'] must be all True"
            )
        self._first_seed = self._consecutive(seed)
        return super().reset(seed=seed, options=options)

    def _consecutive(self, seed) -> int | None:
        """The first of the sub-envs' seeds, which must follow one another (one SUMO seed for all)."""
        if seed is None or isinstance(seed, (int, np.integer)):
            return None if seed is None else int(seed)
        if any(s is None for s in seed):
            raise ValueError(
                "seed: SUMO takes one seed for all the copies, so give an int, or consecutive ints, or seed=None; "
                f"got a sequence holding None ({list(seed)[:4]})"
            )
        seeds = [checked_seed(s, "seed") for s in seed]
        if len(seeds) != self.num_envs or seeds != list(range(seeds[0], seeds[0] + self.num_envs)):
            raise ValueError(
                f"seed must be an int or {self.num_envs} consecutive ints (SUMO takes one seed for all the copies), "
                f"got {seeds[:4]}{'...' if len(seeds) > 4 else ''}"
            )
        return seeds[0]

    def _check_batched_options(self, options: dict) -> None:
        super()._check_batched_options({k: v for k, v in options.items() if k != "driver"})

    def _reset_envs(self, mask: np.ndarray, options: dict) -> None:
        n = self.num_envs
        drivers = _per_env(options.pop("driver", None), n)
        state, _ = self._initial_conditions(np.arange(n), options)  # IRL drivers drawn, as the single env draws them
        self._sumo_drivers = [as_driver(d, self.drivers, rng) for d, rng in zip(drivers, self._rngs)]
        if self._first_seed is not None or self._sim.owner != id(self) or self._network is None:
            first = self._first_seed
            if first is None:  # an unseeded first reset takes a seed of its own
                first = int(np.random.default_rng().integers(SEED_PERIOD))
            self._network = self._sim.load(self._directory, self.config, sumo_seed(first, self._lanes), copies=n)
        else:  # the last round's vehicles go, and their subscriptions with them
            self._remove(np.ones(n, bool))
        self._sim.owner = id(self)
        self._ids = [self._sim.new_pair() for _ in range(n)]
        ls = self._sim.libsumo
        pairs = [(i, self._ids[i], tuple(state[:, i]), self._sumo_drivers[i]) for i in range(n)]
        place_pairs(ls, self._network, pairs, self.config)
        fields = (ls.constants.VAR_ROAD_ID, ls.constants.VAR_LANEPOSITION, ls.constants.VAR_SPEED)
        for _, hdv in self._ids:
            ls.vehicle.subscribe(hdv, fields)
        self._hdv_fields = fields
        self._in_sumo = np.ones(n, bool)
        self._start(np.arange(n), state, np.full((4, n), np.nan))  # a SUMO driver has no IRL weights

    def step(self, actions):
        out = super().step(actions)
        # A pair whose episode has ended leaves SUMO: held on, it would draw its lanes' random
        # numbers, which a single env's next episode would not have seen drawn.
        self._remove(out[2] | out[3])
        return out

    def _remove(self, mask: np.ndarray) -> None:
        ls = self._sim.libsumo
        for i in np.flatnonzero(mask & self._in_sumo):
            cav, hdv = self._ids[i]
            ls.vehicle.unsubscribe(hdv)
            ls.vehicle.remove(cav)
            ls.vehicle.remove(hdv)
        self._in_sumo &= ~mask

    def _driver_snapshot(self) -> dict[str, np.ndarray]:
        if not getattr(self, "_sumo_drivers", None):
            return {}
        return {
            f.name: np.array([getattr(d, f.name) for d in self._sumo_drivers]) for f in dataclasses.fields(SumoDriver)
        }

    def _advance(self, u: np.ndarray) -> StepOutcome:
        """Each CAV's speed after ``u`` told to SUMO, one SUMO step for all pairs, and the HDVs'
        moves read back into :meth:`Scenario.advance`."""
        self._sim.check_owner(self)
        c, ls, net = self.config, self._sim.libsumo, self._network
        _, v1n, _ = bounded_step(self._state[0], self._state[1], u, *c.cav_accel, *c.cav_speed, c.dt, NUMPY)
        live = np.flatnonzero(self._in_sumo)
        for i, v in zip(live.tolist(), v1n[live].tolist()):
            ls.vehicle.setSpeed(self._ids[i][0], v)
        ls.simulationStep()
        seen = ls.vehicle.getAllSubscriptionResults()
        road, position, speed = self._hdv_fields
        rows = [seen[self._ids[i][1]] for i in live]
        z2n, v2n = self._state[3].copy(), self._state[4].copy()  # pairs out of SUMO stand still
        z2n[live] = [net.z("ramp", r[road], r[position]) for r in rows]
        v2n[live] = [r[speed] for r in rows]
        u2 = (v2n - self._state[4]) / c.dt
        return self.scenario.advance(tuple(self._state), self._stats, u, (z2n, v2n, u2), NUMPY)

    @property
    def driver_parameters(self) -> np.ndarray:
        raise AttributeError("a SUMO driver has no IRL weights; see info['driver']")


def _per_env(value, n: int) -> list:
    """``options["driver"]`` as one entry per sub-env (None where it names none)."""
    if value is None or isinstance(value, (SumoDriver, dict)):
        return [value] * n
    values = list(value)
    if len(values) != n:
        raise ValueError(f"options['driver'] must be one driver or a list of {n}, got {len(values)}")
    return values
