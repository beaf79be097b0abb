"""Whether the frames an import writes whatever they hold decode (it only counts those that do
not), checked in a forked process on the other core (`atn_data.importers.forked`): each frame is
copied into memory shared with it, a batch of sizes goes down the pipe, a count comes back.
"""

from __future__ import annotations

import mmap
from collections import deque

from atn_data.importers.common import jpeg_decodes
from atn_data.importers.forked import Forked, can_fork

BATCH = 32  # frames a request checks
SLOTS = 4  # requests in flight: memory is SLOTS x SLOT_BYTES
SLOT_BYTES = 4 * 1024 * 1024  # 32 frames of ~20-100 KB; a frame past it goes whole


class DecodeCheck:
    """`jpeg_decodes` of each frame submitted, in a forked process a few batches behind the
    import; `undecodable()` once all are in. Use as a context manager. Where this platform
    cannot fork, each frame is checked when it is submitted."""

    def __init__(self, slot_bytes: int = SLOT_BYTES) -> None:
        self._slot_bytes = slot_bytes
        self._forked: Forked | None = None
        self._sizes: list[int] = []  # the open batch's frames laid in its slot
        self._whole: list[bytes] = []  # and those too large for a slot, sent whole
        self._slot, self._pos = 0, 0
        self._in_flight: deque[int] = deque()
        self._failed = 0

    def __enter__(self) -> DecodeCheck:
        if can_fork():
            size = SLOTS * self._slot_bytes
            self._forked = Forked(_check, size, "decode check").__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._forked is not None:
            self._forked.__exit__(*exc)
            self._forked = None

    def submit(self, data: bytes) -> None:
        """Check `data` (copied now: it may change after)."""
        if self._forked is None:
            self._failed += not jpeg_decodes(data)
            return
        n = len(data)
        if n > self._slot_bytes:
            self._whole.append(bytes(data))
        else:
            if self._pos + n > (self._slot + 1) * self._slot_bytes:
                self._send()
            self._forked.memory[self._pos : self._pos + n] = data
            self._pos += n
            self._sizes.append(n)
        if len(self._sizes) + len(self._whole) >= BATCH:
            self._send()

    def _send(self) -> None:
        """Send the open batch; its slot is taken back (its answer counted) before reuse."""
        if not self._sizes and not self._whole:
            return
        self._forked.send((self._slot * self._slot_bytes, self._sizes, self._whole))
        self._in_flight.append(self._slot)
        self._sizes, self._whole = [], []
        self._slot = (self._slot + 1) % SLOTS
        self._pos = self._slot * self._slot_bytes
        if len(self._in_flight) >= SLOTS:  # the next slot is in use until its answer is in
            self._in_flight.popleft()
            self._failed += self._forked.answer()

    def undecodable(self) -> int:
        """How many of the frames submitted do not decode, once all are checked; the check's
        error raised here, its process's death a BrokenProcessPool."""
        if self._forked is not None:
            self._send()
            while self._in_flight:
                self._in_flight.popleft()
                self._failed += self._forked.answer()
        return self._failed


def _check(memory: mmap.mmap, request: tuple[int, list[int], list[bytes]]) -> int:
    """In the check's process: the frames of a request that do not decode."""
    pos, sizes, whole = request
    failed = 0
    view = memoryview(memory)
    try:
        for n in sizes:
            failed += not jpeg_decodes(view[pos : pos + n])
            pos += n
    finally:
        view.release()
    return failed + sum(not jpeg_decodes(data) for data in whole)
