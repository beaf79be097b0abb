"""A forked process that reads, hashes and checks a folder's images a few batches ahead of the
import that writes them, on the second core.

Threads would take turns here: the import's own work (parsing a catalog, formatting and
writing messages) holds the GIL, and a thread coming back from a decode waits up to the
switch interval for it. A `ProcessPoolExecutor` has the same trouble in this process (its
manager and feeder threads), and pickles every image through its pipe. So the worker is one
forked process spoken to on a bare pipe from this thread only, its images laid in memory shared
with it (anonymous, inherited at the fork) and copied out here once each.
"""

from __future__ import annotations

import mmap
import multiprocessing
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures.process import BrokenProcessPool
from multiprocessing.connection import Connection

# What `read` gives for each name: (bytes, format, digest), or why its record is skipped.
Item = tuple[bytes, str, str] | str
Read = Callable[[list[object]], list[Item]]

SLOT_BYTES = 8 * 1024 * 1024  # a batch's images; any past it come through the pipe


class ImageWorker:
    """`read(names)` of each batch submitted, run in a forked worker, the answers taken in the
    order submitted; at most `slots` batches in flight. Where this platform cannot fork,
    `read` runs here, when its answer is taken."""

    def __init__(self, read: Read, slots: int = 3, slot_bytes: int = SLOT_BYTES) -> None:
        self._read, self._slots, self._slot_bytes = read, slots, slot_bytes
        self._sent: deque[tuple[int, list[object]]] = deque()
        self._next_slot = 0
        self._memory: mmap.mmap | None = None
        self._conn: Connection | None = None
        self._process = None

    def __enter__(self) -> ImageWorker:
        if "fork" not in multiprocessing.get_all_start_methods():
            return self
        self._memory = mmap.mmap(-1, self._slots * self._slot_bytes)  # shared once forked
        ours, theirs = multiprocessing.Pipe()
        ctx = multiprocessing.get_context("fork")
        self._process = ctx.Process(
            target=_serve,
            args=(theirs, self._memory, self._slot_bytes, self._read),
            name="atn-data images",
        )
        self._process.start()
        theirs.close()
        self._conn = ours
        return self

    def __exit__(self, *exc: object) -> None:
        if self._process is None:
            return
        try:
            self._conn.send(None)
        except OSError:  # the worker is gone already
            pass
        self._process.join(timeout=0 if exc[0] is not None else 10)
        if self._process.is_alive():
            self._process.terminate()
            self._process.join()
        self._conn.close()
        self._memory.close()

    @property
    def full(self) -> bool:
        """Whether `slots` batches are in flight: take an answer before submitting again."""
        return len(self._sent) >= self._slots

    def submit(self, names: list[object]) -> None:
        """Have the worker read `names` (not while `full`)."""
        assert not self.full
        slot, self._next_slot = self._next_slot, (self._next_slot + 1) % self._slots
        self._sent.append((slot, names))
        if self._conn is not None:
            self._conn.send((slot, names))

    def answer(self) -> list[Item]:
        """The answer to the oldest batch in flight: the images' bytes copied out of the
        shared memory. BrokenProcessPool where the worker died; its error, raised here."""
        slot, names = self._sent.popleft()
        if self._conn is None:
            return self._read(names)
        try:
            kind, sent = self._conn.recv()
        except EOFError:
            code = self._process.exitcode if self._process else None
            raise BrokenProcessPool(f"the image worker died (exit code {code})") from None
        if kind == "error":
            raise sent
        view, pos = memoryview(self._memory), slot * self._slot_bytes
        out: list[Item] = []
        for item in sent:
            if isinstance(item, tuple) and isinstance(item[0], int):
                size = item[0]
                out.append((bytes(view[pos : pos + size]), *item[1:]))
                pos += size
            else:
                out.append(item)
        view.release()
        return out


def _serve(conn: Connection, memory: mmap.mmap, slot_bytes: int, read: Read) -> None:
    """The worker: read each batch asked for, lay its images one after another in its slot of
    the shared memory (one that does not fit is sent whole), answer with their sizes."""
    while True:
        try:
            asked = conn.recv()
        except EOFError:  # the importer is gone
            break
        if asked is None:
            break
        slot, names = asked
        try:
            items = read(names)
        except BaseException as exc:  # noqa: BLE001 - raised in the importer, as it came
            conn.send(("error", exc))
            continue
        pos, end = slot * slot_bytes, (slot + 1) * slot_bytes
        sent: list[object] = []
        for item in items:
            if isinstance(item, tuple) and pos + len(item[0]) <= end:
                data = item[0]
                memory[pos : pos + len(data)] = data
                sent.append((len(data), *item[1:]))
                pos += len(data)
            else:
                sent.append(item)
        conn.send(("ok", sent))
    conn.close()


def answered(worker: ImageWorker, batches: Iterator[list]) -> Iterator[tuple[list, list[Item]]]:
    """Each batch with the worker's answer to it, in order, the worker kept busy ahead."""
    pending: deque[list] = deque()
    for batch, names in batches:
        if worker.full:
            yield pending.popleft(), worker.answer()
        worker.submit(names)
        pending.append(batch)
    while pending:
        yield pending.popleft(), worker.answer()
