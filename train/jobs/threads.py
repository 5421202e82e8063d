"""How many threads torch uses in a command's own process.

The models here are small (538 to about 30 000 parameters), so torch's default of one thread per
core gains nothing on them, and on a busy machine those threads wait on one another, several
times slower than one thread (the figures: docs/performance.md). Commands therefore use
:data:`DEFAULT_THREADS` unless given ``--threads``. Workers of multi-process jobs always use one
(:data:`train.jobs.executor.ONE_THREAD`).
"""

from __future__ import annotations

import os
import sys

DEFAULT_THREADS = 1


def use_threads(n: int) -> None:
    """Make torch use ``n`` threads in this process, whether or not it is imported yet."""
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(n)  # read when torch is imported
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(n)
