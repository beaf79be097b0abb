"""Comma.ai research clips import as the layout says, quirks included."""

from __future__ import annotations

import os
import signal

import h5py
import numpy as np
import pytest

from atn_data.errors import (
    ChangedSourceError,
    MissingSignalError,
    NotHDF5Error,
    TruncatedFileError,
)
from atn_data.importers import ImportOptions, discover, run_job
from atn_data.layout import CAMERA_FRONT, CONTROLS, KINEMATICS, STEERING
from atn_data.reader import RecordingReader
from tests.fixtures.sources import COMMA_CLIP, write_comma_clip


def _messages(path, topic):
    with RecordingReader(path) as rec:
        return list(rec.messages([topic]))


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    root = tmp_path_factory.mktemp("comma")
    write_comma_clip(root, frames=30)
    return root


@pytest.fixture(scope="module")
def imported(clip, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    (job,) = discover(clip)
    result = run_job(job, out, ImportOptions())
    return result


def test_root_clip_pair_and_single_file_discover_the_same_clip(clip):
    (a,) = discover(clip)
    (b,) = discover(clip / "camera" / f"{COMMA_CLIP}.h5")
    (c,) = discover(clip / "log" / f"{COMMA_CLIP}.h5")
    assert a.sources == b.sources == c.sources
    assert a.clip_id == COMMA_CLIP


def test_frames_are_timed_by_the_first_log_row_pointing_at_them(clip, imported):
    frames = _messages(imported.output, CAMERA_FRONT)
    assert len(frames) == 30 == imported.frames
    with h5py.File(clip / "log" / f"{COMMA_CLIP}.h5") as log:
        times, ptr = log["times"][:], log["cam1_ptr"][:]
    first_row = [int(np.flatnonzero(ptr.astype(int) == i)[0]) for i in range(30)]
    expected = np.round(times[first_row] * 1e9).astype(np.int64)
    assert [m.log_time_ns for m in frames] == expected.tolist()
    assert frames[0].value.format == "jpeg"


def test_frames_decode_to_the_camera_pixels(clip, imported):
    import cv2

    frames = _messages(imported.output, CAMERA_FRONT)
    with h5py.File(clip / "camera" / f"{COMMA_CLIP}.h5") as cam:
        raw = cam["X"][7].transpose(1, 2, 0)
    bgr = cv2.imdecode(np.frombuffer(frames[7].value.data, np.uint8), cv2.IMREAD_COLOR)
    err = np.abs(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB).astype(int) - raw.astype(int))
    assert err.mean() < 3  # JPEG 95


def test_steering_is_raw_over_ten_at_the_wheel_at_100hz(clip, imported):
    steering = _messages(imported.output, STEERING)
    with h5py.File(clip / "log" / f"{COMMA_CLIP}.h5") as log:
        raw = log["steering_angle"][:]
    assert len(steering) == len(raw) == 150
    assert steering[10].value == {"angle_deg": raw[10] / 10, "frame": "steering_wheel"}
    dt = np.diff([m.log_time_ns for m in steering])
    assert np.allclose(dt, 1e7, atol=1e3)


def test_kinematics_and_controls_come_from_the_log(imported):
    kin = _messages(imported.output, KINEMATICS)[0].value
    assert kin["speed_mps"] == 25.0
    assert kin["accel_mps2"] == pytest.approx(-0.5)
    assert kin["heading_deg"] is None and kin["curb_distance_m"] is None
    ctl = _messages(imported.output, CONTROLS)[0].value
    assert ctl == {"throttle": 0.2, "brake": 0.0}


def test_provenance_names_sources_with_hashes(imported):
    import blake3

    with RecordingReader(imported.output) as rec:
        prov = rec.provenance()
    assert prov.source_format == "comma" and prov.clip_id == COMMA_CLIP
    assert prov.steer_ratio == 15.3
    names = [f["name"] for f in prov.source_files]
    assert names == [f"camera/{COMMA_CLIP}.h5", f"log/{COMMA_CLIP}.h5"]
    assert prov.sample_rates_hz["camera"] == pytest.approx(20.0)
    assert prov.parameters["jpeg_quality"] == 95
    assert all(len(f["blake3"]) == 64 and "sha256" not in f for f in prov.source_files)
    cam = imported.job.sources["camera"]
    assert prov.source_files[0]["blake3"] == blake3.blake3(cam.read_bytes()).hexdigest()


