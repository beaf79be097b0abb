"""`FieldReader` against rosbags: the same stamp and numbers from the same bytes, in CDR's two
byte orders and in ROS 1's format, at every string length (CDR's alignment after it), and no
answer where rosbags refuses the message or where the layout is one only rosbags reads."""

from __future__ import annotations

import random

import numpy as np
import pytest
from rosbags.interfaces import Nodetype

from atn_data.importers.message_fields import FieldReader
from tests.fixtures import ros_bags
from tests.fixtures.ros2_bags import typestore

CASES = {
    "sensor_msgs/msg/Imu": ["angular_velocity.z", "linear_acceleration.x"],
    "autoware_vehicle_msgs/msg/SteeringReport": ["steering_tire_angle"],
    "autoware_vehicle_msgs/msg/VelocityReport": ["longitudinal_velocity", "heading_rate"],
    "ackermann_msgs/msg/AckermannDriveStamped": ["drive.speed", "drive.steering_angle"],
    "std_msgs/msg/Float64": ["data"],
    "nav_msgs/msg/Odometry": ["twist.twist.angular.z", "pose.pose.position.x"],
    "geometry_msgs/msg/TwistStamped": ["twist.linear.x"],
    "std_msgs/msg/Bool": ["data"],
    "std_msgs/msg/Byte": ["data"],
    "std_msgs/msg/Char": ["data"],
    "std_msgs/msg/Int8": ["data"],
    "std_msgs/msg/UInt64": ["data"],
}


ROS1_CASES = {
    "sensor_msgs/msg/Imu": ["linear_acceleration.x", "angular_velocity.z"],
    "dbw_mkz_msgs/msg/SteeringReport": ["steering_wheel_angle", "speed"],
    "geometry_msgs/msg/TwistStamped": ["twist.angular.z"],
    "std_msgs/msg/Float32": ["data"],
}


@pytest.fixture(scope="module")
def store():
    return typestore()


@pytest.fixture(scope="module")
def ros1_store():
    return ros_bags.typestore()


def _message(store, typ: str, rng: random.Random):
    """A message of `typ` with random values and strings of 0-8 characters."""
    values = []
    for _name, (kind, desc) in store.fielddefs[typ][1]:
        if kind == Nodetype.NAME:
            values.append(_message(store, desc, rng))
        elif kind == Nodetype.ARRAY:
            values.append(np.array([rng.uniform(-1, 1) for _ in range(desc[1])]))
        elif desc[0] == "string":
            values.append("é" * rng.randrange(0, 9))
        elif desc[0] == "bool":
            values.append(rng.random() < 0.5)
        elif desc[0].startswith("float"):
            values.append(rng.uniform(-50, 50))
        elif desc[0] in ("char", "uint8") or desc[0].startswith("uint"):
            values.append(rng.randrange(0, 256))
        else:  # signed: byte, int8..int64
            values.append(rng.randrange(-128, 128))
    return store.types[typ](*values)


def _wanted(msg, paths: list[str]) -> list:
    out = []
    for dotted in paths:
        value = msg
        for part in dotted.split("."):
            value = getattr(value, part)
        out.append(value)
    return out


def _stamp_paths(msg) -> list[str]:
    if hasattr(msg, "header"):
        return ["header.stamp.sec", "header.stamp.nanosec"]
    return ["stamp.sec", "stamp.nanosec"] if hasattr(msg, "stamp") else []


@pytest.mark.parametrize("typ", sorted(CASES))
def test_the_numbers_are_rosbags_numbers_in_both_byte_orders(store, typ):
    reader = FieldReader.build(typ, CASES[typ], store.fielddefs)
    assert reader is not None
    rng = random.Random(typ)
    for _ in range(60):
        msg = _message(store, typ, rng)
        for little in (True, False):
            raw = bytes(store.serialize_cdr(msg, typ, little_endian=little))
            back = store.deserialize_cdr(raw, typ)
            assert reader.read(raw) == _wanted(back, _stamp_paths(back) + CASES[typ])
            stamp = _stamp_paths(back)
            assert reader.stamp == (stamp[0].removesuffix(".sec") if stamp else "")


def _rosbags_reads(store, raw: bytes, typ: str) -> bool:
    try:
        store.deserialize_cdr(raw, typ)
    except Exception:  # noqa: BLE001 - any refusal
        return False
    return True


@pytest.mark.parametrize("typ", sorted(CASES))
def test_a_message_cut_short_or_with_bytes_past_its_end_is_read_only_as_rosbags_reads_it(
    store, typ
):
    reader = FieldReader.build(typ, CASES[typ], store.fielddefs)
    rng = random.Random(f"cut {typ}")
    refused = 0
    for _ in range(20):
        raw = bytes(store.serialize_cdr(_message(store, typ, rng), typ))
        for bad in (*(raw[:-n] for n in (1, 2, 3, 4, 5, 8, 9)), *(raw + b"\0" * n for n in (3, 4))):
            got = reader.read(bad)
            if _rosbags_reads(store, bad, typ):  # only padding cut off, or added
                back = store.deserialize_cdr(bad, typ)
                assert got == _wanted(back, _stamp_paths(back) + CASES[typ])
            else:
                assert got is None
                refused += 1
    assert refused  # the cuts did reach into the fields


