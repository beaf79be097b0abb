"""ROS 2 bags written by other tools or damaged: each is one error naming the bag and the
problem (never a traceback, never frames of two cameras or two clocks mixed), and the valid
but unusual ones (simulator and USB camera encodings, the metadata file named) import."""

from __future__ import annotations

import sqlite3

import cv2
import numpy as np
import pytest

from atn_data.errors import (
    AmbiguousRoleError,
    BadFieldError,
    EmptyRecordingError,
    UnknownFormatError,
    UnsafePathError,
)
from atn_data.importers import ImportOptions, discover
from atn_data.importers.ros2 import ROS2, describe_bag
from atn_data.importers.topic_map import load_topic_map
from atn_data.layout import CAMERA_FRONT, STEERING
from atn_data.reader import RecordingReader
from tests.fixtures.lerobot_v3 import write_lerobot_v3
from tests.fixtures.ros2_bags import msgdef, typestore, write_events

T0 = 1_735_000_000 * 10**9
CAM = "/camera/image_raw/compressed"
RAW = "/camera/image_raw"
STEER = "/ackermann_cmd"
CI, IMG, ACK = (
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/Image",
    "ackermann_msgs/msg/AckermannDriveStamped",
)


@pytest.fixture(scope="module")
def store():
    return typestore()


def _header(store, ns: int, frame_id: str = "camera"):
    t = store.types
    stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _jpeg(i: int) -> np.ndarray:
    img = np.full((24, 32, 3), 40 + 10 * i, np.uint8)
    return np.frombuffer(cv2.imencode(".jpg", img)[1].tobytes(), np.uint8)


def _frame(store, ns: int, i: int, frame_id: str = "camera"):
    return store.types[CI](header=_header(store, ns, frame_id), format="jpeg", data=_jpeg(i))


def _steer(store, ns: int, rad: float = 0.1):
    t = store.types
    drive = t["ackermann_msgs/msg/AckermannDrive"](
        steering_angle=rad, steering_angle_velocity=0.0, speed=5.0, acceleration=0.0, jerk=0.0
    )
    return t[ACK](header=_header(store, ns, "base_link"), drive=drive)


def _drive(store, n: int = 6, stamps=None) -> list[tuple]:
    """(log, topic, type, msg): a camera at 10 Hz (header stamps `stamps`, else the log
    times) and ackermann steering beside each frame."""
    out = []
    for i in range(n):
        t = T0 + i * 10**8
        out.append((t, CAM, CI, _frame(store, stamps[i] if stamps else t, i)))
        out.append((t + 1, STEER, ACK, _steer(store, t + 1)))
    return out