def test_missing_optional_keys_give_null_fields(tmp_path):
    write_comma_clip(tmp_path / "src", frames=10, drop_keys=("car_accel", "gas", "speed"))
    (job,) = discover(tmp_path / "src")
    result = run_job(job, tmp_path / "out", ImportOptions())
    kin = _messages(result.output, KINEMATICS)[0].value
    assert kin["speed_mps"] is None and kin["accel_mps2"] is None
    assert _messages(result.output, CONTROLS)[0].value == {"throttle": None, "brake": 0.0}


def test_log_without_steering_is_refused(tmp_path):
    write_comma_clip(tmp_path / "src", frames=5, drop_keys=("steering_angle",))
    (job,) = discover(tmp_path / "src")
    with pytest.raises(MissingSignalError, match="steering_angle"):
        run_job(job, tmp_path / "out", ImportOptions())
    assert not list((tmp_path / "out").glob("*"))


def test_camera_shorter_than_log_imports_the_sound_part(tmp_path):
    write_comma_clip(tmp_path / "src", frames=20, camera_frames=12)
    (job,) = discover(tmp_path / "src")
    result = run_job(job, tmp_path / "out", ImportOptions())
    assert result.frames == 12
    assert result.skipped["frames beyond the end of X"] == 8


def test_nan_steering_rows_are_skipped_and_counted(tmp_path):
    write_comma_clip(tmp_path / "src", frames=10, nan_steering_rows=(3, 4, 5))
    (job,) = discover(tmp_path / "src")
    result = run_job(job, tmp_path / "out", ImportOptions())
    assert result.skipped["log rows with NaN steering"] == 3
    assert len(_messages(result.output, STEERING)) == 47


