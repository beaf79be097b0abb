"""A forked process that reads, hashes and checks a folder's images a few batches ahead of the
import that writes them, on the second core (`atn_data.importers.forked`: why a process, and
why not a pool). Its images come back in memory shared with it, copied out here once each.
"""

from __future__ import annotations

import mmap
from collections import deque
from collections.abc import Callable, Iterator
from functools import partial

from atn_data.importers.forked import Forked, can_fork

# What `read` gives for each name: (bytes, format, digest), or why its record is skipped.
Item = tuple[bytes, str, str] | str
Read = Callable[[list[object]], list[Item]]

SLOT_BYTES = 8 * 1024 * 1024  # a batch's images; any past it come through the pipe
OWN_AHEAD = 2  # batches read here, at most, while waiting for the worker's


class ImageWorker:
    """`read(names)` of each batch submitted, run in a forked worker, the answers taken in the
    order submitted; at most `slots` batches in flight. `closing` is the worker's last task
    (`close_soon`, `closed`): the watch's look at the images after the last is read, while this
    process finishes the file. Where this platform cannot fork, each runs here, when its
    answer is taken."""

    def __init__(
        self,
        read: Read,
        slots: int = 3,
        slot_bytes: int = SLOT_BYTES,
        closing: Callable[[], None] | None = None,
    ) -> None:
        self._read, self._slots, self._slot_bytes = read, slots, slot_bytes
        self._closing = closing
        self._sent: deque[tuple[int, list[object]]] = deque()
        self._next_slot = 0
        self._forked: Forked | None = None

    def __enter__(self) -> ImageWorker:
        if can_fork():
            handler = partial(
                _serve, read=self._read, slot_bytes=self._slot_bytes, closing=self._closing
            )
            forked = Forked(handler, self._slots * self._slot_bytes, "image worker")
            self._forked = forked.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._forked is not None:
            self._forked.__exit__(*exc)

    @property
    def full(self) -> bool:
        """Whether `slots` batches are in flight: take an answer before submitting again."""
        return len(self._sent) >= self._slots

    def submit(self, names: list[object]) -> None:
        """Have the worker read `names` (not while `full`)."""
        assert not self.full
        slot, self._next_slot = self._next_slot, (self._next_slot + 1) % self._slots
        self._sent.append((slot, names))
        if self._forked is not None:
            self._forked.send((slot, names))

    def ready(self) -> bool:
        """Whether the oldest batch's answer is in (without a worker, it always is)."""
        return self._forked is None or self._forked.ready()

    def read_here(self, names: list[object]) -> list[Item]:
        """`read(names)` in this process, as the worker would answer."""
        return self._read(names)

    def close_soon(self) -> None:
        """Have the worker run `closing` once every batch's answer is taken."""
        assert not self._sent
        if self._forked is not None and self._closing is not None:
            self._forked.send(_CLOSING)

    def closed(self) -> None:
        """`closing`'s end (its error raised here); the worker is then told to go."""
        if self._closing is None:
            return
        if self._forked is None:
            self._closing()
            return
        self._forked.answer()
        self._forked.stop()

    def answer(self) -> list[Item]:
        """The answer to the oldest batch in flight, the images' bytes copied out of the shared
        memory; the worker's error raised here, its death a BrokenProcessPool."""
        slot, names = self._sent.popleft()
        if self._forked is None:
            return self._read(names)
        sent = self._forked.answer()
        view, pos = memoryview(self._forked.memory), slot * self._slot_bytes
        out: list[Item] = []
        try:
            for item in sent:
                if isinstance(item, tuple) and isinstance(item[0], int):
                    size = item[0]
                    out.append((bytes(view[pos : pos + size]), *item[1:]))
                    pos += size
                else:
                    out.append(item)
        finally:
            view.release()
        return out


_CLOSING = "closing"  # the request to run `closing`


def _serve(memory: mmap.mmap, asked, read: Read, slot_bytes: int, closing) -> object:
    """In the worker: a batch's answer, or `closing`'s."""
    if asked == _CLOSING:
        return closing()
    return _read_into(memory, asked, read, slot_bytes)


def _read_into(memory: mmap.mmap, asked: tuple[int, list[object]], read: Read, slot_bytes: int):
    """In the worker: read a batch, lay its images one after another in its slot (one that
    does not fit is sent whole) and answer with their sizes in their place."""
    slot, names = asked
    pos, end = slot * slot_bytes, (slot + 1) * slot_bytes
    sent: list[object] = []
    for item in read(names):
        if isinstance(item, tuple) and pos + len(item[0]) <= end:
            data = item[0]
            memory[pos : pos + len(data)] = data
            sent.append((len(data), *item[1:]))
            pos += len(data)
        else:
            sent.append(item)
    return sent


def answered(
    worker: ImageWorker, batches: Iterator[tuple], own: int = OWN_AHEAD
) -> Iterator[tuple[list, list[Item]]]:
    """Each (batch, names) with the answer to its names, in order, the worker kept busy ahead.
    While the worker's oldest answer is not in yet, this process reads the next batches itself
    (at most `own` ahead): whichever side is free reads, so neither waits on the other."""
    pending: deque[tuple[list, list[Item] | None]] = deque()  # None: the worker's to answer
    batches = iter(batches)
    ours = 0  # batches in `pending` read here
    done = False
    while True:
        while not done and not worker.full:
            if (nxt := next(batches, None)) is None:
                done = True
                break
            worker.submit(nxt[1])
            pending.append((nxt[0], None))
        if not pending:
            return
        batch, items = pending.popleft()
        if items is None:
            while not done and ours < own and not worker.ready():
                if (nxt := next(batches, None)) is None:
                    done = True
                    break
                pending.append((nxt[0], worker.read_here(nxt[1])))
                ours += 1
            items = worker.answer()
        else:
            ours -= 1
        yield batch, items
