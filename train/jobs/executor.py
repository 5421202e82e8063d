"""The one executor of the long jobs (dataset generation, the benchmark): independent tasks run in
this process, in a pool of spawned single-threaded workers, or as Ray tasks, and their results
come back as each finishes, so the caller can save it at once and a rerun can skip it.

Workers start with :data:`WORKER_ENVIRONMENT`: one BLAS, OpenMP and numba thread each (several threads
per worker oversubscribe the cores and make answers depend on the thread count), and the allocator
settings of :mod:`train.jobs.allocator`.  They ignore Ctrl-C, which the parent handles: an
interrupt (Ctrl-C or SIGTERM, see :func:`stop_on_signals`) terminates the pool at once, so every
result already returned stays saved and nothing queued keeps running.  On Linux each worker also
dies with its parent, even when the parent is killed outright.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import multiprocessing
import os
import re
import signal
import socket
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from tqdm import tqdm

from train.jobs import allocator

ONE_THREAD = dict.fromkeys(("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"), "1")
WORKER_ENVIRONMENT = {**ONE_THREAD, **allocator.ENVIRONMENT}
BACKENDS = ("process", "ray")
_PR_SET_PDEATHSIG = 1  # prctl's option number (linux/prctl.h)


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity, where the system reports one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def run_tasks(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    workers: int = 1,
    backend: str = "process",
    ray_address: str | None = None,
    warmup: tuple[Callable[[Any], Any], Sequence[Any]] | None = None,
) -> Iterator[tuple[int, Any]]:
    """``(i, fn(items[i]))`` for every item, in the order they finish.

    Args:
        fn: a module-level function (workers import it by name).
        items: its arguments, one task each.
        workers: processes (``process``; 1 runs the tasks here, one after the other) or CPUs of a
            local Ray instance (``ray``).
        backend: ``process`` or ``ray`` (the ``ray`` extra).
        ray_address: with ``ray``, a running cluster (``None`` starts a local one).
        warmup: ``(function, arguments)``: with a pool of processes, tasks run on its workers
            before the items, one a worker as they start, and waited for (e.g. compiling
            kernels into the disk cache, each worker a different one); ignored otherwise.

    Close the generator (``contextlib.closing``) or exhaust it: closing it early stops the pool.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {list(BACKENDS)}")
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if backend == "ray":
        yield from _run_ray(fn, items, workers, ray_address)
    elif workers == 1 or len(items) <= 1:
        for i, item in enumerate(items):
            yield i, fn(item)
    else:
        yield from _run_pool(fn, items, workers, warmup)


def _run_pool(fn, items, workers: int, warmup=None):
    with _environment(WORKER_ENVIRONMENT):
        # spawn, not fork: a forked child of a process holding threads can deadlock.
        pool = multiprocessing.get_context("spawn").Pool(
            min(workers, len(items)), initializer=_worker_init, initargs=(os.getpid(),)
        )
    try:
        if warmup is not None:
            warm, args = warmup
            for _ in pool.imap_unordered(_call, [(warm, i, a) for i, a in enumerate(args)]):
                pass
        results = pool.imap_unordered(_call, [(fn, i, item) for i, item in enumerate(items)])
        for _ in items:
            yield _next(results)
        pool.close()
    finally:
        pool.terminate()  # kills running tasks too: after an interrupt nothing keeps computing
        pool.join()


def _next(results):
    while True:  # a timed wait, so that a signal reaches the main thread at once
        try:
            return results.next(timeout=0.2)
        except multiprocessing.TimeoutError:
            continue


def _call(task):
    fn, i, item = task
    return i, fn(item)


def _worker_init(parent: int) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # tqdm's default lock is a multiprocessing semaphore, which a terminated worker would leak
    # (and the resource tracker warn of); a worker's bars are never shared with another process.
    tqdm.set_lock(threading.RLock())
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


def _run_ray(fn, items, workers: int, address: str | None):
    """The tasks as Ray tasks; results come back to this process, which alone writes files (a
    cluster's nodes need not share its disk, only have merge-ramp installed)."""
    try:
        import ray
    except ImportError:
        raise ValueError("backend 'ray' needs Ray: pip install 'merge-ramp[ray]'") from None
    started = not ray.is_initialized()
    if started:
        _check_reachable(address)
        local = {"num_cpus": workers, "include_dashboard": False} if address is None else {}
        ray.init(address=address, log_to_driver=False, runtime_env={"env_vars": WORKER_ENVIRONMENT}, **local)
    pending: list = []
    try:
        task = ray.remote(num_cpus=1)(_call)
        pending = [task.remote((fn, i, item)) for i, item in enumerate(items)]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def _check_reachable(address: str | None) -> None:
    """Fail at once, naming the address, where a ``HOST:PORT`` cluster address does not answer
    (Ray itself retries for minutes).  ``auto`` and ``ray://`` addresses are left to Ray."""
    match = re.fullmatch(r"([\w.\-]+):(\d+)", address or "")
    if match is None:
        return
    try:
        socket.create_connection((match.group(1), int(match.group(2))), timeout=3.0).close()
    except OSError as err:
        raise ValueError(f"no Ray cluster answers at --ray-address {address} ({err})") from None


@contextlib.contextmanager
def stop_on_signals():
    """Within the block, SIGTERM raises ``KeyboardInterrupt`` in the main thread, as Ctrl-C does,
    so that both stop a job the same way (the executor terminates its workers)."""

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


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
