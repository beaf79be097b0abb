"""A forked helper process for an import's GIL-free work (decoding, reading images), spoken to
on a bare pipe from the importing thread alone, with memory shared with it.

Why not threads: an import's own work (parsing, formatting and writing messages) holds the GIL,
and a thread coming back from a decode waits for it up to the switch interval, so the two take
turns instead of sharing the two cores. Why not `ProcessPoolExecutor`: its manager and feeder
threads wait on the GIL the same way, and it pickles every frame through its pipe. Here the
frames go through anonymous memory mapped before the fork (so shared with the child), and the
pipe carries only their sizes.
"""

from __future__ import annotations

import mmap
import multiprocessing
import signal
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.connection import Connection

# The child's work: given the shared memory and a request, its answer.
Handler = Callable[[mmap.mmap, object], object]


def can_fork() -> bool:
    """Whether this platform forks (where it does not, callers do the work themselves)."""
    return "fork" in multiprocessing.get_all_start_methods()


class Forked:
    """One child forked on entering, running `handler(memory, request)` for each request sent,
    its answers taken in order; `memory` (`size` bytes) is shared with it. Its error is raised
    where its answer is taken, its death is a BrokenProcessPool naming its exit code."""

    def __init__(self, handler: Handler, size: int, name: str) -> None:
        self._handler, self._size, self._name = handler, size, name
        self.memory: mmap.mmap | None = None
        self._conn: Connection | None = None
        self._process = None
        self._stopped = False

    def __enter__(self) -> Forked:
        self.memory = mmap.mmap(-1, max(self._size, mmap.PAGESIZE))  # MAP_SHARED|MAP_ANONYMOUS
        ours, theirs = multiprocessing.Pipe()
        ctx = multiprocessing.get_context("fork")
        self._process = ctx.Process(
            target=_serve, args=(theirs, ours, self.memory, self._handler), name=self._name
        )
        self._process.start()
        theirs.close()
        self._conn = ours
        return self

    def __exit__(self, *exc: object) -> None:
        if self._process is None:
            return
        self.stop()
        self._process.join(timeout=0 if exc[0] is not None else 10)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join()
        self._conn.close()
        try:
            self.memory.close()
        except BufferError:  # a view of it still held where an error (Ctrl-C) cut a read short:
            pass  # freed with the view, and the error that left the block is the one to show
        self._process = None

    def stop(self) -> None:
        """Tell the child to go once it has answered all it was sent (leaving the block joins
        it): its exit then overlaps what this process still does."""
        if self._stopped:
            return
        self._stopped = True
        try:
            self._conn.send(None)
        except OSError:  # gone already
            pass

    def send(self, request: object) -> None:
        try:
            self._conn.send(request)
        except (BrokenPipeError, ConnectionResetError):
            raise self._died() from None

    def ready(self) -> bool:
        """Whether an answer is waiting (or the child is gone: `answer` then says so)."""
        try:
            return self._conn.poll()
        except OSError:
            return True

    def answer(self) -> object:
        """The answer to the oldest request not yet answered."""
        try:
            kind, value = self._conn.recv()
        except (EOFError, ConnectionResetError):  # reset: it died with our request unread
            raise self._died() from None
        if kind == "error":
            raise value
        return value

    def _died(self) -> BrokenProcessPool:
        self._process.join(timeout=1)
        code = self._process.exitcode
        return BrokenProcessPool(f"the {self._name} process died (exit code {code})")


def _serve(conn: Connection, parents: Connection, memory: mmap.mmap, handler: Handler) -> None:
    """The child: answer each request until told to stop or the parent is gone (its end of
    the pipe, inherited at the fork, closed here first: else the parent's death is not seen).
    Ctrl-C reaches the whole process group: the import handles it, and this child goes when
    the import closes the pipe, without a traceback of its own."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parents.close()
    while True:
        try:
            request = conn.recv()
        except (EOFError, ConnectionResetError):  # the importer is gone
            break
        if request is None:
            break
        try:
            answer = ("ok", handler(memory, request))
        except BaseException as exc:  # noqa: BLE001 - raised in the importer, as it came
            answer = ("error", exc)
        try:
            _send(conn, answer)
        except (BrokenPipeError, ConnectionResetError):  # the importer is gone
            break
    conn.close()


def _send(conn: Connection, answer: tuple[str, object]) -> None:
    """Send an answer; an error that does not pickle goes as its type's name and text."""
    try:
        conn.send(answer)
    except (BrokenPipeError, ConnectionResetError):
        raise
    except Exception:  # noqa: BLE001 - pickling an error can raise anything
        kind, value = answer
        if kind != "error":
            raise
        conn.send(("error", RuntimeError(f"{type(value).__name__}: {value}")))
