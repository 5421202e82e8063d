"""Process pools for the long jobs (the benchmark, dataset generation): spawned workers that each
run single-threaded, with the allocator of :mod:`evaluate.allocator`.

With several workers, multi-threaded BLAS and torch inside each one oversubscribe the cores: on
2 cores, 2 benchmark workers ran slower than 1, and 400 safe-strategy episodes on 2 workers took
85 s instead of 72 s, until each worker was limited to one thread.  The limits are environment
variables, which BLAS reads once when a worker imports numpy; so they are set while the workers
start.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Iterator

from evaluate import allocator

ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
WORKER_ENVIRONMENT = {**ONE_THREAD, **allocator.ENVIRONMENT}


@contextlib.contextmanager
def single_threaded_pool(workers: int) -> Iterator[ProcessPoolExecutor]:
    """A pool of ``workers`` spawned processes with :data:`WORKER_ENVIRONMENT`.

    Submit the tasks inside the ``with`` block: the pool starts its workers as tasks arrive.
    """
    with _environment(WORKER_ENVIRONMENT):
        # spawn, not fork: a forked child of a process holding threads can deadlock.
        with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            yield pool


@contextlib.contextmanager
def _environment(values: dict[str, str]):
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
