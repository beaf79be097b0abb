"""Udacity Challenge 2 ROS1 bags import with definitions read from the bag, JPEGs untouched,
the wheel angle in the layout's sign, and the 2016-10-25 camera swap undone."""

from __future__ import annotations

import hashlib
import math
import os
import random
import shutil
import threading
import tracemalloc

import blake3
import cv2
import numpy as np
import pytest

from atn_data.errors import BadFieldError, BadInputError, ChangedSourceError, MissingSignalError
from atn_data.importers import ImportOptions, discover, run_job
from atn_data.layout import CAMERA_FRONT, CAMERA_LEFT, CAMERA_RIGHT, KINEMATICS, STEERING
from atn_data.reader import RecordingReader
from tests.fixtures.ros_bags import (
    BEND_RAD,
    MAGIC,
    SWAPPED_T0_NS,
    camera_pixels,
    index_pos_field,
    record_headers,
    write_udacity_bag,
)


def _messages(path, topic):
    with RecordingReader(path) as rec:
        return list(rec.messages([topic]))


def _import(bag, out, **options):
    (job,) = discover(bag)
    return run_job(job, out, ImportOptions(**options))


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "HMB_1.bag"
    written = write_udacity_bag(path, seconds=1.5, nan_reports=(3,))
    return path, written


@pytest.fixture(scope="module")
def imported(bag, tmp_path_factory):
    return _import(bag[0], tmp_path_factory.mktemp("out"))


def test_jpegs_pass_through_timed_by_their_header_stamps(bag, imported):
    _, written = bag
    assert imported.job.format == "udacity-bag" and imported.frames == 30
    for cam, topic in (("center", CAMERA_FRONT), ("left", CAMERA_LEFT), ("right", CAMERA_RIGHT)):
        got = _messages(imported.output, topic)
        want = written[f"/{cam}_camera/image_color/compressed"]
        assert [(m.log_time_ns, m.value.data) for m in got] == want
    with RecordingReader(imported.output) as rec:
        prov = rec.provenance()
    assert prov.steer_ratio == 14.8 and "camera_swap" not in prov.parameters
    assert prov.source_files[0]["name"] == "HMB_1.bag"
    assert prov.source_files[0]["blake3"] == blake3.blake3(bag[0].read_bytes()).hexdigest()


def test_sign_on_a_left_and_a_right_bend(bag, imported):
    """steering_wheel_angle is positive left (ROS); the layout steers positive right."""
    reports = {t: road for t, _, road in bag[1]["/vehicle/steering_report"]}
    by_bend: dict[str, list[float]] = {}
    for m in _messages(imported.output, STEERING):
        by_bend.setdefault(reports[m.log_time_ns], []).append(m.value["angle_deg"])
        assert m.value["frame"] == "steering_wheel"
    assert np.mean(by_bend["left"]) == pytest.approx(-math.degrees(BEND_RAD), rel=1e-6)
    assert np.mean(by_bend["right"]) == pytest.approx(math.degrees(BEND_RAD), rel=1e-6)
    assert by_bend["straight"] == [0.0] * len(by_bend["straight"])


def test_kinematics_from_the_report_and_the_imu(imported):
    kin = [m.value for m in _messages(imported.output, KINEMATICS)]
    assert len(kin) == 75
    assert kin[10]["speed_mps"] == pytest.approx(12.1, abs=1e-5)
    assert kin[10]["accel_mps2"] == pytest.approx(0.4, abs=1e-6)
    left = kin[40]["yaw_rate_dps"]  # ROS yaw +0.1 rad/s (left) is -5.7 deg/s in the layout
    assert left == pytest.approx(-math.degrees(0.1), rel=1e-6)


def test_a_nan_report_is_skipped_and_counted(imported):
    assert imported.skipped == {"steering reports with a non-finite angle": 1}
    assert len(_messages(imported.output, STEERING)) == 74


@pytest.mark.parametrize("by", ["name", "date"])
def test_2016_10_25_bags_have_left_and_centre_swapped_back(tmp_path, by):
    name = "udacity-dataset_2016-10-25-11-26-40_0.bag" if by == "name" else "HMB_4.bag"
    t0 = SWAPPED_T0_NS if by == "date" else None
    kwargs = {"t0_ns": t0} if t0 else {}
    written = write_udacity_bag(tmp_path / name, seconds=0.5, **kwargs)
    result = _import(tmp_path / name, tmp_path / "out")
    front = [m.value.data for m in _messages(result.output, CAMERA_FRONT)]
    left = [m.value.data for m in _messages(result.output, CAMERA_LEFT)]
    assert front == [d for _, d in written["/left_camera/image_color/compressed"]]
    assert left == [d for _, d in written["/center_camera/image_color/compressed"]]
    with RecordingReader(result.output) as rec:
        prov = rec.provenance()
    assert "left and centre cameras were swapped" in prov.parameters["camera_swap"]
    assert prov.parameters["front_camera"] == "/left_camera/image_color"


