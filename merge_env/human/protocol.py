"""The human-driver interface: what drives the ramp vehicle of MergeRamp-v0.

Any object with ``act(obs, rng) -> u2`` drives it (:class:`HumanDriver`); the built-in families
(:mod:`merge_env.human.idm`, :mod:`merge_env.human.replay`) are :class:`DriverFamily` classes,
whose per-episode parameters live in arrays and whose equations are written once for the env's
two back-ends (floats for one episode, numpy arrays for a batch), so that a vector env's
sub-env drives exactly as a single env with the same seed.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np

from merge_env.backend import NUMPY


@runtime_checkable
class HumanDriver(Protocol):
    """What an object needs to drive the ramp vehicle (HDV).

    ``act(obs, rng)``: ``obs`` is the float64 array ``(N, 6)`` of the current observations, in
    the layout ``(z1, v1, u1_prev, z2, v2, u2_prev)`` (m, m/s, m/s^2; 1 the CAV, 2 the HDV),
    ``rng`` a numpy Generator the env seeds from ``reset(seed=...)``; it returns the HDV
    accelerations ``(N,)``, m/s^2, which the env clips to the HDV's bounds.

    Optional ``start(rows, rng)``: called when the episodes of sub-envs ``rows`` (an int array,
    ``[0]`` in a single env) start, once per sub-env with that sub-env's own generator, for
    per-episode parameters or state. It may return an ``(len(rows), 2)`` array of the HDV's
    initial ``(z2, v2)`` (a recorded trajectory's start), or ``None`` to keep the drawn ones.
    """

    def act(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...


def driver_name(driver: Any) -> str:
    """How errors name a driver: its family name, or its class."""
    return getattr(driver, "name", None) or type(driver).__name__


def checked_accelerations(values: Any, n: int, driver: Any) -> np.ndarray:
    """``values`` returned by ``driver.act`` for ``n`` sub-envs as float64 ``(n,)``.

    Raises:
        ValueError: in one line naming the driver, for a non-numeric result, a wrong shape or a
            non-finite value.
    """
    who = driver_name(driver)
    raw = np.asarray(values)
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"driver {who}: act() must return real accelerations (m/s^2), got dtype {raw.dtype}")
    if raw.shape not in ((n,), (n, 1)):
        raise ValueError(f"driver {who}: act() must return shape ({n},), one acceleration per sub-env, got {raw.shape}")
    arr = raw.astype(np.float64).reshape(n)
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = np.flatnonzero(bad).tolist()
        raise ValueError(f"driver {who}: act() returned non-finite accelerations for sub-envs {rows}")
    return arr


class DriverFamily:
    """A built-in family of human drivers: parameters drawn per episode from uniform ranges.

    Subclasses name their ``PARAMETERS``, give their ranges (:meth:`ranges`) and write their
    equations once in :meth:`accelerations`, for both back-ends. An env keeps a copy of its own
    (:meth:`bind`), with one column of parameters per sub-env.

    ``reset(options={"driver": {...}})`` fixes any of the parameters for the episode; the others
    are drawn as usual, so a seed names the same episode with or without them.
    """

    name: ClassVar[str] = ""
    PARAMETERS: ClassVar[tuple[str, ...]] = ()
    places_hdv: ClassVar[bool] = False
    """Whether the parameters set the HDV's initial state (a replayed record's start)."""

    def ranges(self) -> dict[str, tuple[float, float]]:
        """``{parameter: (low, high)}``: the uniform ranges parameters are drawn from."""
        raise NotImplementedError

    def bind(self, config, num_envs: int) -> None:
        """Make this object the driver of an env of ``config`` with ``num_envs`` sub-envs."""
        self.config = config
        self.params = np.zeros((len(self.PARAMETERS), num_envs))
        lows, highs = np.array(list(self.ranges().values())).T
        self._lows, self._spans = lows, highs - lows
        self._row0: tuple[float, ...] = ()

    # -- the protocol -----------------------------------------------------------------------
    def start(self, rows: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
        return self.begin(rows, rng.random((len(rows), self.n_draws)), None)

    def act(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.accelerations(tuple(np.asarray(obs, np.float64).T), NUMPY)

    def compiled_accelerations(self, state: np.ndarray) -> np.ndarray | None:
        """The accelerations (N,) in ``state`` (6, N) by a compiled kernel, equal bit for bit to
        :meth:`accelerations`; ``None`` for a family without one (a compiled vector env then
        calls :meth:`accelerations`; a single env always calls :meth:`acceleration`)."""
        return None

    # -- what the envs call -----------------------------------------------------------------
    @property
    def n_draws(self) -> int:
        """Uniform numbers an episode's start draws from its sub-env's generator."""
        return len(self.PARAMETERS)

    def begin(self, rows: np.ndarray, unit: np.ndarray, fixed: Mapping[str, Any] | None) -> np.ndarray | None:
        """Start the episodes of ``rows`` from ``unit``, ``(len(rows), n_draws)`` uniform numbers
        drawn from each one's generator: set their parameters, apply ``fixed`` (the episodes'
        ``options["driver"]``, numbers or one per row) and return their initial ``(z2, v2)``
        (``None``: keep the drawn ones)."""
        values = self.from_unit(unit)
        if fixed is not None:
            values.update(self.checked(fixed, len(rows)))
        self.params[:, rows] = [np.broadcast_to(values[k], (len(rows),)) for k in self.PARAMETERS]
        self._set_row0()
        return self.initial_states(rows)

    def from_unit(self, unit: np.ndarray) -> dict[str, np.ndarray]:
        """The parameters, ``{name: (m,)}``, that the uniform draws ``unit`` ``(m, n_draws)`` stand
        for: each range stretched over the unit interval (the falsifier searches this cube)."""
        draws = self._lows + self._spans * np.asarray(unit, np.float64).reshape(-1, self.n_draws)
        return dict(zip(self.PARAMETERS, draws.T))

    def _set_row0(self) -> None:
        """A single env's parameters as floats, for its scalar back-end."""
        if len(self.params[0]) == 1:
            self._row0 = tuple(float(p) for p in self.params[:, 0])

    def checked(self, fixed: Mapping[str, Any], n: int = 1) -> dict[str, np.ndarray]:
        """``options["driver"]`` checked: known parameters, each finite numbers, one or ``n``."""
        if not isinstance(fixed, Mapping):
            raise ValueError(f"options['driver'] for the {self.name} driver must be a dict of {list(self.PARAMETERS)}")
        unknown = sorted(set(fixed) - set(self.PARAMETERS))
        if unknown:
            raise ValueError(f"unknown {self.name} driver parameter(s) {unknown}; valid are {list(self.PARAMETERS)}")
        out = {}
        for name, value in fixed.items():
            arr = np.asarray(value)
            if arr.dtype.kind not in "iuf" or arr.shape not in ((), (n,)):
                raise ValueError(f"{self.name} driver parameter {name} must be a number (or {n}), got {value!r}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{self.name} driver parameter {name} must be finite, got {value!r}")
            out[name] = arr.astype(np.float64)
        return out

    def initial_states(self, rows: np.ndarray) -> np.ndarray | None:
        """The HDV's initial ``(z2, v2)`` of ``rows`` set by the parameters (``None``: drawn)."""
        return None

    def acceleration(self, state: tuple) -> float:
        """The HDV's requested acceleration in a single env (``state`` the six floats of ``y_t``)."""
        raise NotImplementedError

    def accelerations(self, state: tuple, xp=NUMPY) -> np.ndarray:
        """The requested accelerations of every sub-env (``state`` six ``(N,)`` arrays)."""
        raise NotImplementedError

    def describe(self, batched: bool = False) -> dict[str, Any]:
        """The parameters as ``info["driver"]`` shows them: floats in a single env, ``(N,)``
        arrays in a vector env (``batched``, even of one sub-env)."""
        if not batched:
            return dict(zip(self.PARAMETERS, self._row0))
        return {k: self.params[i].copy() for i, k in enumerate(self.PARAMETERS)}

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
