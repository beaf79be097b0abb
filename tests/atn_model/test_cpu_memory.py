"""keep_freed_memory: after it, large buffers freed and allocated again soon reuse the pages they
had (no fresh page faults), where glibc would otherwise map and fault them in anew each time."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

CODE = """
import resource, sys
import torch
from atn_model import cpu_memory
if sys.argv[1] == "keep":
    assert cpu_memory.keep_freed_memory() and cpu_memory.keep_freed_memory()
faults = []
for _ in range(8):  # buffers made and dropped as a train step's activations are
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    a = torch.empty(96 << 20, dtype=torch.uint8).fill_(1)  # above glibc's top mmap threshold
    b = torch.empty(48 << 20, dtype=torch.uint8).fill_(1)
    del a
    c = torch.empty(96 << 20, dtype=torch.uint8).fill_(1)
    del b, c
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(faults[-1])
"""


def _faults(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", CODE, mode], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(
    platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc only"
)
def test_freed_memory_is_reused_without_new_page_faults():
    pages = (240 << 20) // 4096
    assert _faults("default") > pages // 2  # mapped and faulted in afresh every time
    assert _faults("keep") < pages // 20
