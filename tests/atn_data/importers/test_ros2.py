"""ROS 2 bags (rosbag2 folders in MCAP and SQLite storage, split or not, and bare ROS 2 MCAPs)
import into the layout with definitions read from the bag, JPEGs untouched, times from the
messages' own stamps, steering in the layout's sign; the Autoware and ackermann layouts need
no map, any other takes one; and every bad input is one error naming the bag.

The importer is called through its `Importer` face (`ROS2`), with the up-to-date check
`run_job` makes, until the registry lists it."""

from __future__ import annotations

import json
import math
import os
import shutil

import cv2
import numpy as np
import pytest

from atn_data.errors import (
    AmbiguousRoleError,
    BadFieldError,
    BadInputError,
    ChangedSourceError,
    MissingSignalError,
    UnsafePathError,
)
from atn_data.importers.common import ImportOptions, ImportResult, is_current
from atn_data.importers.ros2 import ROS2, describe_bag
from atn_data.importers.ros2_bag import mcap_profile
from atn_data.importers.topic_map import load_topic_map
from atn_data.layout import CAMERA_FRONT, CAMERA_LEFT, KINEMATICS, STEERING
from atn_data.reader import RecordingReader
from tests.fixtures.ros2_bags import (
    AUTOWARE_TOPICS,
    BEND_RAD,
    CAMERA_LATENCY_NS,
    CUSTOM_TOPICS,
    SIDE_SIZE,
    STEERING_REPORT,
    T0_NS,
    bare_mcap,
    jpeg,
    typestore,
    write_plain_mcap,
    write_ros2_bag,
)
from tests.fixtures.sources import frame
from tests.fixtures.training import HORIZON, W

CUSTOM_MAP = f"""
[steering]
topic = "{CUSTOM_TOPICS["steering"]}"
unit = "deg"
sign = "right"
"""


def _import(src, out_dir, **options) -> ImportResult:
    """As `run_job` does: an output current for these sources and options is kept."""
    (job,) = ROS2.jobs(src)
    opts = ImportOptions(**options)
    out = out_dir / job.output_name
    if out.exists() and is_current(
        out, ROS2.source_files(job), opts.as_parameters(ROS2.own_options)
    ):
        return ImportResult(job=job, output=out, up_to_date=True)
    return ROS2.run(job, out, opts, None)


def _messages(path, topic):
    with RecordingReader(path) as rec:
        return list(rec.messages([topic]))


def _provenance(path):
    with RecordingReader(path) as rec:
        return rec.provenance()


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("ros2")
    return {
        "mcap": write_ros2_bag(root / "drive_mcap", "autoware", "mcap"),
        "sqlite3": write_ros2_bag(root / "drive_db3", "autoware", "sqlite3", split=True),
        "ackermann": write_ros2_bag(root / "ack", "ackermann", "mcap", split=True),
        "custom": write_ros2_bag(root / "custom", "custom", "sqlite3"),
    }


@pytest.fixture(scope="module")
def bare(bags, tmp_path_factory):
    return bare_mcap(bags["mcap"].path, tmp_path_factory.mktemp("bare") / "drive.mcap")


@pytest.fixture(scope="module")
def imported(bags, tmp_path_factory):
    return _import(bags["mcap"].path, tmp_path_factory.mktemp("out"))


def _tree(path):
    files = [path] if path.is_file() else sorted(path.iterdir())
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in files}


