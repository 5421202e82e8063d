"""The ``replay`` and ``replay-reactive`` families: recorded ramp vehicles driving the HDV.

A log is a plain CSV with a header ``vehicle,t,z,v`` and one row per recorded instant of one
vehicle: time (s), position along the ramp in the scenario's coordinates (m from the start of the
ramp's control zone, the conflict point at ``z_c``) and speed (m/s). Each vehicle's record is
resampled at the env's step by linear interpolation of its speed, and replayed as the
accelerations ``(v[k+1] - v[k]) / dt`` from its position and speed at the episode's start: the
env's double integrator then passes through the recorded positions whenever they are the
integral of the recorded speeds (as the shipped logs', and any log sampled from a double
integrator, are); after the record ends the vehicle keeps its last speed. The shipped logs are
the mergers of the project's NGSIM I-80 fixture mapped onto the ramp with their merge frame at
the conflict point (``python -m train.replay_logs`` rebuilds them; it also converts real NGSIM
files).

An episode's parameters are ``log``, the vehicle's index, and ``offset``, the time into its record
at which the episode starts (s): the log drawn uniformly among those with a valid start, then the
offset among its valid starts, the recorded instants at which the vehicle is between the start of
the ramp's zone and two conflict zones before the conflict point (``[init_z2[0], z_c - 2 r_safe]``,
0-50 m: recorded ramp vehicles are seen only some way up the ramp, and a start outside the zone
cannot be in conflict at once).

``replay-reactive`` follows the log until following it one more step would bring the HDV within
the car-following gap ``s0 + v T`` of the CAV ahead of it on the shared lane, or into the conflict
zone (:class:`~merge_env.responsibility.RightOfWay`'s, ``r_safe`` each side of the conflict point)
while the CAV, at constant speed, is in it; from then on the IDM with gap acceptance of
:mod:`merge_env.human.idm` drives, with the log's current speed as its desired speed (the way
nuPlan and Waymax evaluate against reactive agents).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from merge_env.backend import NUMPY, SCALAR
from merge_env.files import read_regular_file
from merge_env.human.idm import idm_geometry, ramp_idm_accel
from merge_env.human.protocol import DriverFamily

SHIPPED_LOGS = Path(__file__).parent / "data" / "replay_logs.csv"
MAX_LOG_BYTES = 64 * 2**20  # a log file larger than this is refused before it is read


@dataclass(frozen=True)
class ReplayLogs:
    """Recorded vehicles resampled at one step.

    Attributes:
        dt: the step, s.
        names: each vehicle's id in the file.
        z0, v0: (L,) each record's first position (m) and speed (m/s).
        accel: (sum of steps,) every record's accelerations, m/s^2, one record after another.
        first: (L + 1,) where each record's accelerations begin in ``accel`` (and the end).
    """

    dt: float
    names: tuple[str, ...]
    z0: np.ndarray
    v0: np.ndarray
    accel: np.ndarray
    first: np.ndarray

    def __len__(self) -> int:
        return len(self.names)

    def trajectory(self, log: int) -> tuple[np.ndarray, np.ndarray]:
        """Positions and speeds of record ``log`` at each step, (n,) each, as the env's double
        integrator steps them from its first state."""
        u = self.accel[self.first[log] : self.first[log + 1]]
        v = self.v0[log] + np.concatenate([[0.0], np.cumsum(u) * self.dt])
        z = np.empty(len(v))
        z[0] = self.z0[log]
        for k, uk in enumerate(u):
            z[k + 1] = z[k] + self.dt * v[k] + 0.5 * self.dt * self.dt * uk
        return z, v


def read_logs(path: str | Path, dt: float) -> ReplayLogs:
    """The records of the CSV at ``path`` (the module's docstring), resampled at ``dt`` s.

    Raises:
        ValueError: naming the file and what is wrong with it.
    """
    path = Path(path)
    try:
        text = read_regular_file(path, MAX_LOG_BYTES).decode()
    except (FileNotFoundError, UnicodeDecodeError):
        raise ValueError(f"{path}: no replay log there (a regular UTF-8 CSV file with columns vehicle,t,z,v)") from None
    rows: dict[str, list[tuple[float, float, float]]] = {}
    with io.StringIO(text, newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or not {"vehicle", "t", "z", "v"} <= set(reader.fieldnames):
            raise ValueError(f"{path}: a replay log needs the header vehicle,t,z,v, got {reader.fieldnames}")
        for line, row in enumerate(reader, start=2):
            try:
                values = tuple(float(row[k]) for k in ("t", "z", "v"))
            except (TypeError, ValueError):
                raise ValueError(f"{path}, line {line}: t, z and v must be numbers, got {row}") from None
            if not all(map(math.isfinite, values)) or values[2] < 0.0:
                raise ValueError(f"{path}, line {line}: t, z, v must be finite and v >= 0, got {values}")
            rows.setdefault(row["vehicle"], []).append(values)
    if not rows:
        raise ValueError(f"{path}: no rows")
    return _resampled(path, rows, dt)


def _resampled(path: Path, rows: dict, dt: float) -> ReplayLogs:
    names, z0, v0, accels = [], [], [], []
    for name, record in rows.items():
        t, z, v = np.array(sorted(record)).T
        if len(t) < 2 or np.any(np.diff(t) <= 0.0):
            raise ValueError(f"{path}: vehicle {name} needs at least two rows at distinct times")
        grid = np.arange(t[0], t[-1] + 1e-9, dt)
        speeds = np.interp(grid, t, v)
        names.append(name)
        z0.append(z[0])
        v0.append(speeds[0])
        accels.append(np.diff(speeds) / dt)
    first = np.concatenate([[0], np.cumsum([len(a) for a in accels])])
    return ReplayLogs(dt, tuple(names), np.array(z0), np.array(v0), np.concatenate(accels), first)


@dataclass(frozen=True)
class ReactiveIDM:
    """The IDM that takes over from a reactive replay (its desired speed is the log's).

    Attributes:
        time_headway, min_gap, max_accel, comfortable_decel, critical_gap: as
            :class:`~merge_env.human.idm.IDMRanges`' (the reference values of Treiber and Kesting's
            city traffic, and SUMO's default gap acceptance).
    """

    time_headway: float = 1.0
    min_gap: float = 2.0
    max_accel: float = 1.0
    comfortable_decel: float = 1.5
    critical_gap: float = 1.0


class ReplayDriver(DriverFamily):
    """The ``replay`` family, or with ``reactive=True`` ``replay-reactive`` (the module's
    docstring).

    Args:
        logs: a CSV of records (``vehicle,t,z,v``); default: the shipped fixture's mergers.
        reactive: hand over to the IDM when following the log would not be safe.
        idm: the IDM that takes over.
        vehicle_length: the CAV's length, m, for the car-following gap.
    """

    PARAMETERS = ("log", "offset")
    places_hdv = True

    def __init__(
        self,
        logs: str | Path | None = None,
        reactive: bool = False,
        idm: ReactiveIDM | None = None,
        vehicle_length: float = 5.0,
    ):
        self.path = Path(SHIPPED_LOGS if logs is None else logs)
        self.reactive = bool(reactive)
        self.name = "replay-reactive" if self.reactive else "replay"
        self.idm = idm or ReactiveIDM()
        self.vehicle_length = float(vehicle_length)

    def ranges(self):
        return {"log": (0.0, 1.0), "offset": (0.0, 1.0)}  # unit draws, mapped onto valid starts

    def bind(self, config, num_envs: int) -> None:
        super().bind(config, num_envs)
        c = config
        self.logs = read_logs(self.path, c.dt)
        # every record's states, one record after another: record k's step j is at first[k] + k + j
        z, v = zip(*(self.logs.trajectory(k) for k in range(len(self.logs))))
        self._z, self._v = np.concatenate(z), np.concatenate(v)
        self._starts = self._valid_starts(c, z, v)
        usable = [k for k, s in enumerate(self._starts) if len(s)]
        if not usable:
            raise ValueError(
                f"{self.path}: no record has a position in [{c.init_z2[0]:g}, {c.conflict_point - 2 * c.r_safe:g}] m "
                "to start an episode from"
            )
        self._usable = np.array(usable)
        self.step_index = np.zeros(num_envs, np.int64)  # into logs.accel
        self.end_index = np.zeros(num_envs, np.int64)
        self.handed_over = np.zeros(num_envs, bool)
        # the log's speed at the start of each step of accel (the reactive IDM's desired speed)
        ends = self.logs.first[1:] + np.arange(1, len(self.logs) + 1)
        self._speeds = np.delete(self._v, ends - 1)
        zone = c.r_safe if c.right_of_way.zone is None else c.right_of_way.zone
        self.geometry = idm_geometry(c, self.vehicle_length)
        self.zone = (c.conflict_point - zone, c.conflict_point + zone)
        self._accel_list = self.logs.accel.tolist()
        self._speed_list = self._speeds.tolist()

    def _valid_starts(self, c, zs, vs) -> list[np.ndarray]:
        lo, hi = c.init_z2[0], max(c.init_z2[0], c.conflict_point - 2.0 * c.r_safe)
        return [np.flatnonzero(((z >= lo) & (z <= hi) & (v <= c.hdv_start_speed_max))[:-1]) for z, v in zip(zs, vs)]

    def from_unit(self, unit):
        unit = np.asarray(unit, np.float64).reshape(-1, 2)
        logs = self._usable[_pick(unit[:, 0], len(self._usable))]
        steps = np.array([self._starts[g][_pick(u, len(self._starts[g]))] for g, u in zip(logs, unit[:, 1])])
        return {"log": logs.astype(np.float64), "offset": np.round(steps * self.config.dt, 9)}

    def begin(self, rows, unit, fixed):
        values = self.from_unit(unit)
        if fixed is not None:
            given = self.checked(fixed, len(rows))
            if "log" in given and "offset" not in given:  # the log's first valid start
                logs = self._checked_logs(given["log"], len(rows))
                given["offset"] = np.array(
                    [self._starts[g][0] * self.config.dt if len(self._starts[g]) else -1.0 for g in logs]
                )
            values.update(given)
        logs = self._checked_logs(values["log"], len(rows))
        steps = self._checked_steps(values["offset"], logs)
        self.params[0, rows] = logs
        self.params[1, rows] = np.round(steps * self.config.dt, 9)
        self.step_index[rows] = self.logs.first[logs] + steps
        self.end_index[rows] = self.logs.first[logs + 1]
        self.handed_over[rows] = False
        self._set_row0()
        if len(self.params[0]) == 1:
            self._k, self._end, self._idm_on = int(self.step_index[0]), int(self.end_index[0]), False
        at = self.logs.first[logs] + logs + steps
        return np.stack([self._z[at], self._v[at]], axis=1)

    def _checked_logs(self, log, n: int) -> np.ndarray:
        g = np.broadcast_to(np.asarray(log, np.float64), (n,))
        if np.any(g != np.round(g)) or np.any((g < 0) | (g >= len(self.logs))):
            raise ValueError(f"replay driver log must be an integer in [0, {len(self.logs) - 1}], got {log!r}")
        return g.astype(np.int64)

    def _checked_steps(self, offset, logs: np.ndarray) -> np.ndarray:
        """The start step of each episode from its ``offset`` (s) into its log."""
        steps = np.broadcast_to(np.round(np.asarray(offset, np.float64) / self.config.dt), logs.shape).astype(np.int64)
        lengths = self.logs.first[logs + 1] - self.logs.first[logs]
        bad = (steps < 0) | (steps >= lengths)
        if bad.any():
            k = int(np.argmax(bad))
            raise ValueError(
                f"replay driver offset must be in [0, {(lengths[k] - 1) * self.config.dt:g}] s for log {int(logs[k])}, "
                f"got {steps[k] * self.config.dt:g}"
            )
        return steps

    def acceleration(self, state: tuple) -> float:
        k = self._k
        self._k = k + 1
        u_log = self._accel_list[k] if k < self._end else 0.0
        if not self.reactive:
            return u_log
        v_log = self._speed_list[min(k, self._end - 1)]
        u, self._idm_on = reactive_accel(state, u_log, v_log, self._idm_on, self._rule(), SCALAR)
        self.handed_over[0] = self._idm_on
        return u

    def accelerations(self, state: tuple, xp=NUMPY) -> np.ndarray:
        k = self.step_index
        live = k < self.end_index
        u_log = np.where(live, self.logs.accel[np.minimum(k, len(self.logs.accel) - 1)], 0.0)
        self.step_index = k + 1
        if not self.reactive:
            return u_log
        v_log = self._speeds[np.minimum(k, self.end_index - 1)]
        u, self.handed_over = reactive_accel(state, u_log, v_log, self.handed_over, self._rule(), xp)
        return u

    def _rule(self) -> tuple:
        """``(idm_args, geometry, zone, dt)`` of :func:`reactive_accel`."""
        p = self.idm
        idm = (p.time_headway, p.min_gap, p.max_accel, p.comfortable_decel, p.critical_gap)
        return idm, self.geometry, self.zone, self.config.dt

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def _key(self):
        return (str(self.path), self.reactive, self.idm, self.vehicle_length)

    def __repr__(self) -> str:
        return f"ReplayDriver({str(self.path)!r}, reactive={self.reactive}, idm={asdict(self.idm)})"


def _pick(unit, n: int):
    """Index into ``n`` choices from uniform draws ``unit`` in [0, 1)."""
    return np.minimum((np.asarray(unit) * n).astype(int), n - 1)


def handover(z1, v1, z2, v2, u_log, idm_args, geometry, zone, dt, xp=NUMPY):
    """Whether following the log one more step would bring the HDV within the car-following gap
    of the CAV ahead on the shared lane, or into the conflict zone while the CAV is in it.

    ``idm_args`` is ``(T, s0, a, b, critical_gap)``, ``geometry`` that of
    :func:`~merge_env.human.idm.ramp_idm_accel`, ``zone`` ``(zone_lo, zone_hi)`` (m), ``dt`` the step (s)."""
    T, s0 = idm_args[0], idm_args[1]
    z_c, _, _, length, _ = geometry
    zone_lo, zone_hi = zone
    z2n = z2 + dt * v2 + 0.5 * dt * dt * u_log
    v2n = xp.maximum(v2 + dt * u_log, 0.0)
    z1n = z1 + dt * v1
    too_close = (z1n >= z_c) & (z1n > z2n) & (z1n - z2n - length < s0 + v2n * T)
    cav_in_zone = (z1n >= zone_lo) & (z1n < zone_hi)
    enters_zone = (z2n >= zone_lo) & (z2 < zone_hi)
    return too_close | (cav_in_zone & enters_zone)


def reactive_accel(state: tuple, u_log, v_log, idm_on, rule: tuple, xp=NUMPY):
    """``(u, idm_on)``: the log's acceleration ``u_log`` until :func:`handover` first holds, then
    the IDM's with the log's speed ``v_log`` as desired speed; ``idm_on`` stays set once set.
    ``state`` is ``y_t``'s six values, ``rule`` ``(idm_args, geometry, zone, dt)``."""
    z1, v1, _, z2, v2, _ = state
    idm_args, geometry, zone, dt = rule
    idm_on = idm_on | handover(z1, v1, z2, v2, u_log, idm_args, geometry, zone, dt, xp)
    T, s0, a, b, critical_gap = idm_args
    params = (xp.maximum(v_log, 1.0), T, s0, a, b, critical_gap)
    u_idm = ramp_idm_accel(z1, v1, z2, v2, params, geometry, xp)
    return xp.where(idm_on, u_idm, u_log), idm_on
