"""A forked helper goes quietly with the import that forked it, and its errors come back."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from atn_data.importers.forked import Forked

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


_INTERRUPTED_IMPORT = """
import os, signal, time
from atn_data.importers.forked import Forked
with Forked(lambda memory, request: request, 4096, "test helper") as helper:
    helper.send(1)
    assert helper.answer() == 1
    try:
        os.killpg(os.getpgid(0), signal.SIGINT)  # Ctrl-C, as a terminal sends it: to the group
        time.sleep(5)
    except KeyboardInterrupt:
        print("interrupted", flush=True)
    time.sleep(0.5)  # the helper's time to say something, if it would
    helper.send(2)
    assert helper.answer() == 2
"""


def test_ctrl_c_is_the_imports_to_handle_and_the_helper_says_nothing():
    proc = subprocess.run(
        [sys.executable, "-c", _INTERRUPTED_IMPORT],
        capture_output=True,
        timeout=60,
        start_new_session=True,
    )
    assert proc.stdout == b"interrupted\n"
    assert b"Traceback" not in proc.stderr, proc.stderr.decode()


class _Unpicklable(Exception):
    def __reduce__(self):
        raise TypeError("not picklable")


def _raise_unpicklable(memory, request):
    raise _Unpicklable("the helper's own error")


def test_an_error_that_does_not_pickle_comes_back_as_its_text():
    with Forked(_raise_unpicklable, 4096, "test helper") as helper:
        helper.send(1)
        with pytest.raises(RuntimeError, match="_Unpicklable: the helper's own error"):
            helper.answer()
        helper.send(2)  # and it goes on answering
        with pytest.raises(RuntimeError):
            helper.answer()


def test_the_error_that_leaves_the_block_is_raised_while_a_view_of_its_memory_is_held():
    """Ctrl-C in the middle of copying a batch out leaves a view of the shared memory alive:
    leaving the block still raises the KeyboardInterrupt (the CLI's exit 130), not the
    BufferError that closing the memory under the view gives."""
    with pytest.raises(KeyboardInterrupt):
        with Forked(lambda memory, request: request, 4096, "test helper") as helper:
            view = memoryview(helper.memory)
            raise KeyboardInterrupt
    view.release()