@pytest.mark.parametrize("kind", ["mcap", "sqlite3", "bare"])
def test_each_storage_imports_into_the_layout(bags, bare, kind, tmp_path):
    src = bare if kind == "bare" else bags[kind].path
    assert ROS2.detect(src) and ROS2.detect(src, in_tree=True)
    before = _tree(src)
    res = _import(src, tmp_path)
    assert _tree(src) == before  # the bag untouched: no byte, no time, no file added
    assert _import(src, tmp_path).up_to_date
    assert res.frames == 30 and not res.skipped and not res.undecodable
    written = bags["mcap"]
    front = _messages(res.output, CAMERA_FRONT)
    # JPEGs pass through untouched, timed by their header stamps (not the later log times).
    assert [(m.log_time_ns, m.value.data) for m in front] == written.front
    assert front[0].log_time_ns != written.log_times[AUTOWARE_TOPICS["front"]][0]
    left = _messages(res.output, CAMERA_LEFT)
    assert len(left) == 30
    # The raw, row-padded bgr8 camera is encoded once, as JPEG: close to what was recorded.
    got = cv2.imdecode(np.frombuffer(left[4].value.data, np.uint8), cv2.IMREAD_COLOR)
    want = cv2.cvtColor(frame(504, *SIDE_SIZE), cv2.COLOR_RGB2BGR)
    assert got.shape == (*SIDE_SIZE, 3) and np.abs(got.astype(int) - want).mean() < 4
    assert len(_messages(res.output, STEERING)) == 90
    prov = _provenance(res.output)
    assert prov.source_format == "ros2" and prov.steer_ratio is None
    assert prov.parameters["roles"]["steering"] == [
        "/vehicle/status/steering_status:steering_tire_angle"
    ]


def test_an_mcap_of_ros2_schemas_from_another_tool_imports(bags, imported, tmp_path):
    """Profile "" (not rosbag2's `ros2`), ros2msg schemas: read with the mcap library."""
    src = write_plain_mcap(tmp_path / "plain.mcap").path
    assert mcap_profile(src) == "" and ROS2.detect(src) and ROS2.detect(src, in_tree=True)
    res = _import(src, tmp_path / "out")
    assert res.frames == 30
    for topic in (CAMERA_FRONT, CAMERA_LEFT, STEERING, KINEMATICS):
        got = [(m.log_time_ns, m.value) for m in _messages(res.output, topic)]
        assert got == [(m.log_time_ns, m.value) for m in _messages(imported.output, topic)]
    rows, _ = describe_bag(src)
    assert {r.topic: r.role for r in rows}[AUTOWARE_TOPICS["front"]] == "camera.front"


def test_provenance_digests_every_storage_file_and_the_metadata(bags, tmp_path):
    import blake3

    bag = bags["sqlite3"].path
    res = _import(bag, tmp_path)
    files = _provenance(res.output).source_files
    names = ["drive_db3/metadata.yaml", "drive_db3/drive_db3_0.db3", "drive_db3/drive_db3_1.db3"]
    assert [f["name"] for f in files] == names
    for f in files:
        data = (bag.parent / f["name"]).read_bytes()
        assert f["size"] == len(data) and f["blake3"] == blake3.blake3(data).hexdigest()


