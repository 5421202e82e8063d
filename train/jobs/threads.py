"""How many threads torch and the compiled MPC solver use in a command's own process.

The models here are small (538 to about 30 000 parameters), so torch's default of one thread per
core gains nothing on them, and on a busy machine those threads wait on one another, several
times slower than one thread (the figures: docs/performance.md). Commands therefore use
:data:`DEFAULT_THREADS` unless given ``--threads``. Workers of multi-process jobs always use one
(:data:`train.jobs.executor.ONE_THREAD`).
"""

from __future__ import annotations

import os
import sys

import numba

DEFAULT_THREADS = 1


def use_threads(n: int) -> None:
    """Make torch and numba (the compiled solver's batches) use ``n`` threads in this process,
    whether or not torch is imported yet; numba's at most as many as it started with (a thread
    a core unless ``NUMBA_NUM_THREADS`` says otherwise)."""
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(n)  # read when torch is imported
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
    numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
