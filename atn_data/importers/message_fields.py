"""A message's stamp and a few numbers read straight out of its serialized bytes (ROS 2's CDR
or ROS 1's format), for the bag imports' signal topics (a drive's IMU, steering and velocity
reports, many per camera frame).

Written by hand because no library reads part of a message: rosbags builds all of it (an
Imu's three covariance arrays, its nested objects), much of the importing thread's work.
The layout is taken from the bag's message definitions, and is what rosbags reads: in CDR,
every primitive at its natural alignment counted from after the 4-byte encapsulation header,
strings ending in a NUL; in ROS 1, everything packed, little-endian. Only layouts without
sequences are read here (a CDR sequence's alignment is rosbags' own rule); for any other, and
for any message that does not fit its layout whole, `read` answers None and the caller
decodes the message with rosbags, which then says what is wrong with it."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

# A primitive -> struct code, as rosbags reads it (its `byte` signed); CDR aligns it to its size.
_CODES = {
    "bool": "?", "byte": "b", "char": "B", "int8": "b", "uint8": "B", "int16": "h",
    "uint16": "H", "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q",
    "float32": "f", "float64": "d",
}  # fmt: skip
_STRING = None  # a segment that is a string: its length read from the message
_MAX_LEAVES = 4096  # a layout longer than this (large fixed arrays of messages) is not read here
_U32 = {"<": struct.Struct("<I"), ">": struct.Struct(">I")}


class _NotHere(Exception):
    """The layout has what this module does not read (rosbags reads it)."""


@dataclass(frozen=True)
class _Block:
    """Fixed-size fields laid one after another: where the block starts is aligned to `align`,
    and `codes` reads the wanted fields (each into its slot) with padding between them."""

    align: int
    size: int
    codes: str
    slots: tuple[int, ...]
    offsets: tuple[int, ...] = ()  # each wanted field's offset in the block, and its code
    fields: str = ""


class FieldReader:
    """Reads, for one message type, its stamp (`header.stamp`, or a top-level `stamp`; which
    one is `stamp`, "" for none) and the numbers at `fields` (dotted paths, as a role names
    them)."""

    def __init__(self, segments: list, wanted: int, stamp: str, ros1: bool) -> None:
        self._wanted, self.stamp, self._ros1 = wanted, stamp, ros1
        self._last: _Laid | None = None  # the layout of the last message read
        self._plans = {
            end: [seg if seg is _STRING else _compiled(seg, end) for seg in segments]
            for end in "<>"
        }

    @classmethod
    def build(
        cls, msgtype: str, fields: list[str], fielddefs: dict, ros1: bool = False
    ) -> FieldReader | None:
        """The reader for `msgtype`'s `fields` (in ROS 1's format where `ros1`), or None where
        the layout is one read only by rosbags (a sequence, a wide string, a field not a
        number, a definition missing)."""
        try:
            stamp = _stamp_path(msgtype, fielddefs)
            paths = [*stamp, *fields]
            leaves: list = []
            _flatten(msgtype, "", fielddefs, leaves)
        except _NotHere:
            return None
        slot_of = {path: i for i, path in enumerate(paths)}
        numbers = {path for path, code, count in leaves if code is not _STRING and count == 1}
        if len(slot_of) != len(paths) or not numbers.issuperset(paths):
            return None
        stamp_path = stamp[0].rsplit(".", 1)[0] if stamp else ""
        return cls(_segments(leaves, slot_of, not ros1), len(paths), stamp_path, ros1)

    def read(self, raw: bytes) -> list | None:
        """The stamp's seconds and nanoseconds (where it has one) and the fields' values, in
        order; None where `raw` is not one message of this layout, whole."""
        layout = self._last
        if layout is not None:
            got = layout.read(raw)
            if got is not None:
                return got
        got, layout = self._walk(raw)
        if layout is not None:
            self._last = layout
        return got

    def _walk(self, raw: bytes) -> tuple[list | None, _Laid | None]:
        """`read` segment by segment, and the message's layout (`_Laid`) where it is read."""
        if self._ros1:
            plan, end, base = self._plans["<"], "<", 0
        elif raw[:2] == b"\x00\x01":
            plan, end, base = self._plans["<"], "<", 4
        elif raw[:2] == b"\x00\x00":
            plan, end, base = self._plans[">"], ">", 4
        else:
            return None, None
        values: list = [None] * self._wanted
        pos, size, cdr = 0, len(raw) - base, not self._ros1
        strings: list[tuple[int, int, bytes]] = []
        fields: list[tuple[int, str, int]] = []
        try:
            for seg in plan:
                if seg is _STRING:
                    if cdr:
                        pos = (pos + 3) & -4
                    length = _U32[end].unpack_from(raw, base + pos)[0]
                    stop = pos + 4 + length
                    if stop > size or (cdr and (length < 1 or raw[base + stop - 1] != 0)):
                        return None, None
                    text = raw[base + pos + 4 : base + stop - cdr]
                    text.decode()  # as rosbags: UTF-8
                    strings.append((base + pos, length, text))
                    pos = stop
                    continue
                align, length, unpack, slots, wanted = seg
                pos = (pos + align - 1) & -align
                if pos + length > size:
                    return None, None
                if slots:
                    for slot, value in zip(slots, unpack(raw, base + pos), strict=True):
                        values[slot] = value
                    fields += [(base + pos + at, code, slot) for at, code, slot in wanted]
                pos += length
        except (struct.error, UnicodeDecodeError):
            return None, None
        # what rosbags refuses as a size mismatch: more than CDR's padding left over, or in
        # ROS 1 any byte at all
        if (pos + 3 < size) if cdr else (pos != size):
            return None, None
        return values, _Laid(raw[:base], len(raw), end, cdr, strings, fields, self._wanted)


