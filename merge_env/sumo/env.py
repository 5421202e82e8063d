"""MergeRampSumo-v0: MergeRamp-v0 with a SUMO vehicle as the HDV.

The observation, action, termination, metrics, reward and reset options are MergeRamp-v0's: the
CAV's move, the metrics and the reward come from :meth:`merge_env.scenario.Scenario.advance`, and
only the HDV's move comes from SUMO (through libsumo, in this process). The CAV is a SUMO vehicle
with SUMO's own models switched off (speed mode 0), told each step the speed that the CAV's
acceleration gives it; with SUMO's ballistic position update its position is the double
integrator's. The HDV is a vehicle of a :class:`~merge_env.sumo.drivers.SumoDriver` type, which
yields at the junction as SUMO's junction model decides.

libsumo holds one simulation per process, so one MergeRampSumo-v0 env can run in a process at a
time: the env that reset last owns it, and another one that steps is refused.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from merge_env.backend import SCALAR
from merge_env.config import MergeRampConfig
from merge_env.dynamics import bounded_step
from merge_env.env import MergeRampEnv
from merge_env.scenario import StepOutcome
from merge_env.sumo import require_libsumo, sumo_home
from merge_env.sumo.drivers import SumoDriver, SumoDriverDistribution
from merge_env.sumo.network import SEED_PERIOD, Network, build_network, hdv_type, lanes_per_copy, measure, sumo_seed


class _Simulation:
    """The process's libsumo simulation, shared by the envs of this process."""

    def __init__(self) -> None:
        self.libsumo = require_libsumo()
        self.started = False
        self.owner: int | None = None
        self.networks: dict[Path, Network] = {}
        self.directory: Path | None = None
        self._ids = itertools.count()

    def load(self, directory: Path, config: MergeRampConfig, seed: int, copies: int = 1) -> Network:
        """(Re)start SUMO on the network of ``copies`` junctions in ``directory``, ``seed`` its
        ``--seed``; every lane has a generator of its own."""
        lanes = lanes_per_copy(directory)
        args = [
            "-n",
            str(directory / "net.net.xml"),
            "-r",
            str(directory / "types.rou.xml"),
            "--step-length",
            repr(config.dt),
            "--step-method.ballistic",
            "true",
            "--seed",
            str(seed),
            "--thread-rngs",
            str(max(64, lanes * copies)),
            "--collision.action",
            "none",
            "--time-to-teleport",
            "-1",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
        ]
        os.environ.setdefault("SUMO_HOME", sumo_home())
        if self.started:
            self.libsumo.load(args)
        else:
            self.libsumo.start([str(Path(sumo_home()) / "bin" / "sumo"), *args])
            self.started = True
        self.directory = directory
        if directory not in self.networks:
            self.networks[directory] = measure(directory, self.libsumo, config, copies)
        return self.networks[directory]

    def check_owner(self, env: object) -> None:
        """Refuse ``env`` the simulation if another env has reset since ``env`` did."""
        if self.owner != id(env):
            raise RuntimeError(
                "another MergeRampSumo-v0 env in this process has reset since this one did: libsumo runs one "
                "simulation per process, so run one env per process"
            )

    def new_pair(self) -> tuple[str, str]:
        """Fresh vehicle ids for an episode's CAV and HDV."""
        k = next(self._ids)
        return f"cav.{k}", f"hdv.{k}"


_SIMULATION: _Simulation | None = None


def simulation() -> _Simulation:
    """This process's libsumo simulation (started on first use)."""
    global _SIMULATION
    if _SIMULATION is None:
        _SIMULATION = _Simulation()
    return _SIMULATION


def as_driver(value, drivers: SumoDriverDistribution, rng: np.random.Generator) -> SumoDriver:
    """The driver an episode's ``options["driver"]`` names (a :class:`SumoDriver` or a dict of
    its fields), or one drawn from ``drivers`` with ``rng`` where it names none."""
    if value is None:
        return drivers.sample(rng)
    if isinstance(value, SumoDriver):
        return value
    if isinstance(value, dict):
        return SumoDriver.from_dict(value)
    raise ValueError(f"options['driver'] must be a SumoDriver or a dict of its fields, got {value!r}")


def place_pairs(
    ls, network: Network, pairs: list[tuple[int, tuple[str, str], tuple, SumoDriver]], config: MergeRampConfig
) -> None:
    """Remove every vehicle and start each pair ``(copy, (cav_id, hdv_id), (z1, v1, z2, v2),
    driver)`` exactly where its episode starts, in one SUMO step; the HDVs brake at most as hard
    as ``config`` lets an HDV."""
    for vid in ls.vehicle.getIDList():
        ls.vehicle.remove(vid)
    # Inserted standing at their roads' starts, where SUMO's insertion checks never refuse them,
    # then moved to where the episode starts. Vehicles do not move in the step that inserts them.
    for k, (cav, hdv), _, driver in pairs:
        ls.vehicle.add(cav, f"main.{k}", typeID="cav", depart="now", departPos="0", departSpeed="0")
        kind = hdv_type(driver.model, driver.timegap_minor)
        ls.vehicle.add(hdv, f"ramp.{k}", typeID=kind, depart="now", departPos="0", departSpeed="0")
        ls.vehicle.setSpeedMode(cav, 0)
        ls.vehicle.setAccel(hdv, driver.accel)
        ls.vehicle.setDecel(hdv, driver.decel)
        ls.vehicle.setEmergencyDecel(hdv, -config.hdv_accel[0])
        ls.vehicle.setTau(hdv, driver.tau)
        ls.vehicle.setImperfection(hdv, driver.sigma)
        ls.vehicle.setMinGap(hdv, driver.min_gap)
        ls.vehicle.setMaxSpeed(hdv, driver.desired_speed)
        ls.vehicle.setImpatience(hdv, driver.impatience)
    ls.simulationStep()
    for k, ids, state, _ in pairs:
        for vid, road, z, v in zip(ids, ("main", "ramp"), state[::2], state[1::2]):
            lane, pos = network.lane_position(road, z, k)
            ls.vehicle.moveTo(vid, lane, pos)
            ls.vehicle.setPreviousSpeed(vid, v)


