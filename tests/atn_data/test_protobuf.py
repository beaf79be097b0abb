"""The hand-written `foxglove.CompressedImage` encoder writes what the protobuf runtime writes."""

from __future__ import annotations

import numpy as np
import pytest
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

from atn_data.protobuf import encode_image, image_heads, image_parts, image_tail

T0 = 1_454_407_018_000_000_000


@pytest.mark.parametrize(
    "t", [0, 1, 999_999_999, 10**9, T0, T0 + 123_456_789, 2**63 - 1, -1, -(10**9) - 5]
)
@pytest.mark.parametrize(
    "data, fmt, frame_id", [(b"", "", ""), (b"\xff\xd8" * 100, "jpeg", "front"), (b"x", "png", "é")]
)
def test_encode_image_writes_what_protobuf_writes(t, data, fmt, frame_id):
    msg = CompressedImage(data=data, format=fmt, frame_id=frame_id)
    msg.timestamp.FromNanoseconds(t)
    want = msg.SerializeToString()
    assert encode_image(t, data, fmt, frame_id) == want
    assert encode_image(t, memoryview(bytearray(data)), fmt, frame_id) == want
    assert b"".join(image_parts(t, memoryview(bytearray(data)), fmt, frame_id)) == want


def test_image_parts_leave_the_frame_uncopied():
    frame = bytearray(b"\xff\xd8" * 50)
    head, data, tail = image_parts(T0, memoryview(frame), "jpeg", "front")
    frame[0] = 0
    assert bytes(data)[0] == 0  # a view of the caller's memory, not a copy
    parsed = CompressedImage.FromString(head + bytes(data) + tail)
    assert parsed.data == bytes(frame) and parsed.format == "jpeg" and parsed.frame_id == "front"


def test_image_heads_are_the_heads_of_image_parts():
    """Many frames' heads at once: times and sizes across every varint length, zero ones
    (fields left out), negative times (64-bit patterns)."""
    rng = np.random.default_rng(7)
    times = [0, 1, 999_999_999, 10**9, T0, 2**63 - 1, -1, -(10**9) - 5]
    times += rng.integers(-(2**62), 2**63 - 1, 300, dtype=np.int64).tolist()
    sizes = [0, 1, 127, 128, 16_383, 16_384, 2**21, 5]
    sizes += rng.integers(0, 70_000, 300).tolist()
    data = bytes(max(sizes))
    heads = image_heads(np.array(times), np.array(sizes))
    want = [image_parts(t, data[:n], "jpeg", "front")[0] for t, n in zip(times, sizes, strict=True)]
    assert heads == want
    assert image_heads(np.array([], dtype=np.int64), np.array([], dtype=np.int64)) == []
    assert image_tail("jpeg", "front") == image_parts(T0, b"x", "jpeg", "front")[2]


def test_every_varint_length_of_a_stamp_and_a_size_is_what_protobuf_writes():
    edges = [2**k + d for k in (7, 14, 21, 28, 35) for d in (-1, 0, 1)]  # seconds: to 9999
    data = b"\xff" * (2**21 + 1)
    for seconds in edges:
        for nanos in [e for e in edges if e < 10**9]:
            t = seconds * 10**9 + nanos
            for size in (127, 128, 16_383, 16_384, 2**21 - 1, 2**21):
                msg = CompressedImage(data=data[:size], format="jpeg", frame_id="front")
                msg.timestamp.FromNanoseconds(t)
                head = image_parts(t, data[:size], "jpeg", "front")[0]
                assert msg.SerializeToString().startswith(head), (t, size)
