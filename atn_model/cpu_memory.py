"""Keep freed memory in the process for reuse (glibc malloc), so a training step does not fault
its large tensors in afresh each time.

A train step allocates and frees the same large activations over and over. glibc serves those
above its mmap threshold (at most 32 MiB, adjusted as it goes) with fresh mmaps and gives
freed heap tops back to the system, so every step touches new pages: on a virtual machine a
page fault costs microseconds, tens of thousands of them per ATN step. Raising the mmap and trim
thresholds keeps the pages mapped; the process keeps its peak memory instead of returning it.
Nothing computed changes.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
THRESHOLD_BYTES = 1 << 30

_done = False


def keep_freed_memory() -> bool:
    """Set glibc's trim and mmap thresholds to 1 GiB, once per process; False where the C
    library is not glibc (or refuses), and nothing changes."""
    global _done
    if _done:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, THRESHOLD_BYTES) == 1
    ok = mallopt(M_TRIM_THRESHOLD, THRESHOLD_BYTES) == 1 and ok
    _done = ok
    return ok
