"""Array back-ends that let one implementation of each equation serve scalars and batches.

The single environment steps one vehicle pair with Python floats (a numpy ufunc call on a
length-1 array costs more than the arithmetic itself); the vector environment steps N pairs
with numpy arrays.  Both call the same functions in :mod:`merge_env.dynamics`,
:mod:`merge_env.driver` and :mod:`merge_env.metrics`, which take the back-end as ``xp``.

``update_where(cond, old, fn, *args)`` is ``where(cond, fn(*args), old)`` for tuples of values,
evaluating ``fn`` only where ``cond`` holds: the numpy back-end passes it the subset of the
arguments, which pays for rare cases (three real roots, a vehicle crossing a point this step).

``on_pair(fn, m, a, b, *args)`` is ``(fn(m, a, *args), fn(m, b, *args))``; the numpy back-end
makes it one call on the stacked pair, which halves the number of array operations.

Functions written for any back-end are marked :func:`compilable`: a compiled kernel can then call
them with the numba back-end of :mod:`merge_env.compiled`, so that the kernel and the environments
share one implementation of each equation.

Transcendental functions of the scalar back-end are numpy's own ufuncs applied to Python
floats, so that a single env and a vector env produce bit-identical trajectories (``math.acos``
and ``math.cbrt`` differ from numpy's in the last bit for a fraction of inputs).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

COMPILABLE: list = []
"""The functions marked :func:`compilable`, in the order their modules were imported."""


def compilable(fn):
    """Mark ``fn`` (a function of plain arithmetic and ``xp``, calling only compilable functions)
    as one numba may compile; returns ``fn`` itself, so that Python calls cost nothing more."""
    COMPILABLE.append(fn)
    return fn


def _where(cond, a, b):
    return a if cond else b


def _clip(x, lo, hi):
    return lo if x < lo else hi if x > hi else x


def _take(names, index):
    return names[index]


def _take_array(names, index):
    return np.asarray(names, dtype=object)[index]


def _clip_array(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)  # np.clip's Python wrapper costs more than this


def _on_pair(fn, m, a, b, *args):
    return fn(m, a, *args), fn(m, b, *args)


def _on_pair_array(fn, m, a, b, *args):
    out = fn(m, np.stack([a, b]), *args)
    return out[0], out[1]


def _update_where(cond, old, fn, *args):
    return fn(*args) if cond else old


def _update_where_array(cond, old, fn, *args):
    mask = np.asarray(cond)
    if not mask.any():
        return old
    # Arrays are taken where ``cond`` holds; scalars and parameter tuples pass as they are.
    new = fn(*(np.broadcast_to(a, mask.shape)[mask] if isinstance(a, np.ndarray) and a.ndim else a for a in args))
    out = tuple(np.array(np.broadcast_to(o, mask.shape), dtype=np.float64) for o in old)
    for o, n in zip(out, new):
        o[mask] = n
    return out


def _scalar(fn):
    return lambda x: float(fn(x))


SCALAR = SimpleNamespace(
    name="scalar",
    sqrt=math.sqrt,  # correctly rounded in both math and numpy
    floor=math.floor,  # exact in both
    cbrt=_scalar(np.cbrt),
    cos=_scalar(np.cos),
    arccos=_scalar(np.arccos),
    log=_scalar(np.log),
    where=_where,
    minimum=min,
    maximum=max,
    clip=_clip,
    abs=abs,
    isnan=math.isnan,
    logical_not=lambda a: not a,
    update_where=_update_where,
    on_pair=_on_pair,
    take=_take,
    nan=math.nan,
)
"""Back-end for one vehicle pair held in Python floats."""

NUMPY = SimpleNamespace(
    name="numpy",
    sqrt=np.sqrt,
    floor=np.floor,
    cbrt=np.cbrt,
    cos=np.cos,
    arccos=np.arccos,
    log=np.log,
    where=np.where,
    minimum=np.minimum,
    maximum=np.maximum,
    clip=_clip_array,
    abs=np.abs,
    isnan=np.isnan,
    logical_not=np.logical_not,
    update_where=_update_where_array,
    on_pair=_on_pair_array,
    take=_take_array,
    nan=np.nan,
)
"""Back-end for a batch of vehicle pairs held in float64 numpy arrays."""