def test_sign_and_camera_agree_on_a_left_and_a_right_bend(bags, imported):
    """SteeringReport is positive left (REP 103); the layout steers positive right. In a left
    bend the front camera sees the road's far end left of the frame's centre."""
    road = {t: bend for t, _, bend in bags["mcap"].steering}
    by_bend: dict[str, list[float]] = {}
    for m in _messages(imported.output, STEERING):
        assert m.value["frame"] == "road_wheel"
        by_bend.setdefault(road[m.log_time_ns], []).append(m.value["angle_deg"])
    assert np.mean(by_bend["left"]) == pytest.approx(-math.degrees(BEND_RAD), rel=1e-5)
    assert np.mean(by_bend["right"]) == pytest.approx(math.degrees(BEND_RAD), rel=1e-5)
    steer_at = dict(sorted((t, a) for t, a, _ in bags["mcap"].steering))
    for m in _messages(imported.output, CAMERA_FRONT):
        rgb = cv2.imdecode(np.frombuffer(m.value.data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
        near_horizon = rgb[HORIZON + 2 : HORIZON + 12].astype(int)
        grey = (np.abs(near_horizon - (80, 80, 85)).sum(-1) < 40).nonzero()[1]
        road_x = grey.mean() - W / 2
        angle = steer_at[max(t for t in steer_at if t <= m.log_time_ns)]
        if abs(angle) > 0:  # a bend: the road's far end is on the side the car steers to
            assert np.sign(road_x) == -np.sign(angle) and abs(road_x) > 20


def test_kinematics_from_the_velocity_report_and_the_imu(imported):
    kin = [m.value for m in _messages(imported.output, KINEMATICS)]
    assert len(kin) == 90
    assert kin[10]["speed_mps"] == pytest.approx(8.1, abs=1e-5)
    assert kin[10]["accel_mps2"] == pytest.approx(0.3, abs=1e-6)
    # Imu angular_velocity.z is positive left; the layout's yaw rate positive right.
    assert kin[10]["yaw_rate_dps"] == pytest.approx(-math.degrees(0.05), rel=1e-6)


def test_ackermann_needs_no_map(bags, tmp_path):
    res = _import(bags["ackermann"].path, tmp_path)
    assert res.frames == 30
    angles = {t: a for t, a, _ in bags["ackermann"].steering}
    steering = _messages(res.output, STEERING)
    assert len(steering) == 90
    for m in steering:
        assert m.value["angle_deg"] == pytest.approx(-math.degrees(angles[m.log_time_ns]), abs=1e-4)


def test_a_custom_map_reads_a_float64_in_degrees_positive_right(bags, tmp_path):
    src = bags["custom"].path
    with pytest.raises(MissingSignalError, match="no steering topic"):
        _import(src, tmp_path)
    (tmp_path / "map.toml").write_text(CUSTOM_MAP)
    tmap = load_topic_map(tmp_path / "map.toml")
    res = _import(src, tmp_path / "out", topics=tmap)
    assert res.frames == 30
    want = [(t, deg) for t, deg, _ in bags["custom"].steering]  # no header: log times
    got = [(m.log_time_ns, m.value["angle_deg"]) for m in _messages(res.output, STEERING)]
    assert [t for t, _ in got] == [t for t, _ in want]
    assert np.allclose([a for _, a in got], [a for _, a in want], atol=1e-9)
    left = [a for (_, a, bend) in bags["custom"].steering if bend == "left"]
    assert max(left) < 0  # a left bend: negative in the layout, as the source's right-positive
    # The raw rgb8 front camera is encoded once.
    (first,) = _messages(res.output, CAMERA_FRONT)[:1]
    assert first.value.data[:2] == b"\xff\xd8" and first.log_time_ns == T0_NS
    assert _provenance(res.output).parameters["topics"] == tmap.to_parameters()


def test_reimport_is_byte_identical_up_to_date_and_stale_on_other_options(bags, imported, tmp_path):
    again = _import(bags["mcap"].path, tmp_path)
    assert again.output.read_bytes() == imported.output.read_bytes()
    assert _import(bags["mcap"].path, tmp_path).up_to_date
    stale = _import(bags["mcap"].path, tmp_path, time_source="log")
    assert not stale.up_to_date
    front = _messages(stale.output, CAMERA_FRONT)
    assert front[0].log_time_ns == T0_NS + CAMERA_LATENCY_NS  # the log time this time


def test_info_lists_every_topic_with_its_role(bags, run_cli):
    rows, roles = describe_bag(bags["mcap"].path)
    by_topic = {r.topic: r for r in rows}
    assert set(by_topic) == set(bags["mcap"].topics)
    assert by_topic[AUTOWARE_TOPICS["front"]].role == "camera.front"
    assert by_topic[AUTOWARE_TOPICS["steering"]].role == "steering (steering_tire_angle)"
    assert by_topic[AUTOWARE_TOPICS["steering"]].msgtype == STEERING_REPORT
    assert by_topic[AUTOWARE_TOPICS["imu"]].count == 150
    assert by_topic[AUTOWARE_TOPICS["imu"]].rate_hz == pytest.approx(50.0)
    assert not roles.problems
    res = run_cli("info", bags["custom"].path)
    assert res.code == 0
    assert CUSTOM_TOPICS["steering"] in res.out and "std_msgs/msg/Float64" in res.out
    assert "camera.front" in res.out and "to import:" in res.out and "no steering" in res.out


def _with_extra(tmp_path, name, extra, profile="autoware"):
    return write_ros2_bag(tmp_path / name, profile, "mcap", seconds=1.0, extra=extra).path


def _report(store, topic, t):
    msg = store.types[STEERING_REPORT](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9),
        steering_tire_angle=0.0,
    )
    return (t, topic, STEERING_REPORT, msg)


def test_ambiguous_and_missing_roles_are_one_line_naming_the_candidates(tmp_path):
    store = typestore()
    two = _with_extra(tmp_path, "two", [_report(store, "/vehicle/steering_2", T0_NS)])
    with pytest.raises(AmbiguousRoleError) as info:
        _import(two, tmp_path / "out")
    text = str(info.value)
    assert "/vehicle/status/steering_status" in text and "/vehicle/steering_2" in text
    assert "\n" not in text and str(two) in text
    rows, _ = describe_bag(two)
    assert {r.topic: r.role for r in rows}["/vehicle/steering_2"] == "steering?"
    jpeg_msg = _front_message(store, b"\xff\xd8\xff\xd9")
    cams = _with_extra(tmp_path, "cams", [(T0_NS, "/camera/front_2/compressed", *jpeg_msg)])
    with pytest.raises(AmbiguousRoleError, match="two front camera candidates"):
        _import(cams, tmp_path / "out")
    no_cam = tmp_path / "no_cam"
    from tests.fixtures.ros2_bags import write_events

    write_events(no_cam, [_report(store, "/vehicle/status/steering_status", T0_NS)])
    with pytest.raises(MissingSignalError, match="no camera topic"):
        _import(no_cam, tmp_path / "out")


def _front_message(store, data: bytes, ns: int = 10**9):
    stamp = store.types["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
    msg = store.types["sensor_msgs/msg/CompressedImage"](
        header=store.types["std_msgs/msg/Header"](stamp=stamp, frame_id="c"),
        format="jpeg",
        data=np.frombuffer(data, np.uint8),
    )
    return "sensor_msgs/msg/CompressedImage", msg


def test_a_role_topic_of_another_type_is_named_by_topic_and_type(tmp_path):
    store = typestore()
    text = store.types["std_msgs/msg/String"](data="hello")
    f32 = store.types["std_msgs/msg/Float32"](data=1.0)
    src = _with_extra(
        tmp_path,
        "types",
        [
            (T0_NS, "/note", "std_msgs/msg/String", text),
            (T0_NS, "/f32", "std_msgs/msg/Float32", f32),
        ],
    )
    cases = {
        '[steering]\ntopic = "/f32"\nfield = "steering_tire_angle"\n': (
            "/f32 is std_msgs/msg/Float32"
        ),
        '[steering]\ntopic = "/note"\n': "/note is std_msgs/msg/String",
        '[camera.front]\ntopic = "/note"\n': "/note is std_msgs/msg/String, not sensor_msgs",
        '[steering]\ntopic = "/absent"\n': "/absent is not in the bag",
    }
    for n, (toml, words) in enumerate(cases.items()):
        path = tmp_path / f"map{n}.toml"
        path.write_text(toml)
        with pytest.raises(BadInputError) as info:
            _import(src, tmp_path / "out", topics=load_topic_map(path))
        assert words in str(info.value) and str(src) in str(info.value)
    # A Float32's one number is steering when the map names it (the profile's report unused).
    path = tmp_path / "ok.toml"
    path.write_text('[steering]\ntopic = "/f32"\nunit = "deg"\n')
    res = _import(src, tmp_path / "ok", topics=load_topic_map(path))
    ((t, angle),) = [(m.log_time_ns, m.value["angle_deg"]) for m in _messages(res.output, STEERING)]
    assert (t, angle) == (T0_NS, -1.0)  # 1 degree positive left: -1 in the layout


def _damage(bag, how: str):
    (storage,) = sorted(bag.glob("*.mcap"))
    data = bytearray(storage.read_bytes())
    meta = bag / "metadata.yaml"
    if how == "truncated":
        storage.write_bytes(data[: len(data) // 2])
    elif how == "footer":  # the summary's offset past the end of the file
        data[-28:-20] = (len(data) * 2).to_bytes(8, "little")
        storage.write_bytes(data)
    elif how.startswith("summary"):  # the index records overwritten
        start = int.from_bytes(data[-28:-20], "little")
        fill = {"summary_ff": b"\xff", "summary_00": b"\x00", "summary_07": b"\x07"}[how]
        data[start + 1 : len(data) - 40] = fill * (len(data) - 41 - start)
        storage.write_bytes(data)
    elif how == "header":
        data[9:40] = b"\xff" * 31
        storage.write_bytes(data)
    elif how == "chunk_declared":  # the first chunk claims a terabyte decompressed
        assert data[8] == 0x01 and data[9 + 8 + int.from_bytes(data[9:17], "little")] == 0x06
        at = 9 + 8 + int.from_bytes(data[9:17], "little") + 9 + 16
        data[at : at + 8] = (2**40).to_bytes(8, "little")
        storage.write_bytes(data)
    elif how == "empty":
        storage.write_bytes(b"")
    elif how == "metadata_key":
        meta.write_text(meta.read_text().replace("relative_file_paths", "relative_paths"))
    elif how == "metadata_yaml":
        meta.write_text("rosbag2_bagfile_information: [unclosed\n")
    elif how == "metadata_utf8":
        meta.write_bytes(b"rosbag2_bagfile_information:\n  version: \xff\xfe\n")
    elif how == "missing_storage":
        storage.unlink()


@pytest.mark.parametrize(
    "how",
    [
        "truncated",
        "footer",
        "summary_ff",
        "summary_00",
        "summary_07",
        "header",
        "chunk_declared",
        "empty",
        "metadata_key",
        "metadata_yaml",
        "metadata_utf8",
        "missing_storage",
    ],
)
def test_a_damaged_bag_is_one_bad_input_error_naming_it(bags, tmp_path, how):
    bag = tmp_path / "drive_mcap"
    shutil.copytree(bags["mcap"].path, bag)
    _damage(bag, how)
    with pytest.raises(BadInputError) as info:
        _import(bag, tmp_path / "out")
    assert str(bag) in str(info.value) and "\n" not in str(info.value).strip()
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())
    with pytest.raises(BadInputError):
        describe_bag(bag)


def test_a_message_that_does_not_decode_is_named(tmp_path):
    store = typestore()
    # One steering message cut short: CDR that ends mid-field.
    from rosbags.rosbag2 import StoragePlugin, Writer

    bad = tmp_path / "bad"
    with Writer(bad, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cam = w.add_connection(
            AUTOWARE_TOPICS["front"], "sensor_msgs/msg/CompressedImage", typestore=store
        )
        steer = w.add_connection(AUTOWARE_TOPICS["steering"], STEERING_REPORT, typestore=store)
        typ, msg = _front_message(store, b"\xff\xd8\xff\xd9")
        w.write(cam, T0_NS, store.serialize_cdr(msg, typ))
        w.write(steer, T0_NS + 1, b"\x00\x01\x00\x00\x01")
    with pytest.raises(
        BadFieldError, match="/vehicle/status/steering_status message at .* does not decode"
    ):
        _import(bad, tmp_path / "out")


def test_image_sizes_are_checked_before_use(tmp_path):
    store = typestore()
    header = store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="c"
    )

    def image(h, w, step, n):
        return store.types["sensor_msgs/msg/Image"](
            header=header, height=h, width=w, encoding="rgb8", is_bigendian=0, step=step,
            data=np.zeros(n, np.uint8),
        )  # fmt: skip

    for name, msg, words in [
        ("short", image(10, 10, 30, 200), "height\\*step is 300 bytes, it holds 200"),
        ("huge", image(100_000, 100_000, 300_000, 64), "declares 100000x100000 pixels"),
        ("step", image(10, 10, 20, 300), "step 20 is shorter"),
    ]:
        src = _with_extra(
            tmp_path, name, [(T0_NS + 5, AUTOWARE_TOPICS["left"], "sensor_msgs/msg/Image", msg)]
        )
        with pytest.raises(BadFieldError, match=words):
            _import(src, tmp_path / "out")


def test_a_storage_file_linked_out_of_the_bag_is_refused(bags, tmp_path):
    bag = tmp_path / "linked"
    shutil.copytree(bags["mcap"].path, bag)
    (storage,) = sorted(bag.glob("*.mcap"))
    outside = tmp_path / "elsewhere.mcap"
    shutil.move(storage, outside)
    storage.symlink_to(outside)
    with pytest.raises(UnsafePathError, match="links outside"):
        _import(bag, tmp_path / "out")
    with pytest.raises(UnsafePathError):
        ROS2.source_files(ROS2.jobs(bag)[0])


def test_names_that_are_not_utf8_import(bags, tmp_path):
    name = os.fsdecode(b"drive\xff")
    bag = tmp_path / name
    shutil.copytree(bags["ackermann"].path, bag)
    res = _import(bag, tmp_path / "out")
    prov = _provenance(res.output)
    assert res.job.clip_id == "drive\\xff"
    assert prov.source_files[0]["name"] == "drive\\xff/metadata.yaml"
    lone = bare_mcap(bags["mcap"].path, tmp_path / os.fsdecode(b"lone\xfe.mcap"))
    res = _import(lone, tmp_path / "out")
    assert [f["name"] for f in _provenance(res.output).source_files] == ["lone\\xfe.mcap"]
    assert _import(lone, tmp_path / "out").up_to_date


def test_a_bag_changed_during_the_import_is_named(bags, tmp_path, monkeypatch):
    from atn_data.importers import ros2

    bag = tmp_path / "drive"
    shutil.copytree(bags["sqlite3"].path, bag)
    storage = sorted(bag.glob("*.db3"))[1]
    message = ros2._Run.message
    calls = []

    def touch_then_read(self, *args):
        calls.append(1)
        if len(calls) == 20:
            os.utime(storage, ns=(1, 1))
        return message(self, *args)

    monkeypatch.setattr(ros2._Run, "message", touch_then_read)
    with pytest.raises(ChangedSourceError, match="rewritten while it was imported") as info:
        _import(bag, tmp_path / "out")
    assert info.value.path == storage
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_detection_leaves_this_projects_own_recordings(imported, bags, tmp_path):
    assert not ROS2.detect(imported.output)
    with pytest.raises(BadInputError, match="an atn-data recording already"):
        ROS2.jobs(imported.output)
    (storage,) = sorted(bags["mcap"].path.glob("*.mcap"))
    assert ROS2.detect(storage) and not ROS2.detect(storage, in_tree=True)
    assert ROS2.jobs(storage)[0].sources["bag"] == bags["mcap"].path
    assert not ROS2.detect(tmp_path)


def test_a_ros2_bag_imports_curates_and_trains_a_step(tmp_path, run_cli):
    recordings = tmp_path / "recordings"
    for name in ("drive-1", "test-drive"):
        bag = write_ros2_bag(tmp_path / name, "autoware", "mcap", seconds=6.0).path
        assert _import(bag, recordings).frames == 60
    shards = tmp_path / "shards"
    res = run_cli(
        "-q", "curate", recordings, "--out", shards, "--min-segment-s", "1",
        "--test-clips", "test-*", "--shard-frames", "50",
    )  # fmt: skip
    assert res.code == 0, res.err
    report = json.loads((shards / "report.json").read_text())
    assert [(i["source_format"], i["kept_frames"]) for i in report["inputs"]] == [("ros2", 60)] * 2
    run = tmp_path / "run"
    res = run_cli(
        "-q", "train", shards, "--model", "nvidia", "--epochs", "1", "--batch-size", "8",
        "--samples-per-epoch", "8", "--out", run,
    )  # fmt: skip
    assert res.code == 0, res.err
    assert (run / "model.safetensors").is_file()
    config = json.loads((run / "config.json").read_text())
    assert '"steering_frame": "road_wheel"' in json.dumps(config)
    assert len(json.loads((run / "metrics.json").read_text())["epochs"]) == 1


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_memory_stays_flat_as_the_bag_grows(tmp_path, storage, monkeypatch):
    """Messages stream: a bag three times as long takes no more memory to import. What an
    import holds at once is one chunk of the bag and one of the output (4 MB; 256 KB here,
    so that both bags span several of each), and a first import loads the modules an import
    loads once. Each bag's peak is the lower of two imports: what grows with the bag grows in
    both, while an allocation of something else in the process (another test's thread) that
    fell in one of them does not."""
    import tracemalloc

    from atn_data import layout

    class SmallChunks(layout.RecordingWriter):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, chunk_size=256 * 1024, **kwargs)

    monkeypatch.setattr(layout, "RecordingWriter", SmallChunks)
    _import(write_ros2_bag(tmp_path / "warm", "autoware", storage, 1.0).path, tmp_path / "out")
    peaks, sizes = [], []
    for seconds in (12.0, 36.0):
        bag = write_ros2_bag(tmp_path / f"b{int(seconds)}", "autoware", storage, seconds).path
        sizes.append(sum(p.stat().st_size for p in bag.iterdir()))
        runs = []
        for k in range(2):
            tracemalloc.start()
            try:
                assert not _import(bag, tmp_path / f"out-{seconds:g}-{k}").up_to_date
                runs.append(tracemalloc.get_traced_memory()[1])
            finally:
                tracemalloc.stop()
        peaks.append(min(runs))
    assert sizes[1] > 2.5 * sizes[0]
    # keeping the extra frames' front JPEGs would add about a twelfth of the growth
    assert peaks[1] < peaks[0] + (sizes[1] - sizes[0]) / 20, (peaks, sizes)


def _drive(store, t, rad):
    types = store.types
    drive = types["ackermann_msgs/msg/AckermannDrive"](
        steering_angle=rad, steering_angle_velocity=0.0, speed=9.0, acceleration=0.0, jerk=0.0
    )
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9),
        frame_id="base_link",
    )
    typ = "ackermann_msgs/msg/AckermannDriveStamped"
    return (t, "/ackermann_cmd", typ, types[typ](header=header, drive=drive))