class _Laid:
    """Where one message's wanted fields lay: a message of the same size, header and string
    lengths lays them there too (the walk's every offset follows from those), so its fields
    are read with one unpack. Each string is still checked as the walk checks it (its NUL in
    CDR, its UTF-8), the bytes last seen at its place taken as read."""

    def __init__(self, head, size, end, cdr, strings, fields, wanted) -> None:
        self.head, self.size, self.cdr, self.wanted = head, size, cdr, wanted
        self.u32 = _U32[end].unpack_from
        self.strings = [[at, length, text] for at, length, text in strings]
        fields = sorted(fields)  # by offset
        fmt, read_to = end, 0
        for at, code, _ in fields:
            fmt += f"{at - read_to}x{code}" if at > read_to else code
            read_to = at + struct.calcsize(code)
        self.unpack = struct.Struct(fmt).unpack_from
        self.slots = [slot for _, _, slot in fields]

    def read(self, raw: bytes) -> list | None:
        if len(raw) != self.size or raw[: len(self.head)] != self.head:
            return None
        for string in self.strings:
            at, length, text = string
            if self.u32(raw, at)[0] != length:
                return None
            stop = at + 4 + length
            if self.cdr and raw[stop - 1] != 0:
                return None
            now = raw[at + 4 : stop - self.cdr]
            if now != text:
                try:
                    now.decode()
                except UnicodeDecodeError:
                    return None
                string[2] = now
        values: list = [None] * self.wanted
        for slot, value in zip(self.slots, self.unpack(raw, 0), strict=True):
            values[slot] = value
        return values


def _compiled(block: _Block, end: str) -> tuple:
    unpack = struct.Struct(end + block.codes).unpack_from if block.slots else None
    wanted = tuple(zip(block.offsets, block.fields, block.slots, strict=True))
    return block.align, block.size, unpack, block.slots, wanted


def _stamp_path(msgtype: str, fielddefs: dict) -> list[str]:
    """The paths of the stamp's seconds and nanoseconds, as `ros2.stamp_ns` finds the stamp;
    none where the type has no stamp."""
    fields = _fields(msgtype, fielddefs)
    header = fields.get("header")
    if header is not None:
        if header[0] != _nodetype().NAME or "stamp" not in _fields(header[1], fielddefs):
            raise _NotHere  # a header of its own kind: the full decode decides
        return _time_paths("header.stamp", _fields(header[1], fielddefs)["stamp"], fielddefs)
    if "stamp" in fields:
        return _time_paths("stamp", fields["stamp"], fielddefs)
    return []