def test_raw_image_bags_are_encoded_once(tmp_path):
    write_udacity_bag(tmp_path / "old.bag", seconds=0.5, raw=True)
    result = _import(tmp_path / "old.bag", tmp_path / "out", image_format="png")
    frames = _messages(result.output, CAMERA_FRONT)
    assert len(frames) == 10 and frames[0].value.format == "png"
    bgr = cv2.imdecode(np.frombuffer(frames[4].value.data, np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), camera_pixels("center", 4))


@pytest.mark.parametrize("compression", ["bz2", "lz4"])
def test_compressed_bags_import_the_same_recording(bag, imported, tmp_path, compression):
    """Chunks decompressed through the bounded decompressor give the uncompressed bag's bytes."""
    path = tmp_path / bag[0].name
    write_udacity_bag(path, seconds=1.5, nan_reports=(3,), compression=compression)
    assert path.read_bytes() != bag[0].read_bytes()
    result = _import(path, tmp_path / "out")
    for topic in (CAMERA_FRONT, CAMERA_LEFT, STEERING, KINEMATICS):
        got = [(m.log_time_ns, m.value) for m in _messages(result.output, topic)]
        assert got == [(m.log_time_ns, m.value) for m in _messages(imported.output, topic)]


def test_a_chunk_that_decompresses_past_the_bound_is_one_line(tmp_path, monkeypatch):
    from atn_data.importers import udacity_bag

    path = tmp_path / "HMB_1.bag"
    write_udacity_bag(path, seconds=0.3, compression="bz2")
    monkeypatch.setattr(udacity_bag, "MAX_CHUNK_BYTES", 64 * 1024)
    with pytest.raises(BadFieldError, match=r"damaged ROS1 bag \(a chunk decompresses to more"):
        _import(path, tmp_path / "out")


def test_reimport_is_byte_identical_and_the_bag_untouched(bag, imported, tmp_path):
    before = hashlib.sha256(bag[0].read_bytes()).hexdigest()
    again = _import(bag[0], tmp_path / "again")
    assert again.output.read_bytes() == imported.output.read_bytes()
    assert hashlib.sha256(bag[0].read_bytes()).hexdigest() == before
    assert _import(bag[0], imported.output.parent).up_to_date