def _mcap(path, store, events, channel=lambda topic, typ, msg: 0, data_of=None) -> None:
    """A bare MCAP as ros2 bag record writes one (profile ros2, ros2msg schemas, CDR), written
    with the mcap library; `channel` splits a topic over channels of its own; `data_of(log
    time, CDR bytes)` gives the bytes written instead (a damaged message)."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="rosbag2")
        schemas, channels = {}, {}
        for t, topic, typ, msg in sorted(events, key=lambda e: e[0]):
            if typ not in schemas:
                schemas[typ] = w.register_schema(typ, "ros2msg", msgdef(store, typ).encode())
            key = (topic, typ, channel(topic, typ, msg))
            if key not in channels:
                channels[key] = w.register_channel(topic, "cdr", schemas[typ], {})
            data = bytes(store.serialize_cdr(msg, typ))
            data = data_of(t, data) if data_of else data
            w.add_message(channels[key], log_time=t, publish_time=t, data=data)
        w.finish()


def _import(src, out, **options):
    (job,) = ROS2.jobs(src)
    return ROS2.run(job, out / job.output_name, ImportOptions(**options), None)


def test_a_camera_topic_carrying_a_second_type_is_named_not_a_traceback(store, tmp_path):
    text = store.types["std_msgs/msg/String"](data="not a frame")
    events = [*_drive(store), (T0 + 5, CAM, "std_msgs/msg/String", text)]
    bag = tmp_path / "two_types.mcap"
    _mcap(bag, store, events)
    with pytest.raises(BadFieldError, match=f"{CAM} carries messages of 2 types") as err:
        _import(bag, tmp_path / "out")
    assert err.value.path == bag
    assert not (tmp_path / "out").exists()


def test_a_log_time_that_is_not_an_integer_is_one_error_in_import_and_info(store, tmp_path):
    bag = tmp_path / "sqlite_bag"
    write_events(bag, _drive(store), storage="sqlite3")
    with sqlite3.connect(bag / "sqlite_bag_0.db3") as con:  # SQLite keeps any value's type
        con.execute("UPDATE messages SET timestamp = 'soon' WHERE id = 3")
    for call in (lambda: describe_bag(bag), lambda: _import(bag, tmp_path / "out")):
        with pytest.raises(BadFieldError, match="log time 'soon': not nanoseconds") as err:
            call()
        assert err.value.path == bag


def test_two_cameras_on_one_topic_are_refused_not_interleaved(store, tmp_path):
    events = _drive(store)
    for i in range(6):
        t = T0 + i * 10**8 + 50_000_000
        events.append((t, CAM, CI, _frame(store, t, i, "rear_camera")))
    bag = tmp_path / "two_cameras.mcap"
    _mcap(bag, store, events, channel=lambda topic, typ, msg: msg.header.frame_id)
    with pytest.raises(BadFieldError, match="frames of two cameras .*'camera'.*'rear_camera'"):
        _import(bag, tmp_path / "out")


def test_header_stamps_that_go_backwards_are_refused_and_log_times_import(store, tmp_path):
    bag = tmp_path / "backwards"
    stamps = [T0 + (10 - i) * 10**8 for i in range(6)]
    write_events(bag, _drive(store, stamps=stamps))
    with pytest.raises(BadFieldError, match="header times of 5 of 6 frames do not advance"):
        _import(bag, tmp_path / "out")
    assert _import(bag, tmp_path / "out", time_source="log").frames == 6


def test_a_repeated_stamp_is_skipped_and_counted(store, tmp_path):
    bag = tmp_path / "repeated"
    stamps = [T0 + i * 10**8 for i in range(6)]
    stamps[3] = stamps[2]
    write_events(bag, _drive(store, stamps=stamps))
    res = _import(bag, tmp_path / "out")
    assert res.frames == 5
    assert res.skipped == {f"{CAM} messages whose header time does not increase": 1}


def test_camera_and_steering_stamps_of_other_clocks_are_refused(store, tmp_path):
    bag = tmp_path / "clocks"
    stamps = [10**9 + i * 10**8 for i in range(6)]  # a camera stamping in seconds since boot
    write_events(bag, _drive(store, stamps=stamps))
    with pytest.raises(BadFieldError, match="do not overlap: their clocks differ"):
        _import(bag, tmp_path / "out")
    assert _import(bag, tmp_path / "out", time_source="log").frames == 6


def _raw(store, ns: int, encoding: str, data: bytes, w: int, h: int, step: int):
    return store.types[IMG](
        header=_header(store, ns), height=h, width=w, encoding=encoding, is_bigendian=0,
        step=step, data=np.frombuffer(data, np.uint8),
    )  # fmt: skip


BGR = (30, 120, 210)  # blue, green, red of every pixel of the 4-channel frames


def _pixels(encoding: str, w: int, h: int) -> tuple[bytes, int, tuple[int, int]]:
    """A frame of one colour in `encoding` as a camera driver packs it, its step, and the
    range each of its BGR values must fall in: the colour itself, or for YUV 4:2:2 the grey
    of luma 200 (U = V = 128; 200 full range, 214 video range), ROS's `yuv422` being UYVY."""
    if encoding in ("rgba8", "bgra8"):
        b, g, r = BGR
        px = bytes([r, g, b, 255]) if encoding == "rgba8" else bytes([b, g, r, 255])
        return px * w * h, 4 * w, (0, 0)
    pair = bytes([128, 200, 128, 200]) if encoding == "yuv422" else bytes([200, 128, 200, 128])
    return pair * (w // 2) * h, 2 * w, (198, 216)


@pytest.mark.parametrize("encoding", ["rgba8", "bgra8", "yuv422", "yuv422_yuy2"])
def test_simulator_and_usb_camera_encodings_import_in_their_colours(store, tmp_path, encoding):
    w, h = 16, 8
    data, step, grey = _pixels(encoding, w, h)
    events = [(t, RAW if topic == CAM else topic, IMG if topic == CAM else typ,
               _raw(store, t, encoding, data, w, h, step) if topic == CAM else msg)
              for t, topic, typ, msg in _drive(store)]  # fmt: skip
    bag = tmp_path / encoding
    write_events(bag, events)
    res = _import(bag, tmp_path / "out", image_format="png")
    assert res.frames == 6
    with RecordingReader(res.output) as rec:
        for m in rec.messages([CAMERA_FRONT]):
            got = cv2.imdecode(np.frombuffer(m.value.data, np.uint8), cv2.IMREAD_COLOR)
            if grey == (0, 0):
                assert (got == BGR).all(), encoding
            else:
                assert grey[0] <= got.min() and got.max() <= grey[1], encoding


def test_a_camera_of_only_an_unread_encoding_says_which(store, tmp_path):
    events = [(t, RAW if topic == CAM else topic, IMG if topic == CAM else typ,
               _raw(store, t, "16UC1", b"\0" * 64, 4, 8, 8) if topic == CAM else msg)
              for t, topic, typ, msg in _drive(store)]  # fmt: skip
    bag = tmp_path / "depth_only"
    write_events(bag, events)
    with pytest.raises(EmptyRecordingError, match=r"6 messages on /camera/image_raw; .*\(16UC1\)"):
        _import(bag, tmp_path / "out")


def test_the_metadata_file_named_imports_its_bag(store, tmp_path):
    bag = tmp_path / "drive"
    write_events(bag, _drive(store))
    (job,) = discover(bag / "metadata.yaml")
    assert job.sources["bag"] == bag


def test_a_folder_both_a_bag_and_a_lerobot_dataset_asks_which(store, tmp_path):
    both = tmp_path / "both"
    write_events(both, _drive(store))
    write_lerobot_v3(both, (3,), style="atn", codec="libx264")
    with pytest.raises(UnknownFormatError, match="--format ros2 or --format lerobot"):
        discover(both)
    assert [j.format for j in discover(both, "ros2")] == ["ros2"]
    assert [j.format for j in discover(both, "lerobot")] == ["lerobot"]


def test_a_steering_angle_no_car_can_turn_is_skipped_and_counted(store, tmp_path):
    f64 = store.types["std_msgs/msg/Float64"]
    events = [e for e in _drive(store) if e[1] == CAM]
    for i in range(12):
        t = T0 + i * 5 * 10**7 + 1
        events.append((t, "/steer", "std_msgs/msg/Float64", f64(data=1e300 if i % 2 else 0.05)))
    bag = tmp_path / "absurd"
    write_events(bag, events)
    themap = tmp_path / "map.toml"
    themap.write_text('[steering]\ntopic = "/steer"\nunit = "rad"\nsign = "left"\n')
    res = _import(bag, tmp_path / "out", topics=load_topic_map(themap))
    assert res.skipped == {"steering messages beyond 90 degrees": 6}
    with RecordingReader(res.output) as rec:
        angles = [m.value["angle_deg"] for m in rec.messages([STEERING])]
    assert angles == pytest.approx([-np.degrees(0.05)] * 6)


def test_a_topic_name_with_a_newline_or_an_escape_stays_on_one_line(store, tmp_path):
    evil = "/front/cam\nEVIL\x1b[31m"
    frames = [e for e in _drive(store) if e[1] == CAM]
    events = _drive(store) + [(t, topic, typ, m) for topic in (evil, "/front/cam2")
                              for t, _, typ, m in frames]  # fmt: skip
    bag = tmp_path / "evil.mcap"
    _mcap(bag, store, events)
    with pytest.raises(AmbiguousRoleError) as err:
        _import(bag, tmp_path / "out")
    assert "\n" not in str(err.value) and "\x1b" not in str(err.value)
    assert "/front/cam\\nEVIL\\x1b[31m" in str(err.value)
    rows, _ = describe_bag(bag)
    assert all(r.topic.isprintable() for r in rows)


def test_a_storage_file_that_is_a_symlink_loop_is_one_error(store, tmp_path):
    bag = tmp_path / "looped"
    write_events(bag, _drive(store))
    storage = bag / "looped_0.mcap"
    storage.unlink()
    storage.symlink_to(storage.name)
    with pytest.raises(UnsafePathError, match="a symlink loop") as err:
        ROS2.source_files(ROS2.jobs(bag)[0])
    assert err.value.path == storage


def test_damaged_png_frames_are_counted_without_opencv_logging_on_stderr(store, tmp_path, capfd):
    events = []
    for t, topic, typ, msg in _drive(store):
        if topic == CAM:  # a PNG signature, then no IHDR chunk
            damaged = np.frombuffer(b"\x89PNG\r\n\x1a\n" + bytes(40), np.uint8)
            msg = store.types[CI](header=msg.header, format="png", data=damaged)
        events.append((t, topic, typ, msg))
    bag = tmp_path / "damaged_png"
    write_events(bag, events)
    capfd.readouterr()
    with pytest.raises(EmptyRecordingError, match="skipped 6 /camera/front PNG images that do"):
        _import(bag, tmp_path / "out")
    assert capfd.readouterr().err == ""


def test_a_stamp_of_a_second_or_more_of_nanoseconds_is_named(store, tmp_path):
    events = _drive(store)
    t, topic, typ, msg = events[4]
    msg.header.stamp = store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=4_000_000_000)
    bag = tmp_path / "nanosec"
    write_events(bag, events)
    with pytest.raises(BadFieldError, match=f"{CAM} message at {t} ns: stamp.nanosec 4000000000"):
        _import(bag, tmp_path / "out")


def test_a_steering_message_cut_short_is_rosbags_error_naming_it(store, tmp_path):
    """Signal messages are read straight out of their bytes; one that does not fit its layout
    goes to rosbags, whose refusal names the message."""
    events = _drive(store)
    cut = events[5][0]  # the third steering message
    bag = tmp_path / "cut.mcap"
    _mcap(bag, store, events, data_of=lambda t, data: data[:-6] if t == cut else data)
    why = f"{STEER} message at {cut} ns does not decode as {ACK}"
    with pytest.raises(BadFieldError, match=why):
        _import(bag, tmp_path / "out")


def test_a_steering_stamp_of_a_second_or_more_of_nanoseconds_is_named(store, tmp_path):
    events = _drive(store)
    t, topic, typ, msg = events[3]
    assert topic == STEER
    msg.header.stamp = store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=4_000_000_000)
    bag = tmp_path / "nanosec"
    write_events(bag, events)
    with pytest.raises(BadFieldError, match=f"{STEER} message at {t} ns: stamp.nanosec 4000000000"):
        _import(bag, tmp_path / "out")
