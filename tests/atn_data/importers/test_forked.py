"""A forked helper goes when the import that forked it is killed."""

from __future__ import annotations

import os
import subprocess
import sys
import time

_KILLED_IMPORT = """
import os, signal
from atn_data.importers.forked import Forked
with Forked(lambda memory, request: request, 4096, "test helper") as helper:
    helper.send(1)
    assert helper.answer() == 1
    print(helper._process.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


def test_the_helper_of_a_killed_import_exits():
    """Its end of the pipe closes with the import, so the helper sees it go (else it would
    live on, holding the import's stdout: a caller reading it would hang)."""
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_IMPORT], stdout=subprocess.PIPE)
    pid = int(proc.stdout.readline())
    proc.wait(timeout=30)
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)
    assert proc.stdout.read() == b""  # and nothing holds the pipe open
    assert os.getpid() != pid