def test_png_frames_are_decoded_and_encoded_once(tmp_path):
    from tests.fixtures.ros2_bags import write_events

    store = typestore()
    pixels = [frame(i, 48, 64) for i in range(3)]
    events = [_drive(store, T0_NS, 0.0)]
    for i, rgb in enumerate(pixels):
        ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        typ, msg = _front_message(store, png.tobytes(), T0_NS + i * 10**8)
        events.append((T0_NS + i * 10**8, "/camera/image_raw/compressed", typ, msg))
    write_events(tmp_path / "png", events)
    as_jpeg = _import(tmp_path / "png", tmp_path / "jpeg")
    assert all(m.value.data[:2] == b"\xff\xd8" for m in _messages(as_jpeg.output, CAMERA_FRONT))
    as_png = _import(tmp_path / "png", tmp_path / "pngs", image_format="png")
    got = [m.value.data for m in _messages(as_png.output, CAMERA_FRONT)]
    for data, rgb in zip(got, pixels, strict=True):
        decoded = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
        assert np.array_equal(decoded, rgb)  # PNG to PNG: the pixels exactly


def test_autoware_auto_reports_are_steering_too(tmp_path):
    from tests.fixtures.ros2_bags import write_events

    store = typestore()
    typ = "autoware_auto_vehicle_msgs/msg/SteeringReport"
    report = store.types[typ](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=T0_NS // 10**9, nanosec=5),
        steering_tire_angle=-0.1,
    )
    only = _front_message(store, jpeg(frame(0)), T0_NS)  # a camera named for no side: the front one
    cam = (T0_NS, "/sensing/camera/camera0/image_rect_color/compressed", *only)
    write_events(tmp_path / "auto", [(T0_NS, "/vehicle/status/steering_status", typ, report), cam])
    res = _import(tmp_path / "auto", tmp_path / "out")
    ((m,),) = [_messages(res.output, STEERING)]
    assert m.log_time_ns == T0_NS // 10**9 * 10**9 + 5
    assert m.value["angle_deg"] == pytest.approx(math.degrees(0.1), rel=1e-6)  # right turn
    assert res.frames == 1