def checked_sumo_options(config: MergeRampConfig, human, drivers) -> SumoDriverDistribution:
    """The SUMO drivers to draw from, after checking, when the env is made, what SUMO would only
    refuse at ``reset``: the step length, and that no other driver family is asked for."""
    if human is not None:
        raise ValueError(
            f"MergeRampSumo-v0's HDV is SUMO's: driver={config.driver!r} is not used; choose SUMO drivers "
            "with drivers= (a SumoDriverDistribution), or run that driver in MergeRamp-v0"
        )
    ms = config.dt * 1000.0
    if ms < 1.0 or abs(ms - round(ms)) > 1e-9:
        raise ValueError(
            f"MergeRampSumo-v0: dt must be a whole number of milliseconds (SUMO's step), got {config.dt!r} s"
        )
    if drivers is None:
        return SumoDriverDistribution()
    if not isinstance(drivers, SumoDriverDistribution):
        raise ValueError(f"drivers must be a SumoDriverDistribution (or None for the default), got {drivers!r}")
    return drivers


class MergeRampSumoEnv(MergeRampEnv):
    """The scenario of MergeRamp-v0 with the HDV driven by SUMO.

    ``reset(seed=s)`` restarts SUMO with a seed made from ``s``
    (:func:`~merge_env.sumo.network.sumo_seed`), so the same seed gives the same episode;
    ``reset()`` without a seed goes on in the running simulation. ``options`` may fix
    ``"state": (z1, v1, z2, v2)`` and ``"driver"``: a :class:`SumoDriver` or a dict of its fields.
    ``info["driver"]`` is the episode's driver as such a dict.

    Args:
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        config: a :class:`~merge_env.config.MergeRampConfig` or a dict of its fields (its driver
            fields are not used: the HDV is SUMO's).
        drivers: the distribution SUMO drivers are drawn from.
        cache: where the network is built (default: :func:`merge_env.sumo.network.cache_root`).
        **overrides: fields of the config.
    """

    def __init__(
        self,
        render_mode: str | None = None,
        config: MergeRampConfig | dict | None = None,
        drivers: SumoDriverDistribution | None = None,
        cache: str | os.PathLike | None = None,
        **overrides: Any,
    ):
        super().__init__(render_mode, config, **overrides)
        self.drivers = checked_sumo_options(self.config, self.human, drivers)
        self._directory = build_network(self.config, None if cache is None else Path(cache))
        self._lanes = lanes_per_copy(self._directory)
        self._sim = simulation()
        self._network: Network | None = None
        self._ids: tuple[str, str] | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        gym.Env.reset(self, seed=seed)
        options = dict(options or {})
        driver = options.pop("driver", None)
        state, _ = self.scenario.initial_conditions(self.scenario.draw([self.np_random]), options)
        driver = as_driver(driver, self.drivers, self.np_random)
        if seed is not None or self._sim.owner != id(self) or self._network is None:
            # an unseeded first episode takes a seed of its own
            episode_seed = int(self.np_random.integers(SEED_PERIOD)) if seed is None else seed
            self._network = self._sim.load(self._directory, self.config, sumo_seed(episode_seed, self._lanes))
        self._sim.owner = id(self)
        z1, v1, z2, v2 = (float(x) for x in state[:, 0])
        self._place(z1, v1, z2, v2, driver)
        self.driver, self._driver_args = driver, ()
        return self._start(z1, v1, z2, v2)

    def _place(self, z1: float, v1: float, z2: float, v2: float, driver: SumoDriver) -> None:
        """Remove the last episode's vehicles and put this episode's exactly where it starts."""
        self._ids = self._sim.new_pair()
        place_pairs(self._sim.libsumo, self._network, [(0, self._ids, (z1, v1, z2, v2), driver)], self.config)

    def _advance(self, u: float) -> StepOutcome:
        """The CAV's speed after ``u`` (box-clipped, m/s^2) told to SUMO, one SUMO step, and the
        HDV's move read back into :meth:`Scenario.advance`."""
        self._sim.check_owner(self)
        c, ls = self.config, self._sim.libsumo
        _, v1n, _ = bounded_step(self._state[0], self._state[1], u, *c.cav_accel, *c.cav_speed, c.dt, SCALAR)
        cav, hdv = self._ids
        ls.vehicle.setSpeed(cav, v1n)
        ls.simulationStep()
        z2n = self._network.z("ramp", ls.vehicle.getRoadID(hdv), ls.vehicle.getLanePosition(hdv))
        v2n = ls.vehicle.getSpeed(hdv)
        u2 = (v2n - self._state[4]) / c.dt
        return self.scenario.advance(self._state, self._stats, u, (z2n, v2n, u2), SCALAR)

    def cav_position(self) -> float:
        """The CAV's position as SUMO has it, m (equal to ``state[0]``; for tests)."""
        ls = self._sim.libsumo
        return self._network.z("main", ls.vehicle.getRoadID(self._ids[0]), ls.vehicle.getLanePosition(self._ids[0]))

    @property
    def driver_parameters(self) -> np.ndarray:
        raise AttributeError("a SUMO driver has no IRL weights; see info['driver'] or env.driver")
