"""The numba back-end: the scenario's equations, as written for any back-end, called from
compiled kernels.

Importing this module registers every function marked
:func:`~merge_env.backend.compilable` with numba (``register_jitable``), so that a kernel's
``driver.action(m, ..., numba_backend())`` compiles the project's own implementation rather than
a copy of it.  :func:`numba_backend` is the counterpart, on float64 scalars, of the scalar
back-end's Python floats; a model ``m`` is passed as a namedtuple of its attributes
(:data:`DriverParams`).

Only the kernels import this module (the envs import theirs on their first compiled step):
``import merge_env`` does not import numba.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections import namedtuple
from pathlib import Path

import numpy as np
from numba import njit
from numba.extending import register_jitable

import merge_env.cubic
import merge_env.driver
import merge_env.dynamics
import merge_env.human.idm
import merge_env.metrics
import merge_env.responsibility
import merge_env.scenario
import merge_env.traffic.arrivals
import merge_env.traffic.following
import merge_env.traffic.neighbours  # each of these imports marks its compilable functions
from merge_env.backend import COMPILABLE

for _fn in COMPILABLE:
    register_jitable(_fn)

# The back-end's operations are plain functions registered with numba, as the equations are: a
# namedtuple of them is typed by the functions alone and carries no run-time value, which keeps
# the kernels that take it cacheable (a tuple of dispatchers would hold their addresses).


def _where(cond, a, b):
    return a if cond else b


def _clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


def _update_where(cond, old, fn, *args):
    return fn(*args) if cond else old


def _on_pair(fn, m, a, b, *args):
    return fn(m, a, *args), fn(m, b, *args)


def _sqrt(x):
    return math.sqrt(x)


def _cbrt(x):
    return np.cbrt(x)


def _cos(x):
    return math.cos(x)


def _arccos(x):
    return math.acos(x)


def _log(x):
    return math.log(x)


def _minimum(a, b):
    return min(a, b)


def _maximum(a, b):
    return max(a, b)


def _floor(x):
    return math.floor(x) * 1.0  # a float, as numpy's


def _isnan(x):
    return math.isnan(x)


def _abs(x):
    return abs(x)


def _logical_not(a):
    return not a


Backend = namedtuple(
    "Backend",
    [
        "sqrt",
        "cbrt",
        "cos",
        "arccos",
        "log",
        "floor",
        "isnan",
        "abs",
        "logical_not",
        "where",
        "minimum",
        "maximum",
        "clip",
        "update_where",
        "on_pair",
    ],
)

_OPS = (
    _sqrt,
    _cbrt,
    _cos,
    _arccos,
    _log,
    _floor,
    _isnan,
    _abs,
    _logical_not,
    _where,
    _minimum,
    _maximum,
    _clip,
    _update_where,
    _on_pair,
)
for _fn in _OPS:
    register_jitable(_fn)


@register_jitable
def numba_backend():
    """The back-end for one vehicle pair in a compiled kernel (float64 scalars); a kernel builds
    it inside itself (a global one would keep numba from caching the kernel)."""
    return Backend(
        _sqrt, _cbrt, _cos, _arccos, _log, _floor, _isnan, _abs, _logical_not, _where, _minimum, _maximum, _clip,
        _update_where, _on_pair,
    )  # fmt: skip


@njit(cache=True, error_model="numpy", nogil=True)
def numpy_sum(a):
    """``a.sum()`` of a 1-D float64 array in numpy's own order (pairwise, eight accumulators in
    blocks of up to 128), so that a kernel rounds as a numpy reference does."""
    n = len(a)
    if n < 8:
        total = 0.0
        for v in a:
            total += v
        return total
    if n > 128:
        half = n // 2
        half -= half % 8
        return numpy_sum(a[:half]) + numpy_sum(a[half:])
    r = a[:8].copy()
    i = 8
    while i < n - n % 8:
        r += a[i : i + 8]
        i += 8
    total = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    for v in a[i:]:
        total += v
    return total


DriverParams = namedtuple("DriverParams", ["dt", "z_c", "eps", "u_min", "u_max", "v_min", "v_max"])
"""A :class:`~merge_env.driver.DriverModel` as a kernel reads it (a namedtuple compiles to a struct)."""


def driver_params(model: merge_env.driver.DriverModel) -> DriverParams:
    """``model``'s attributes as floats, the form a kernel takes."""
    return DriverParams(*(float(getattr(model, f)) for f in DriverParams._fields))


def drop_stale_cache(kernel_file: str, sources: list[str]) -> None:
    """Delete the numba cache of the kernels in ``kernel_file`` when one of the ``sources`` it
    compiles from (module files) changed since it was written.

    numba checks only the kernel's own file before it loads a cached kernel, so an edited
    equation would otherwise run stale.  The cache is the one numba keeps beside the module
    (``__pycache__``); elsewhere (a read-only install) the sources change only with the kernel's
    own file, which numba checks.
    """
    kernel = Path(kernel_file)
    cache = kernel.parent / "__pycache__"
    digest = hashlib.sha256(b"".join(Path(f).read_bytes() for f in [kernel_file, *sources])).hexdigest()
    stamp = cache / f"{kernel.stem}.sources"
    try:
        if stamp.exists() and stamp.read_text() == digest:
            return
        for old in cache.glob(f"{kernel.stem}.*.nb[ic]"):
            old.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        partial = stamp.with_name(f"{stamp.name}.{os.getpid()}.tmp")  # written whole, then renamed
        partial.write_text(digest)
        partial.replace(stamp)
    except OSError:  # an unwritable tree: numba caches elsewhere, keyed on the kernel's own file
        pass


def sources_of(*modules) -> list[str]:
    """The files of ``modules``, for :func:`drop_stale_cache`."""
    return [m.__file__ for m in modules]