def test_cli_import_refuses_a_bad_map_or_time_in_one_line(bags, tmp_path, run_cli):
    bad = tmp_path / "bad.toml"
    bad.write_text('[brake]\ntopic = "/b"\n')
    res = run_cli("import", bags["mcap"].path, "--topics", bad, "--out", tmp_path / "out")
    assert res.code == 2 and "unknown role [brake]" in res.err and str(bad) in res.err
    assert not (tmp_path / "out").exists()
    res = run_cli("import", bags["mcap"].path, "--time", "bag", "--out", tmp_path / "out")
    assert res.code == 2 and "header or log" in res.err


@pytest.mark.parametrize("how", ["truncated", "garbage", "zeroed_pages"])
def test_a_damaged_sqlite_bag_is_one_bad_input_error_naming_it(bags, tmp_path, how):
    bag = tmp_path / "drive_db3"
    shutil.copytree(bags["sqlite3"].path, bag)
    storage = sorted(bag.glob("*.db3"))[0]
    data = bytearray(storage.read_bytes())
    if how == "truncated":
        data = data[: len(data) // 3]
    elif how == "garbage":
        data[:100] = b"\x07" * 100
    else:  # the pages after the schema overwritten: the messages table is damaged
        data[8192:] = bytes(len(data) - 8192)
    storage.write_bytes(bytes(data))
    with pytest.raises(BadInputError) as info:
        _import(bag, tmp_path / "out")
    assert str(bag) in str(info.value) and "\n" not in str(info.value).strip()


def test_front_jpegs_that_do_not_decode_pass_through_counted(tmp_path, monkeypatch):
    """A cut-short front JPEG is imported byte for byte and counted as not decoding."""
    from tests.fixtures import ros2_bags

    encode, calls = ros2_bags.jpeg, []

    def cut_some(rgb):
        calls.append(1)
        data = encode(rgb)
        return data[:40] if len(calls) in (2, 5, 9) else data

    monkeypatch.setattr(ros2_bags, "jpeg", cut_some)
    written = ros2_bags.write_ros2_bag(tmp_path / "drive", "autoware", "mcap", seconds=1.0)
    res = _import(written.path, tmp_path / "out")
    assert res.undecodable == 3 and res.frames == len(written.front)
    front = [m.value.data for m in _messages(res.output, CAMERA_FRONT)]
    assert front == [data for _t, data in sorted(written.front)]


@pytest.mark.parametrize("kind", ["mcap", "sqlite3"])
def test_read_in_another_process_or_here_the_recording_is_the_same_bytes(
    bags, tmp_path, monkeypatch, kind
):
    """The bag's reader runs forked where it can; where it cannot, the same messages are read
    and their frames made here: the two recordings are one file, byte for byte."""
    from atn_data.importers import read_ahead

    forked = _import(bags[kind].path, tmp_path / "forked")
    monkeypatch.setattr(read_ahead, "can_fork", lambda: False)
    here = _import(bags[kind].path, tmp_path / "here")
    assert forked.frames == here.frames > 0
    assert forked.output.read_bytes() == here.output.read_bytes()


@pytest.mark.parametrize("kind", ["mcap", "ackermann"])
@pytest.mark.parametrize("time_source", ["header", "log"])
def test_signals_read_out_of_their_bytes_are_the_recording_rosbags_decoding_gives(
    bags, tmp_path, monkeypatch, kind, time_source
):
    """The signal topics' numbers are read straight out of their CDR bytes; decoding each
    message with rosbags instead gives the same recording, byte for byte."""
    from atn_data.importers import ros2

    built = []
    build = ros2.FieldReader.build

    def counted(*args):
        built.append(build(*args))
        return built[-1]

    monkeypatch.setattr(ros2.FieldReader, "build", counted)
    fast = _import(bags[kind].path, tmp_path / "fast", time_source=time_source)
    assert built and all(built)  # every signal topic of the profile read the fast way
    monkeypatch.setattr(ros2.FieldReader, "build", lambda *args: None)
    decoded = _import(bags[kind].path, tmp_path / "decoded", time_source=time_source)
    assert fast.frames == decoded.frames > 0
    assert fast.output.read_bytes() == decoded.output.read_bytes()