@pytest.mark.parametrize("x_chunks", [(1, 3, 160, 320), None])
def test_not_hdf5_and_truncated_files_are_named(tmp_path, x_chunks):
    cam, log = write_comma_clip(tmp_path / "src", frames=8, x_chunks=x_chunks)
    (job,) = discover(tmp_path / "src")
    data = cam.read_bytes()
    cam.write_bytes(data[: len(data) // 2])
    with pytest.raises(TruncatedFileError) as info:
        run_job(job, tmp_path / "out", ImportOptions())
    assert str(cam) in str(info.value)
    cam.write_bytes(b"not hdf5 at all")
    with pytest.raises(NotHDF5Error, match="not an HDF5 file"):
        run_job(job, tmp_path / "out", ImportOptions())
    assert not list((tmp_path / "out").glob("*.mcap"))
    assert not list((tmp_path / "out").glob(".*partial*"))


def test_png_option_stores_lossless_frames(tmp_path):
    import cv2

    write_comma_clip(tmp_path / "src", frames=4)
    (job,) = discover(tmp_path / "src")
    result = run_job(job, tmp_path / "out", ImportOptions(image_format="png"))
    msg = _messages(result.output, CAMERA_FRONT)[2]
    assert msg.value.format == "png"
    with h5py.File(tmp_path / "src" / "camera" / f"{COMMA_CLIP}.h5") as cam:
        raw = cam["X"][2].transpose(1, 2, 0)
    bgr = cv2.imdecode(np.frombuffer(msg.value.data, np.uint8), cv2.IMREAD_COLOR)
    assert np.array_equal(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), raw)


def test_same_input_gives_identical_bytes(tmp_path):
    write_comma_clip(tmp_path / "src", frames=6)
    (job,) = discover(tmp_path / "src")
    a = run_job(job, tmp_path / "a", ImportOptions()).output.read_bytes()
    b = run_job(job, tmp_path / "b", ImportOptions()).output.read_bytes()
    assert a == b


@pytest.mark.parametrize("slot_bytes", [0, 40_000])
def test_frames_past_the_shared_slot_come_pickled_to_the_same_bytes(
    clip, imported, tmp_path, monkeypatch, slot_bytes
):
    """No frame fits (0) or a few do and the rest come as bytes: the same recording."""
    from atn_data.importers import comma

    monkeypatch.setattr(comma, "SLOT_BYTES", slot_bytes)  # the forked workers see it too
    (job,) = discover(clip)
    got = run_job(job, tmp_path, ImportOptions()).output.read_bytes()
    assert got == imported.output.read_bytes()


@pytest.mark.parametrize("slot_bytes", [None, 0])
def test_blocks_written_as_columns_are_the_bytes_of_message_by_message(
    tmp_path, monkeypatch, slot_bytes
):
    """Blocks of 7 log rows (the first of them, and any with a topic not met before, go
    message by message): rows with NaN steering, bad times, absent signals and frames as views
    of the shared memory or as bytes give the bytes of every block written message by
    message."""
    from atn_data.importers import comma

    write_comma_clip(
        tmp_path / "src", frames=30, drop_keys=("gas",), nan_steering_rows=(0, 1, 2, 40, 41)
    )
    with h5py.File(tmp_path / "src" / "log" / f"{COMMA_CLIP}.h5", "r+") as log:
        times = log["times"][:]
        times[[3, 57, 58, 121]] = [np.nan, -1.0, np.inf, 1e12]
        log["times"][:] = times
    monkeypatch.setattr(comma, "LOG_BLOCK_ROWS", 7)
    if slot_bytes is not None:
        monkeypatch.setattr(comma, "SLOT_BYTES", slot_bytes)
    batched = []
    real = comma._write_rows
    monkeypatch.setattr(comma, "_write_rows", lambda *a: batched.append(real(*a)) or batched[-1])
    (job,) = discover(tmp_path / "src")
    columns = run_job(job, tmp_path / "a", ImportOptions())
    assert batched.count(True) > 10 and batched[0] is False
    monkeypatch.setattr(comma, "_write_rows", lambda *a: False)
    messages = run_job(job, tmp_path / "b", ImportOptions())
    assert columns.output.read_bytes() == messages.output.read_bytes()
    assert columns.skipped == messages.skipped and columns.skipped["log rows with a bad time"] == 4


def test_a_worker_without_the_shared_memory_returns_bytes(clip):
    from atn_data.importers import comma

    cam = str(clip / "camera" / f"{COMMA_CLIP}.h5")
    for ticket in (None, ("not-this-import", 0)):
        frames = comma.encode_frames(cam, [0, 2, 3], ImportOptions(), ticket)
        assert len(frames) == 3 and all(isinstance(f, bytes) for f in frames)
    comma._worker_files.clear()


def test_contiguous_and_chunked_x_import_to_the_same_messages(clip, imported, tmp_path):
    """X stored contiguous is read through a memory map, chunked X with h5py: the same
    frames, rows and times either way."""
    write_comma_clip(tmp_path / "src", frames=30, x_chunks=None)
    (job,) = discover(tmp_path / "src")
    mapped = run_job(job, tmp_path / "out", ImportOptions()).output
    for topic in (CAMERA_FRONT, STEERING, KINEMATICS, CONTROLS):
        got = [(m.log_time_ns, m.value) for m in _messages(mapped, topic)]
        assert got == [(m.log_time_ns, m.value) for m in _messages(imported.output, topic)]


def test_only_whole_contiguous_unfiltered_x_is_mapped(tmp_path):
    from atn_data.importers import comma

    cam, _ = write_comma_clip(tmp_path / "contiguous", frames=6, x_chunks=None)
    camera = comma._CameraFile(cam)
    try:
        block = camera.mapped(2, 5)
        np.testing.assert_array_equal(block, camera.X[2:5])
        assert not block.flags.writeable
    finally:
        del block
        camera.close()
    chunked, _ = write_comma_clip(tmp_path / "chunked", frames=6)
    gz = tmp_path / "gzip.h5"
    with h5py.File(gz, "w") as f:
        f.create_dataset("X", data=np.zeros((4, 3, 160, 320), np.uint8), compression="gzip")
    for path in (chunked, gz):
        camera = comma._CameraFile(path)
        assert camera.mapped(0, 2) is None
        camera.close()


def _import_is_refused_naming(tmp_path, cam):
    """The clip in tmp_path/src imports to one ChangedSourceError naming `cam`, and no output."""
    (job,) = discover(tmp_path / "src")
    with pytest.raises(ChangedSourceError, match="changed while it was imported") as info:
        run_job(job, tmp_path / "out", ImportOptions())
    assert info.value.path == cam
    assert not list((tmp_path / "out").iterdir())


@pytest.mark.parametrize("x_chunks", [(1, 3, 160, 320), None])
def test_a_camera_file_cut_short_during_the_import_is_named(tmp_path, monkeypatch, x_chunks):
    """Mapped (a worker dies of SIGBUS) or read with h5py (which reads zeros past the end):
    one error naming the file, and no output."""
    from atn_data.importers import comma

    cam, _ = write_comma_clip(tmp_path / "src", frames=12, x_chunks=x_chunks)
    monkeypatch.setattr(comma, "LOG_BLOCK_ROWS", 10)  # 2 frames a block
    write_block = comma._write_block
    calls = []

    def cut_short(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            os.truncate(cam, cam.stat().st_size // 3)
        return write_block(*args, **kwargs)

    monkeypatch.setattr(comma, "_write_block", cut_short)
    _import_is_refused_naming(tmp_path, cam)


def test_source_watch_names_a_source_rewritten_or_removed(tmp_path):
    from atn_data.importers.common import SourceWatch

    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    a.write_bytes(b"x" * 10)
    b.write_bytes(b"y" * 10)
    SourceWatch([a, b]).check()
    watch = SourceWatch([a, b])
    os.utime(b, ns=(1, 1))
    with pytest.raises(ChangedSourceError, match="rewritten") as info:
        watch.check()
    assert info.value.path == b
    b.unlink()
    with pytest.raises(ChangedSourceError, match="removed"):
        watch.check()


def _cut_short_and_die(paths, levels, mapped):
    """In a worker: what a mapped hash of a camera file cut short meanwhile comes to."""
    os.truncate(paths[0], paths[0].stat().st_size // 3)
    os.kill(os.getpid(), signal.SIGBUS)


def test_a_hashing_worker_killed_by_a_source_cut_short_is_named(tmp_path, monkeypatch):
    from atn_data.importers import comma

    cam, _ = write_comma_clip(tmp_path / "src", frames=6, x_chunks=None)
    monkeypatch.setattr(comma, "source_file_entries", _cut_short_and_die)
    _import_is_refused_naming(tmp_path, cam)


def _hashed_over_and_over(paths, levels, mapped):
    """In a worker: the clip's camera file hashed a thousand times, each counted in a file."""
    from atn_data.importers.common import hash_file

    count = paths[0].parent.parent / "hashed"
    for i in range(1000):
        hash_file(paths[0], mapped=mapped)
        count.write_text(str(i + 1))
    return []


def test_a_failed_import_stops_its_workers_hash(tmp_path, monkeypatch):
    """The pool's exit waits for the tasks it runs: the hash stops at its next window."""
    from atn_data.errors import BadFieldError
    from atn_data.importers import comma

    cam, _ = write_comma_clip(tmp_path / "src", frames=30)

    def fail(*args, **kwargs):
        raise BadFieldError(cam, "a block that does not parse")

    monkeypatch.setattr(comma, "source_file_entries", _hashed_over_and_over)
    monkeypatch.setattr(comma, "_write_block", fail)
    (job,) = discover(tmp_path / "src")
    with pytest.raises(BadFieldError, match="does not parse"):
        run_job(job, tmp_path / "out", ImportOptions())
    count = tmp_path / "src" / "hashed"
    assert int(count.read_text()) < 1000 if count.exists() else True