def test_a_string_without_its_terminator_or_not_utf8_is_left_to_rosbags(store):
    typ = "sensor_msgs/msg/Imu"
    reader = FieldReader.build(typ, CASES[typ], store.fielddefs)
    msg = _message(store, typ, random.Random(3))
    msg.header.frame_id = "imu"
    raw = bytearray(store.serialize_cdr(msg, typ))
    assert reader.read(bytes(raw)) is not None
    at = raw.index(b"imu\0")
    for damaged in (raw[: at + 3] + b"!" + raw[at + 4 :], raw[:at] + b"\xff" + raw[at + 1 :]):
        assert reader.read(bytes(damaged)) is None
        assert not _rosbags_reads(store, bytes(damaged), typ)
    assert reader.read(b"\x01\x00" + bytes(raw[2:])) is None  # not a CDR encapsulation


def test_layouts_only_rosbags_reads_have_no_reader(store):
    defs = store.fielddefs
    # a sequence before the field (its alignment is rosbags' own rule)
    assert FieldReader.build("sensor_msgs/msg/JointState", ["header.stamp.sec"], defs) is None
    assert FieldReader.build("sensor_msgs/msg/Imu", ["header.frame_id"], defs) is None  # a string
    assert FieldReader.build("sensor_msgs/msg/Imu", ["orientation_covariance"], defs) is None
    assert FieldReader.build("sensor_msgs/msg/Imu", ["no.such"], defs) is None
    assert FieldReader.build("no_pkg/msg/Missing", ["data"], defs) is None
    # the same field asked for twice, or a stamp part asked for as a field
    assert FieldReader.build("std_msgs/msg/Float64", ["data", "data"], defs) is None
    imu = FieldReader.build("sensor_msgs/msg/Imu", ["header.stamp.sec"], defs)
    assert imu is None


@pytest.mark.parametrize("typ", sorted(ROS1_CASES))
def test_ros1_numbers_are_rosbags_numbers(ros1_store, typ):
    reader = FieldReader.build(typ, ROS1_CASES[typ], ros1_store.fielddefs, ros1=True)
    assert reader is not None
    rng = random.Random(typ)
    for _ in range(60):
        raw = bytes(ros1_store.serialize_ros1(_message(ros1_store, typ, rng), typ))
        back = ros1_store.deserialize_ros1(raw, typ)
        assert reader.read(raw) == _wanted(back, _stamp_paths(back) + ROS1_CASES[typ])


@pytest.mark.parametrize("typ", sorted(ROS1_CASES))
def test_a_ros1_message_of_any_other_size_is_left_to_rosbags(ros1_store, typ):
    """ROS 1 has no padding: a byte short or a byte over is a message rosbags refuses."""
    reader = FieldReader.build(typ, ROS1_CASES[typ], ros1_store.fielddefs, ros1=True)
    rng = random.Random(f"cut {typ}")
    for _ in range(20):
        raw = bytes(ros1_store.serialize_ros1(_message(ros1_store, typ, rng), typ))
        for bad in (raw[:-1], raw[:-4], raw + b"\0", raw + b"\0" * 4):
            assert reader.read(bad) is None
            with pytest.raises(Exception):  # noqa: B017 - rosbags' own error, any
                ros1_store.deserialize_ros1(bad, typ)


def test_a_ros1_frame_id_not_utf8_is_left_to_rosbags(ros1_store):
    typ = "sensor_msgs/msg/Imu"
    reader = FieldReader.build(typ, ROS1_CASES[typ], ros1_store.fielddefs, ros1=True)
    msg = _message(ros1_store, typ, random.Random(4))
    msg.header.frame_id = "imu"
    raw = bytearray(ros1_store.serialize_ros1(msg, typ))
    assert reader.read(bytes(raw)) is not None
    at = raw.index(b"imu")
    damaged = bytes(raw[:at] + b"\xff" + raw[at + 1 :])
    assert reader.read(damaged) is None
    with pytest.raises(Exception):  # noqa: B017 - rosbags' own error, any
        ros1_store.deserialize_ros1(damaged, typ)


@pytest.mark.parametrize("ros1", [False, True])
def test_a_reader_that_has_read_others_answers_as_a_new_one(store, ros1_store, ros1):
    """Messages read one after another (the layout of the last one kept and tried first) get
    the answers a reader reading each first gets: same sizes with other strings, strings not
    UTF-8, terminators gone, other byte orders, other sizes."""
    use = ros1_store if ros1 else store
    typ = "sensor_msgs/msg/Imu"
    fields = (ROS1_CASES if ros1 else CASES)[typ]
    kept = FieldReader.build(typ, fields, use.fielddefs, ros1=ros1)
    rng = random.Random(f"kept {ros1}")
    answered = 0
    for _ in range(400):
        msg = _message(use, typ, rng)
        msg.header.frame_id = rng.choice(["imu", "gps", "imü", "base_link"])
        if ros1:
            raw = bytearray(use.serialize_ros1(msg, typ))
        else:
            raw = bytearray(use.serialize_cdr(msg, typ, little_endian=rng.random() < 0.8))
        at = raw.index(msg.header.frame_id.encode())
        damage = rng.random()
        if damage < 0.1:
            raw[at] = 0xFF  # not UTF-8
        elif damage < 0.2 and not ros1:
            raw[at + len(msg.header.frame_id.encode())] = 0x21  # no terminator
        elif damage < 0.25:
            raw = raw[:-1]
        got = kept.read(bytes(raw))
        assert got == FieldReader.build(typ, fields, use.fielddefs, ros1=ros1).read(bytes(raw))
        answered += got is not None
    assert 250 < answered < 400
