"""Raw frames JPEG-encoded in a forked helper (`atn_data.importers.forked`: why not a thread)
while the import reads on, the recording's writes kept in the order the import makes them:
those after a frame still being encoded are held until its bytes are in, so the file is the
one writing each at once would give.
"""

from __future__ import annotations

import mmap
from collections import deque
from collections.abc import Callable
from functools import partial

import numpy as np

from atn_data.import_options import ImportOptions
from atn_data.importers.common import encode_bgr
from atn_data.importers.forked import Forked, can_fork
from atn_data.layout import RecordingWriter

SLOTS = 4  # frames being encoded at most: bounds the writes held to a few frames' worth
# Smaller frames are encoded here: a 160x120 frame's encode costs less than handing it over, a
# 640x480 one's more (benchmarks/README.md, "A sixth session").
AHEAD_PIXELS = 100_000
SLOT_BYTES = 16 * 1024 * 1024  # a raw frame and its JPEG (a 1920x1080 BGR frame is 6.2 MB)


class EncodeAhead:
    """`image`, `raw_image`, `steering` and `kinematics` of a RecordingWriter, written in call
    order; `raw_image` has a frame of AHEAD_PIXELS or more encoded (`encode_bgr`) by the
    helper, forked at the first such frame. Leaving the block writes what is held; the
    helper's error is raised by the call that reaches its answer."""

    def __init__(self, writer: RecordingWriter, options: ImportOptions) -> None:
        self._writer, self._options = writer, options
        self._held: deque[tuple[Callable | None, tuple, dict]] = deque()  # None: a frame's
        self._in_flight: deque[int] = deque()  # slots of the frames being encoded, in order
        self._next = 0
        self._forked: Forked | None = None

    def __enter__(self) -> EncodeAhead:
        return self

    def _helper(self) -> Forked | None:
        """The encoder, forked at the first frame it takes (most bags have none that big)."""
        if self._forked is None and can_fork():
            handler = partial(_encode, options=self._options)
            self._forked = Forked(handler, SLOTS * SLOT_BYTES, "frame encoder").__enter__()
        return self._forked

    def __exit__(self, exc_type, *exc: object) -> None:
        try:
            if exc_type is None:
                while self._in_flight:
                    self._take_answer()
        finally:
            if self._forked is not None:
                self._forked.__exit__(exc_type, *exc)

    def raw_image(self, topic: str, t: int, bgr: np.ndarray, fmt: str) -> None:
        """Frame `bgr` (uint8 H x W x 3), encoded, written in its place."""
        small = bgr.shape[0] * bgr.shape[1] < AHEAD_PIXELS
        if small or bgr.nbytes > SLOT_BYTES // 2 or bgr.dtype != np.uint8 or not self._helper():
            self._write(self._writer.image, (topic, t, encode_bgr(bgr, self._options), fmt), {})
            return
        if len(self._in_flight) == SLOTS:
            self._take_answer()
        slot, self._next = self._next, (self._next + 1) % SLOTS
        start = slot * SLOT_BYTES
        into = np.frombuffer(self._forked.memory, np.uint8, bgr.nbytes, start)
        into.reshape(bgr.shape)[...] = bgr
        del into
        self._forked.send((start, bgr.shape))
        self._in_flight.append(slot)
        self._held.append((None, (topic, t, fmt), {}))

    def image(self, topic: str, t: int, data: bytes, fmt: str) -> None:
        self._write(self._writer.image, (topic, t, data, fmt), {})

    def steering(self, *args, **kwargs) -> None:
        self._write(self._writer.steering, args, kwargs)

    def kinematics(self, *args, **kwargs) -> None:
        self._write(self._writer.kinematics, args, kwargs)

    def _write(self, method: Callable, args: tuple, kwargs: dict) -> None:
        if self._held:  # behind a frame being encoded
            self._held.append((method, args, kwargs))
        else:
            method(*args, **kwargs)

    def _take_answer(self) -> None:
        """The oldest frame's bytes: write it, then what was held behind it up to the next
        frame still being encoded."""
        slot = self._in_flight.popleft()
        answer = self._forked.answer()
        if isinstance(answer, int):  # its length, laid at the slot's middle
            mid = slot * SLOT_BYTES + SLOT_BYTES // 2
            answer = bytes(memoryview(self._forked.memory)[mid : mid + answer])
        _, (topic, t, fmt), _ = self._held.popleft()
        self._writer.image(topic, t, answer, fmt)
        while self._held and self._held[0][0] is not None:
            method, args, kwargs = self._held.popleft()
            method(*args, **kwargs)


def _encode(memory: mmap.mmap, request: tuple[int, tuple[int, ...]], options: ImportOptions):
    """In the helper: encode the frame at `start`; its JPEG laid in the slot's second half
    (its length answered), or sent whole where it does not fit."""
    start, shape = request
    bgr = np.frombuffer(memory, np.uint8, int(np.prod(shape)), start).reshape(shape)
    data = encode_bgr(bgr, options)
    del bgr
    if len(data) > SLOT_BYTES // 2:
        return data
    mid = start + SLOT_BYTES // 2
    memory[mid : mid + len(data)] = data
    return len(data)
