"""A bag read in a forked process on the other core (`atn_data.importers.forked`: why a
process, not a thread): its messages in order, each camera frame decoded, checked and (where
raw) encoded there, the heaviest part of an import; the other messages passed on raw for the
import to decode, format and write. They come back in batches, a few ahead of the import, their
bytes through memory shared with it. Where this platform cannot fork, the same items are made
here, one message at a time. The ROS 2 and the Udacity bag imports read this way.
"""

from __future__ import annotations

import mmap
from collections import deque
from collections.abc import Callable, Iterator
from functools import partial
from typing import NamedTuple

from atn_data.errors import AtnDataError
from atn_data.importers.forked import Forked, can_fork

# What `events()` yields: (connection index, time, item). An item is the raw message (bytes),
# or what the reader made of a camera message (a `Frame`, or any object that pickles): its
# bytes, if any, taken apart by `split` and put back by `join`.
Event = tuple[int, int, object]
Split = Callable[[object], tuple[object, bytes | None]]
Join = Callable[[object, bytes], object]

SLOTS = 3  # batches in flight: SLOTS x SLOT_BYTES of shared memory
SLOT_BYTES = 8 * 1024 * 1024  # a batch's bytes (frames of ~5-500 KB, messages of ~100 B)
BATCH = 512  # messages a batch holds at most: a few frames' worth of a drive's topics
_INLINE = -1  # a size that says the bytes came in the header (too large for the slot)


class Frame(NamedTuple):
    """A camera message made ready in the reader: its time; its image, (bytes, format) to
    write, why the frame is skipped, or the error it raises; whether the image passed through
    untouched (the import checks that it decodes); its camera's `frame_id`, where the format
    has one. A named tuple: two are made for each camera message (`split`, `join`), and a
    frozen dataclass sets each field through `object.__setattr__`."""

    t: int
    image: tuple[bytes, str] | str | AtnDataError
    passed: bool = False
    frame_id: str = ""


def split(item: object) -> tuple[object, bytes | None]:
    """A frame without its image's bytes, and the bytes (laid in the shared memory apart)."""
    if isinstance(item, Frame) and isinstance(item.image, tuple):
        data, fmt = item.image
        return Frame(item.t, (b"", fmt), item.passed, item.frame_id), data
    return item, None


def join(item: Frame, data: bytes) -> Frame:
    """`split`'s frame with its bytes back."""
    return Frame(item.t, (data, item.image[1]), item.passed, item.frame_id)


class ReadAhead:
    """The events of `events()`, made in a forked process; iterate to take them in order.
    `split(item)` gives an item without its bytes, and the bytes, to lay in shared memory;
    `join(item, bytes)` puts them back. The reader's error is raised after the events before it;
    its death is a BrokenProcessPool."""

    def __init__(
        self,
        events: Callable[[], Iterator[Event]],
        split: Split = split,
        join: Join = join,
        slots: int = SLOTS,
        slot_bytes: int = SLOT_BYTES,
    ) -> None:
        self._events, self._split, self._join = events, split, join
        self._slots, self._slot_bytes = slots, slot_bytes
        self._forked: Forked | None = None

    def __enter__(self) -> ReadAhead:
        if can_fork():
            state: dict[str, Iterator[Event]] = {}  # the child's own copy holds its iterator
            fill = partial(
                _fill,
                events=self._events,
                state=state,
                split=self._split,
                slot_bytes=self._slot_bytes,
            )
            forked = Forked(fill, self._slots * self._slot_bytes, "bag reader")
            self._forked = forked.__enter__()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._forked is not None:
            self._forked.__exit__(*exc)

    def __iter__(self) -> Iterator[Event]:
        if self._forked is None:
            yield from self._events()
            return
        asked: deque[int] = deque()
        for slot in range(self._slots):
            self._forked.send(slot)
            asked.append(slot)
        while asked:
            slot = asked.popleft()
            headers, done, error = self._forked.answer()
            yield from self._taken(slot, headers)
            if error is not None:
                raise error
            if done:
                return
            self._forked.send(slot)
            asked.append(slot)

    def _taken(self, slot: int, headers: list[tuple]) -> Iterator[Event]:
        """A batch's events, their bytes copied out of the slot."""
        view, pos = memoryview(self._forked.memory), slot * self._slot_bytes
        try:
            for index, log_ns, size, item in headers:
                if size == _INLINE:
                    yield index, log_ns, item
                    continue
                data = bytes(view[pos : pos + size])
                pos += size
                yield index, log_ns, data if item is None else self._join(item, data)
        finally:
            view.release()


def _fill(
    memory: mmap.mmap,
    slot: int,
    events: Callable[[], Iterator[Event]],
    state: dict,
    split: Split,
    slot_bytes: int,
) -> tuple[list[tuple], bool, Exception | None]:
    """In the reader: the next events laid in `slot` (up to BATCH, or until one does not fit),
    with whether the events are all read, or the error that stopped them."""
    it = state.get("events")
    if it is None:
        it = state["events"] = iter(events())
    pos, end = slot * slot_bytes, (slot + 1) * slot_bytes
    headers: list[tuple] = []
    pending = state.pop("pending", None)  # the event that did not fit the last slot
    try:
        while len(headers) < BATCH:
            event = pending if pending is not None else next(it, None)
            pending = None
            if event is None:
                return headers, True, None
            index, log_ns, item = event
            raw = isinstance(item, bytes | bytearray | memoryview)
            bare, data = (None, item) if raw else split(item)
            if data is None:
                headers.append((index, log_ns, _INLINE, item))
            elif len(data) > slot_bytes:
                headers.append((index, log_ns, _INLINE, item))
            elif pos + len(data) > end:
                state["pending"] = event
                break
            else:
                memory[pos : pos + len(data)] = data
                pos += len(data)
                headers.append((index, log_ns, len(data), bare))
    except Exception as exc:  # noqa: BLE001 - raised in the import after the events before it
        return headers, True, exc
    return headers, False, None
