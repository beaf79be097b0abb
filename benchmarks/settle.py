"""Wait before a benchmark's clock starts until the process's threads are idle.

OpenCV's wheel bundles its own OpenBLAS, whose worker thread spins for about 0.1 s after
`import cv2` (9 of 10 ticks of 10 ms, measured on the AMD VM): a timed section that starts at
once counts that CPU, and on a 2-core machine that thread takes a core from the work. Which
side of a ratio pays it depends on how soon after its imports its clock starts, so both wait.
"""

from __future__ import annotations

import os
import time


def _ticks() -> int:
    """CPU ticks of every thread of this process so far (Linux's /proc/self/task)."""
    total = 0
    for task in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{task}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:  # a thread that ended meanwhile
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime
    return total


def settle(limit_s: float = 1.0, step_s: float = 0.05) -> None:
    """Return once a `step_s` passes with no thread of this process on a CPU, or after
    `limit_s` whatever they do."""
    end = time.monotonic() + limit_s
    before = _ticks()
    while time.monotonic() < end:
        time.sleep(step_s)
        now = _ticks()
        if now == before:
            return
        before = now
