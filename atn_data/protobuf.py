"""The camera topics' `foxglove.CompressedImage` payloads, encoded by hand.

Hand-written because the protobuf runtime copies a frame into the message and again into the
serialised string; this writes the same bytes (proto3 wire format, checked against
`SerializeToString` in tests/atn_data/test_protobuf.py) and can leave the frame uncopied
(`image_parts`), so `RecordingWriter.write_many` copies it once, into the chunk.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

_ONE_BYTE_VARINTS = [bytes((i,)) for i in range(0x80)]


def _varint(value: int) -> bytes:
    """Protobuf's base-128 varint of an int64/uint64 (negatives as their 64-bit pattern). The
    sizes a frame's header has (its length, its stamp's nanoseconds and seconds: 2-5 bytes)
    are laid out at once, not a byte at a time."""
    if 0 <= value < 0x80:
        return _ONE_BYTE_VARINTS[value]
    if 0 < value < 1 << 14:
        return bytes((value & 0x7F | 0x80, value >> 7))
    if 0 < value < 1 << 21:
        return bytes((value & 0x7F | 0x80, value >> 7 & 0x7F | 0x80, value >> 14))
    if 0 < value < 1 << 28:
        return bytes(
            (value & 0x7F | 0x80, value >> 7 & 0x7F | 0x80, value >> 14 & 0x7F | 0x80, value >> 21)
        )
    if 0 < value < 1 << 35:
        return bytes(
            (
                value & 0x7F | 0x80,
                value >> 7 & 0x7F | 0x80,
                value >> 14 & 0x7F | 0x80,
                value >> 21 & 0x7F | 0x80,
                value >> 28,
            )
        )
    value &= 0xFFFF_FFFF_FFFF_FFFF
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


@lru_cache(maxsize=64)
def _text_fields(fmt: str, frame_id: str) -> bytes:
    """The `format` and `frame_id` fields of a CompressedImage (left out when empty)."""
    out = b""
    for tag, text in ((b"\x1a", fmt), (b"\x22", frame_id)):
        if text:
            raw = text.encode()
            out += tag + _varint(len(raw)) + raw
    return out


def image_parts(
    log_time_ns: int, data: bytes | memoryview, fmt: str, frame_id: str
) -> tuple[bytes, bytes | memoryview, bytes]:
    """`encode_image` in three parts, `data` not copied: the fields before it, it (as bytes or
    a byte-wide memoryview), the fields after it. `write_many` takes such a tuple as a payload
    and copies `data` once, into the chunk."""
    seconds, nanos = divmod(int(log_time_ns), 1_000_000_000)  # Timestamp.FromNanoseconds
    stamp = (b"\x08" + _varint(seconds) if seconds else b"") + (
        b"\x10" + _varint(nanos) if nanos else b""
    )
    head = b"\x0a" + _varint(len(stamp)) + stamp
    view = memoryview(data)
    if not view.nbytes:
        return head, b"", _text_fields(fmt, frame_id)
    if not isinstance(data, bytes):
        data = view.cast("B") if view.format != "B" or view.ndim != 1 else view
    return head + b"\x12" + _varint(view.nbytes), data, _text_fields(fmt, frame_id)


def image_tail(fmt: str, frame_id: str) -> bytes:
    """`image_parts`' last part: the fields after the frame's bytes."""
    return _text_fields(fmt, frame_id)


def image_heads(log_times_ns: np.ndarray, sizes: np.ndarray) -> list[bytes]:
    """`image_parts`' first part for many frames at once (the same bytes): the timestamp and
    the data field's tag and length, each frame's fields laid out in one array and its bytes
    cut out by a mask, instead of a varint at a time."""
    t = np.asarray(log_times_ns, dtype=np.int64)
    seconds, nanos = np.divmod(t, 1_000_000_000)  # Timestamp.FromNanoseconds, as divmod
    sizes = np.asarray(sizes, dtype=np.int64)
    sec_bytes, sec_len = _varints(seconds)
    nano_bytes, nano_len = _varints(nanos)
    size_bytes, size_len = _varints(sizes)
    sec_len = np.where(seconds != 0, sec_len + 1, 0)  # with its tag; left out when zero
    nano_len = np.where(nanos != 0, nano_len + 1, 0)
    size_len = np.where(sizes != 0, size_len + 1, 0)
    n = len(t)
    fields = np.zeros((n, 2 + 11 + 11 + 11), dtype=np.uint8)
    used = np.zeros(fields.shape, dtype=bool)
    fields[:, 0], fields[:, 1] = 0x0A, sec_len + nano_len  # the Timestamp: < 128 bytes
    used[:, :2] = True
    for start, tag, body, length in (
        (2, 0x08, sec_bytes, sec_len),
        (13, 0x10, nano_bytes, nano_len),
        (24, 0x12, size_bytes, size_len),
    ):
        fields[:, start] = tag
        fields[:, start + 1 : start + 11] = body
        used[:, start : start + 11] = np.arange(11) < length[:, None]
    blob = fields[used].tobytes()
    ends = np.cumsum(used.sum(axis=1)).tolist()
    return [blob[a:b] for a, b in zip([0, *ends], ends, strict=False)]


def _varints(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`_varint` of each int64 (negatives as their 64-bit pattern): (n, 10) bytes, the first
    `length` of each row used, and the lengths."""
    v = np.asarray(values, dtype=np.int64).view(np.uint64)
    groups = np.stack([(v >> np.uint64(7 * i)) & np.uint64(0x7F) for i in range(10)], axis=1)
    length = 1 + (np.stack([v >> np.uint64(7 * i) for i in range(1, 10)], axis=1) != 0).sum(1)
    more = np.arange(10) < (length - 1)[:, None]  # every byte but the last has the high bit
    return (groups | (more.astype(np.uint64) << np.uint64(7))).astype(np.uint8), length


def encode_image(log_time_ns: int, data: bytes | memoryview, fmt: str, frame_id: str) -> bytes:
    """Serialise one `foxglove.CompressedImage`: the bytes protobuf writes (proto3 fields in
    number order, defaults left out, the timestamp always present), `data` (any bytes-like)
    copied once."""
    return b"".join(image_parts(log_time_ns, data, fmt, frame_id))
