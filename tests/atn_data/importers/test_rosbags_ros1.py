"""The ROS1 message reading put in place of rosbags' gives what rosbags' own gives: the same
messages in the same order, and the same error from a damaged record."""

from __future__ import annotations

import random

import pytest
from rosbags.rosbag1 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

from atn_data.importers import rosbags_ros1
from tests.fixtures.ros_bags import write_udacity_bag


def test_the_installed_rosbags_is_one_checked():
    assert rosbags_ros1.checked()


def _outcome(path, ours: bool, **window):
    """Every message of the bag, of its first connection, of the others (or the error that
    stopped one), read by ours or by rosbags'."""
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - a bag neither side opens
        return ("open", type(exc), str(exc))
    out = []
    try:
        conns = reader.connections
        for subset in (conns, conns[:1], conns[1:]):
            read = rosbags_ros1.messages if ours else Reader.messages
            try:
                out.append([(c.id, t, raw) for c, t, raw in read(reader, subset, **window)])
            except Exception as exc:  # noqa: BLE001 - the outcome compared, whatever it is
                out.append((type(exc), str(exc)))
    finally:
        reader.close()
    return out


def _shuffled_bag(path, compression=None):
    """Three topics, times out of order and repeated, chunks of ~20 KB whose times overlap."""
    store = get_typestore(Stores.ROS1_NOETIC)
    rng = random.Random(11)
    string = store.types["std_msgs/msg/String"]
    with Writer(path) as bag:
        bag.chunk_threshold = 20_000
        conns = [
            bag.add_connection(f"/t{k}", string.__msgtype__, typestore=store) for k in range(3)
        ]
        for i in range(500):
            t = 1_000_000_000 + rng.randrange(0, 300) * 1_000_000
            msg = string(data=f"{i}:" + "x" * rng.randrange(0, 2_000))
            bag.write(conns[i % 3], t, store.serialize_ros1(msg, string.__msgtype__))


@pytest.mark.parametrize("window", [{}, {"start": 1_050_000_000, "stop": 1_200_000_000}])
def test_the_same_messages_in_the_same_order_as_rosbags(tmp_path, window):
    path = tmp_path / "shuffled.bag"
    _shuffled_bag(path)
    theirs = _outcome(path, False, **window)
    assert sum(map(len, theirs)) > 300
    assert _outcome(path, True, **window) == theirs


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_a_udacity_bag_reads_the_same_as_with_rosbags(tmp_path, compression):
    path = tmp_path / "HMB_1.bag"
    write_udacity_bag(path, seconds=1.0, compression=compression)
    assert _outcome(path, True) == _outcome(path, False)


def test_damaged_records_fail_as_with_rosbags(tmp_path):
    """Bytes of the chunks' records changed at random: each damaged bag reads the same, or
    fails with the same error, either way."""
    path = tmp_path / "shuffled.bag"
    _shuffled_bag(path)
    clean = path.read_bytes()
    reader = Reader(path)
    reader.open()
    spans = [(c.datapos, c.datapos + c.datasize) for c in reader.chunks.values()]
    reader.close()
    rng = random.Random(5)
    differ = 0
    for k in range(120):
        lo, hi = spans[k % len(spans)]
        data = bytearray(clean)
        for _ in range(rng.choice((1, 3))):
            data[rng.randrange(lo, min(hi, lo + 400))] = rng.randrange(256)  # near a record start
        bad = tmp_path / f"bad{k}.bag"
        bad.write_bytes(bytes(data))
        theirs = _outcome(bad, False)
        assert _outcome(bad, True) == theirs, k
        differ += theirs != _outcome(path, False)
        bad.unlink()
    assert differ > 20  # the damage was read, not missed
