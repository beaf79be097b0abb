"""The chunk reader put in place of rosbags' gives what rosbags' own gives: the same messages in
the same order from bags rosbags writes, the same errors from chunks cut short."""

from __future__ import annotations

import random
import struct
from io import BytesIO
from types import SimpleNamespace

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2 import storage_mcap as rosbags_storage
from rosbags.typesys import Stores, get_typestore

from atn_data.importers import rosbags_mcap
from tests.fixtures.ros2_bags import write_ros2_bag


def test_the_installed_rosbags_is_one_checked():
    assert rosbags_mcap.install()
    assert rosbags_storage.msgsrc is rosbags_mcap.msgsrc
    assert rosbags_mcap.rosbags_msgsrc() is not rosbags_mcap.msgsrc


def test_an_unchecked_rosbags_keeps_its_own_reader(monkeypatch):
    monkeypatch.setattr(rosbags_storage, "msgsrc", rosbags_mcap.rosbags_msgsrc())
    monkeypatch.setattr(rosbags_mcap, "rosbags_version", lambda: "0.12.0")
    assert not rosbags_mcap.install()
    assert rosbags_storage.msgsrc is rosbags_mcap.rosbags_msgsrc()


def _shuffled_bag(path):
    """Two topics, times out of order and repeated, payloads large enough for many chunks
    whose time ranges overlap."""
    store = get_typestore(Stores.ROS2_HUMBLE)
    rng = random.Random(7)
    times = [1_000_000_000 + rng.randrange(0, 400) * 1_000_000 for _ in range(600)]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as bag:
        a = bag.add_connection("/a", "std_msgs/msg/String", typestore=store)
        b = bag.add_connection("/b", "std_msgs/msg/String", typestore=store)
        for i, t in enumerate(times):
            text = f"{i}:" + "x" * rng.randrange(1, 30_000)
            msg = store.types["std_msgs/msg/String"](data=text)
            bag.write(a if i % 3 else b, t, store.serialize_cdr(msg, "std_msgs/msg/String"))


def _read_all(bag, source, monkeypatch, **window):
    monkeypatch.setattr(rosbags_storage, "msgsrc", source)
    with Reader(bag) as reader:
        out = {}
        for conns in (reader.connections, reader.connections[:1], reader.connections[1:]):
            key = tuple(c.topic for c in conns)
            out[key] = [(c.topic, t, raw) for c, t, raw in reader.messages(conns, **window)]
    with open(next(bag.glob("*.mcap")), "rb") as f:
        chunks = len(make_reader(f).get_summary().chunk_indexes)
    return out, chunks


@pytest.mark.parametrize("window", [{}, {"start": 1_100_000_000, "stop": 1_250_000_000}])
def test_the_same_messages_in_the_same_order_as_rosbags(tmp_path, monkeypatch, window):
    _shuffled_bag(tmp_path / "shuffled")
    theirs, chunks = _read_all(
        tmp_path / "shuffled", rosbags_mcap.rosbags_msgsrc(), monkeypatch, **window
    )
    ours, _ = _read_all(tmp_path / "shuffled", rosbags_mcap.msgsrc, monkeypatch, **window)
    assert chunks >= 5  # each spanning most of the 0.4 s: they overlap
    assert sum(map(len, theirs.values())) > 300
    assert ours == theirs


def test_a_drive_reads_the_same_as_with_rosbags(tmp_path, monkeypatch):
    write_ros2_bag(tmp_path / "drive", profile="autoware", seconds=2.0, split=True)
    theirs, _ = _read_all(tmp_path / "drive", rosbags_mcap.rosbags_msgsrc(), monkeypatch)
    ours, _ = _read_all(tmp_path / "drive", rosbags_mcap.msgsrc, monkeypatch)
    assert ours == theirs


def _message(channel: int, t: int, data: bytes) -> bytes:
    return struct.pack("<BQHIQQ", 0x05, 22 + len(data), channel, 0, t, t) + data


def _record(op: int, body: bytes, length: int | None = None) -> bytes:
    return struct.pack("<BQ", op, len(body) if length is None else length) + body


GOOD = b"".join(
    [
        _message(1, 30, b"c"),
        _record(0x07, b"an index record between"),
        _message(2, 10, b"a"),
        _message(3, 10, b"not wanted"),
        _message(1, 10, b"b"),
        _message(2, 99, b"past stop"),
    ]
)
CHUNKS = {
    "messages and other records": GOOD,
    "a length cut short": GOOD + b"\x05\x10\x00",
    "a record past the end": GOOD + _message(1, 40, b"abcdef")[:-3],
    "a record shorter than its header": GOOD + _record(0x05, b"\x01\x00" * 5),
    "a skip past the end": GOOD + _record(0x07, b"xy", length=1000),
    "a skip past any seek": GOOD + _record(0x07, b"", length=2**64 - 1),
    "nothing": b"",
}


def _outcome(source, data: bytes):
    """What a msgsrc gives for a chunk of records `data` at byte 100 of a file: its messages,
    or its error's type and words."""
    chunk = SimpleNamespace(
        message_start_time=10,
        chunk_start_offset=100,
        compression="",
        compressed_size=len(data),
        uncompressed_size=len(data),
    )
    raw = b"\x00" * (100 + 9 + 24) + struct.pack("<I", 0) + b"\x00" * 12 + data
    conns = {1: "conn 1", 2: "conn 2"}
    try:
        return [tuple(m) for m in source(chunk, conns, 0, 50, BytesIO(raw))]
    except Exception as exc:  # noqa: BLE001 - the outcome compared, whatever it is
        return type(exc), str(exc)


@pytest.mark.parametrize("name", CHUNKS)
def test_a_damaged_chunk_fails_as_with_rosbags(name):
    theirs = _outcome(rosbags_mcap.rosbags_msgsrc(), CHUNKS[name])
    assert _outcome(rosbags_mcap.msgsrc, CHUNKS[name]) == theirs
    if name == "messages and other records":
        assert [m[2:] for m in theirs[1:]] == [("conn 2", b"a"), ("conn 1", b"b"), ("conn 1", b"c")]