def _time_paths(path: str, desc: tuple, fielddefs: dict) -> list[str]:
    if desc[0] != _nodetype().NAME:
        raise _NotHere
    time = _fields(desc[1], fielddefs)
    for part in ("sec", "nanosec"):
        kind = time.get(part)
        if kind is None or kind[0] != _nodetype().BASE or kind[1][0] not in _CODES:
            raise _NotHere
    return [f"{path}.sec", f"{path}.nanosec"]


def _fields(msgtype: str, fielddefs: dict) -> dict:
    if msgtype not in fielddefs:
        raise _NotHere
    return dict(fielddefs[msgtype][1])


def _nodetype():
    from rosbags.interfaces import Nodetype

    return Nodetype


def _flatten(msgtype: str, prefix: str, fielddefs: dict, leaves: list) -> None:
    """The layout's leaves in order: (path, struct code or _STRING, count)."""
    node = _nodetype()
    for name, (kind, desc) in _fields(msgtype, fielddefs).items():
        path = f"{prefix}{name}"
        if len(leaves) > _MAX_LEAVES:
            raise _NotHere
        if kind == node.NAME:
            _flatten(desc, f"{path}.", fielddefs, leaves)
        elif kind == node.BASE:
            leaves.append((path, *_leaf(desc[0]), 1))
        elif kind == node.ARRAY:
            (sub_kind, sub), count = desc
            if sub_kind == node.NAME:
                for i in range(count):
                    _flatten(sub, f"{path}[{i}].", fielddefs, leaves)
            elif sub_kind == node.BASE and sub[0] in _CODES:
                leaves.append((path, _CODES[sub[0]], count))
            elif sub_kind == node.BASE and sub[0] == "string":
                leaves.extend((f"{path}[{i}]", _STRING, 1) for i in range(count))
            else:
                raise _NotHere
        else:  # a sequence
            raise _NotHere


def _leaf(basename: str) -> tuple:
    if basename == "string":
        return (_STRING,)
    if basename not in _CODES:  # float128, wstring
        raise _NotHere
    return (_CODES[basename],)


@dataclass
class _Open:
    """A block being laid out: its alignment and size so far; the codes reading its wanted
    fields, up to `read_to`, and their slots."""

    align: int
    size: int = 0
    codes: str = ""
    read_to: int = 0
    slots: list[int] = field(default_factory=list)
    offsets: list[int] = field(default_factory=list)
    fields: str = ""

    def add(self, align: int, code: str, count: int, slot: int | None) -> None:
        width = struct.calcsize(code)
        offset = (self.size + align - 1) & -align
        if slot is not None:
            gap = offset - self.read_to
            self.codes += f"{gap}x{code}" if gap else code
            self.slots.append(slot)
            self.offsets.append(offset)
            self.fields += code
            self.read_to = offset + width
        self.size = offset + width * count

    def closed(self) -> _Block:
        slots, offsets = tuple(self.slots), tuple(self.offsets)
        return _Block(self.align, self.size, self.codes, slots, offsets, self.fields)


def _segments(leaves: list, slot_of: dict[str, int], aligned: bool) -> list:
    """The leaves as strings and blocks: a leaf joins the block before it when its alignment
    (its size where `aligned`, else 1) is at most the block's (the block's start aligned, so
    is the leaf at its offset there)."""
    segments: list = []
    block: _Open | None = None
    for path, code, count in leaves:
        align = 0 if code is _STRING else struct.calcsize(code) if aligned else 1
        if block is not None and (code is _STRING or align > block.align):
            segments.append(block.closed())
            block = None
        if code is _STRING:
            segments.append(_STRING)
            continue
        if block is None:
            block = _Open(align)
        block.add(align, code, count, slot_of.get(path))
    if block is not None:
        segments.append(block.closed())
    return segments
