"""glibc's allocator, set for numpy's large temporaries in the long jobs.

By default glibc maps every allocation above 128 KB afresh and hands freed memory straight back,
so each large numpy temporary costs page faults; keeping freed memory avoids them at the same peak
memory (the figures are in docs/performance.md).

The settings are process-wide, so only the command-line entry points take them, and pass them
on to their workers; code that imports the library can set the same environment variables.
"""

from __future__ import annotations

import ctypes
import ctypes.util

MMAP_THRESHOLD = 32 * 2**20  # bytes; glibc's largest: bigger blocks are still mapped afresh
TRIM_THRESHOLD = 256 * 2**20  # bytes of free memory kept at the top of the heap
ENVIRONMENT = {"MALLOC_MMAP_THRESHOLD_": str(MMAP_THRESHOLD), "MALLOC_TRIM_THRESHOLD_": str(TRIM_THRESHOLD)}
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt's parameter numbers (malloc.h)


def keep_freed_memory() -> bool:
    """Set this process's allocator as :data:`ENVIRONMENT` sets a new one's.

    Returns:
        False where the C library is not glibc (there it changes nothing).
    """
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return False
    # Both or neither: either one alone turns off glibc's own adaptation and faults more.
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
