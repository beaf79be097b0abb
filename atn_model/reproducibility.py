"""What a training result's bytes depend on beyond its inputs and seed. Data outputs (sample,
import, curate) are the same bytes on any machine; float kernels differ between processors
(SIMD paths) and torch builds, so training and evaluation figures repeat only on the machine
and build that made them. Every run and report says so, with the machine it ran on."""

from __future__ import annotations

import platform
from functools import cache
from typing import Any

NOTE = (
    "the same shards, settings and seed give byte-identical weights and figures only on the same "
    "processor and torch build (float kernels differ between CPUs); data outputs (sample, "
    "import, curate) are the same bytes on any machine"
)


@cache
def processor() -> str:
    """The CPU's model name (Linux /proc/cpuinfo), else what `platform` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine() -> dict[str, Any]:
    """The processor, torch build and thread count a result was computed with, and the note."""
    import torch

    return {
        "processor": processor(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "note": NOTE,
    }