def test_not_a_bag_or_a_truncated_one_is_one_error(bag, tmp_path):
    fake = tmp_path / "fake.bag"
    fake.write_text("not a bag\n")
    with pytest.raises(BadFieldError, match="not a readable ROS1 bag") as err:
        _import(fake, tmp_path / "out")
    assert str(err.value).startswith(str(fake))
    half = tmp_path / "half.bag"
    half.write_bytes(bag[0].read_bytes()[: bag[0].stat().st_size // 2])
    with pytest.raises(BadFieldError, match=str(half)):
        _import(half, tmp_path / "out")
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_a_bag_without_steering_reports_is_refused(tmp_path):
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    with Writer(tmp_path / "cams.bag") as w:
        conn = w.add_connection(
            "/center_camera/image_color/compressed",
            "sensor_msgs/msg/CompressedImage",
            typestore=store,
        )
        types = store.types
        header = types["std_msgs/msg/Header"](
            seq=0, stamp=types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id=""
        )
        msg = types["sensor_msgs/msg/CompressedImage"](
            header=header, format="jpeg", data=np.frombuffer(b"\xff\xd8", np.uint8)
        )
        w.write(conn, 10**9, store.serialize_ros1(msg, "sensor_msgs/msg/CompressedImage"))
    with pytest.raises(MissingSignalError, match="no /vehicle/steering_report topic"):
        _import(tmp_path / "cams.bag", tmp_path / "out")


def test_a_bag_rewritten_during_the_import_is_named(bag, tmp_path, monkeypatch):
    """The digest and the frames must be of one file: a bag touched mid-import is refused."""
    from atn_data.importers import udacity_bag

    path = tmp_path / "src" / bag[0].name
    path.parent.mkdir()
    shutil.copy(bag[0], path)
    write_steering = udacity_bag._write_steering

    def touch_then_write(*args, **kwargs):
        os.utime(path, ns=(1, 1))
        return write_steering(*args, **kwargs)

    monkeypatch.setattr(udacity_bag, "_write_steering", touch_then_write)
    with pytest.raises(ChangedSourceError, match="rewritten while it was imported") as info:
        _import(path, tmp_path / "out")
    assert info.value.path == path
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_a_bag_cut_short_during_the_import_is_named_as_such(bag, tmp_path, monkeypatch):
    """A copy still being written (or a file cut by another process) is not a damaged bag."""
    from atn_data.importers import udacity_bag

    path = tmp_path / "src" / bag[0].name
    path.parent.mkdir()
    shutil.copy(bag[0], path)
    write_steering = udacity_bag._write_steering

    def cut_then_write(*args, **kwargs):
        if path.stat().st_size > 4096:
            os.truncate(path, 4096)
        return write_steering(*args, **kwargs)

    monkeypatch.setattr(udacity_bag, "_write_steering", cut_then_write)
    with pytest.raises(ChangedSourceError, match="changed while it was imported"):
        _import(path, tmp_path / "out")
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_background_hash_names_a_source_changed_meanwhile(tmp_path):
    from atn_data.importers.common import BackgroundHash

    src = tmp_path / "a.bin"
    src.write_bytes(b"x" * 1000)
    assert BackgroundHash([src]).result()[0]["blake3"] == blake3.blake3(b"x" * 1000).hexdigest()
    hashes = BackgroundHash([src])
    with src.open("ab") as f:
        f.write(b"more")
    with pytest.raises(ChangedSourceError, match=r"\(1000 bytes, now 1004\)"):
        hashes.result()


def _hash_threads() -> list[threading.Thread]:
    from atn_data.importers.common import HASH_THREAD

    return [t for t in threading.enumerate() if t.name == HASH_THREAD]


def test_a_background_hash_left_by_an_error_stops_within_a_block(tmp_path):
    from atn_data.importers.common import BackgroundHash, hash_file

    src = tmp_path / "a.bin"
    src.write_bytes(b"x" * (4 << 20))
    done: list[str] = []
    started = threading.Event()

    def many() -> list[dict[str, object]]:
        for _ in range(10_000):  # minutes of hashing, left alone
            done.append(hash_file(src))
            started.set()
        return []

    with pytest.raises(RuntimeError, match="the import failed"), BackgroundHash([], entries=many):
        started.wait(60)
        raise RuntimeError("the import failed")
    assert not _hash_threads()
    assert 1 <= len(done) < 10_000


def test_a_failed_bag_import_leaves_no_hash_running(bag, tmp_path, monkeypatch):
    from atn_data.importers import common, udacity_bag

    entry = common.source_file_entry

    def slow_entry(path, *args, **kwargs):  # a bag a thousand times its size, to hash
        for _ in range(1000):
            common.hash_file(path)
        return entry(path, *args, **kwargs)

    def fail(*args, **kwargs):
        raise BadFieldError(bag[0], "a steering report that does not parse")

    monkeypatch.setattr(common, "source_file_entry", slow_entry)
    monkeypatch.setattr(udacity_bag, "_write_steering", fail)
    with pytest.raises(BadFieldError, match="does not parse"):
        _import(bag[0], tmp_path / "out")
    assert not _hash_threads()


@pytest.mark.parametrize(
    ("topic", "typ"),
    [
        ("/vehicle/steering_report", "std_msgs/msg/Float32"),
        ("/center_camera/image_color/compressed", "std_msgs/msg/String"),
    ],
)
def test_a_steering_or_front_topic_of_another_type_is_one_line_naming_both(tmp_path, topic, typ):
    bag = tmp_path / "HMB_1.bag"
    write_udacity_bag(bag, seconds=0.3, retype={topic: typ})
    with pytest.raises(BadFieldError) as err:
        _import(bag, tmp_path / "out")
    assert str(err.value) == f"{bag}: {topic} carries {typ}, not " + (
        "dbw_mkz_msgs/msg/SteeringReport"
        if "steering" in topic
        else "sensor_msgs/msg/CompressedImage or sensor_msgs/msg/Image"
    )
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_another_camera_or_the_imu_of_another_type_is_skipped_and_counted(tmp_path):
    bag = tmp_path / "HMB_1.bag"
    retype = {
        "/left_camera/image_color/compressed": "std_msgs/msg/String",
        "/vehicle/imu/data_raw": "std_msgs/msg/Float32",
    }
    write_udacity_bag(bag, seconds=0.3, retype=retype)
    result = _import(bag, tmp_path / "out")
    assert result.frames == 6 and result.skipped == {
        "/left_camera/image_color/compressed messages (std_msgs/msg/String, not "
        "sensor_msgs/msg/CompressedImage or sensor_msgs/msg/Image)": 6,
        "/vehicle/imu/data_raw messages (std_msgs/msg/Float32, not sensor_msgs/msg/Imu)": 15,
    }
    assert _messages(result.output, CAMERA_LEFT) == []
    assert {m.value["accel_mps2"] for m in _messages(result.output, KINEMATICS)} == {None}


def _damaged(good: bytes, seed: int) -> list[tuple[str, bytes]]:
    """Copies of a bag cut short and with bits flipped in its record headers (the bag header,
    chunks, the message records inside them, index data, connections, chunk infos), as a
    failing disk or an interrupted copy leaves it; a fixed seed, a bounded count."""
    rng = random.Random(seed)
    cases = [(f"cut at {n}", good[:n]) for n in sorted(rng.sample(range(1, len(good)), 24))]
    headers = record_headers(good)
    for _ in range(72):
        op, start, end = rng.choice(headers)
        at = rng.randrange(start, end)
        data = bytearray(good)
        data[at] ^= 1 << rng.randrange(8)
        cases.append((f"bit flipped at {at} (record op {op})", bytes(data)))
    at = index_pos_field(good)
    for what, pos in (("zero", 0), ("past the end", len(good) + 7), ("at the magic", 1)):
        data = bytearray(good)
        data[at : at + 8] = pos.to_bytes(8, "little")
        cases.append((f"index position {what}", bytes(data)))
    return cases


def test_damaged_bags_are_one_line_each_never_a_traceback(bag, tmp_path):
    """Whatever rosbags meets in a damaged bag (an AssertionError, a KeyError, a short read) is
    one error naming the bag, or the bag imports; nothing is left half-written."""
    out = tmp_path / "out"
    refused = 0
    for i, (what, data) in enumerate(_damaged(bag[0].read_bytes(), seed=29)):
        path = tmp_path / f"damaged-{i}.bag"
        path.write_bytes(data)
        try:
            result = _import(path, out)
        except BadInputError as exc:
            refused += 1
            text = str(exc)
            assert text.startswith(f"{path}: ") and "\n" not in text, (what, text)
            assert not (out / f"damaged-{i}.mcap").exists(), what
        else:
            assert result.output.exists(), what
        assert not out.exists() or not list(out.glob(".*"))
    assert refused >= 60  # most damage is found; a flipped bit in a stamp or a count may not be


def test_a_declared_length_past_the_end_allocates_nothing_of_it(bag, tmp_path):
    """A record header claiming 4 GB is a short read, not a 4 GB allocation."""
    data = bytearray(bag[0].read_bytes())
    data[len(MAGIC) : len(MAGIC) + 4] = (0xFFFFFF00).to_bytes(4, "little")
    path = tmp_path / "huge-header.bag"
    path.write_bytes(bytes(data))
    tracemalloc.start()
    try:
        with pytest.raises(BadFieldError, match="not a readable ROS1 bag"):
            _import(path, tmp_path / "out")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 * 1024 * 1024


def test_front_frames_that_do_not_decode_are_kept_and_counted(tmp_path, monkeypatch):
    """A cut-short front JPEG passes through byte for byte, counted in the warning; a side
    camera's is not checked (curate reads the front only)."""
    from tests.fixtures import ros_bags

    encode, calls = ros_bags._jpeg, []

    def cut_some(rgb):
        calls.append(1)
        data = encode(rgb)
        # the first 30 calls are the centre camera's frames; 35 and 40 the left camera's
        return data[:40] if len(calls) in (4, 9, 17, 35, 40) else data

    monkeypatch.setattr(ros_bags, "_jpeg", cut_some)
    written = ros_bags.write_udacity_bag(tmp_path / "HMB_1.bag", seconds=1.5)
    res = _import(tmp_path / "HMB_1.bag", tmp_path / "out")
    assert res.frames == 30 and res.undecodable == 3
    assert any("3 of 30 frames do not decode" in w for w in res.warnings())
    front = [m.value.data for m in _messages(res.output, CAMERA_FRONT)]
    assert front == [p for _t, p in written["/center_camera/image_color/compressed"]]


def test_signals_read_out_of_their_bytes_are_the_recording_rosbags_decoding_gives(
    bag, tmp_path, monkeypatch
):
    """The steering reports' and the IMU's numbers are read straight out of their bytes;
    decoding each message with rosbags instead gives the same recording, byte for byte."""
    from atn_data.importers import udacity_bag

    built = []
    build = udacity_bag.FieldReader.build

    def counted(*args, **kwargs):
        built.append(build(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(udacity_bag.FieldReader, "build", counted)
    fast = _import(bag[0], tmp_path / "fast")
    assert len(built) == 2 and all(built)  # the steering report and the IMU
    monkeypatch.setattr(udacity_bag.FieldReader, "build", lambda *args, **kwargs: None)
    decoded = _import(bag[0], tmp_path / "decoded")
    assert fast.frames == decoded.frames > 0
    assert fast.output.read_bytes() == decoded.output.read_bytes()
