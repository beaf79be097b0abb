"""`atn-data view` on recordings: what lands in the .rrd, read back with rerun-sdk's reader."""

from __future__ import annotations

import gc
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

import schemas
from atn_data.view import ViewOptionError, ViewOptions, save_rrd
from atn_data.view.flow import flow_to_rgb
from tests.fixtures.views import (
    PERIOD_NS,
    Rrd,
    label_ids,
    model_deg,
    steering_deg,
    write_predictions,
    write_recording,
)

CLIP = "desert-driver3-lap1"
ROOT = f"/{CLIP}"
FRONT = f"{ROOT}/camera/front"
RERUN = Path(sys.executable).with_name("rerun")


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("rec") / "clip.mcap", CLIP, frames=30)


@pytest.fixture(scope="module")
def saved(rec, tmp_path_factory):
    out = tmp_path_factory.mktemp("rrd") / "view.rrd"
    summary = save_rrd([rec.path], out)
    return out, summary, Rrd(out)


def test_entities_and_counts(saved):
    _out, summary, rrd = saved
    assert summary.frames == {CLIP: 30}
    expected = {
        FRONT,
        f"{FRONT}/segmentation",
        f"{ROOT}/steering/human",
        f"{ROOT}/steering/model/run-a",
        f"{ROOT}/kinematics/speed_mps",
        f"{ROOT}/kinematics/accel_mps2",
        f"{ROOT}/kinematics/heading_deg",
        f"{ROOT}/kinematics/curb_distance_m",
        f"{ROOT}/controls/throttle",
    }
    assert expected <= rrd.entities
    assert f"{ROOT}/flow" not in rrd.entities  # only with --flow
    assert len(rrd.rows(FRONT, "EncodedImage:blob")) == 30
    assert len(rrd.rows(f"{FRONT}/segmentation", "EncodedImage:blob")) == 30
    # accel is null on every third frame: those rows are absent, not zero
    assert len(rrd.scalars(f"{ROOT}/kinematics/accel_mps2")) == 20
    assert [s.recording_id for s in rrd.recordings] and len(rrd.blueprints) == 1


def test_default_blueprint_camera_large_plots_beside(saved):
    _out, _summary, rrd = saved
    assert ("2D", FRONT) in rrd.views
    assert ("TimeSeries", f"{ROOT}/steering") in rrd.views  # human and model on one plot
    for f in ("speed_mps", "accel_mps2", "heading_deg", "curb_distance_m"):
        assert ("TimeSeries", f"{ROOT}/kinematics/{f}") in rrd.views
    assert [3.0, 2.0] in rrd.column_shares  # camera column wider than the plots
    assert rrd.timeline == "frame"


def test_camera_bytes_pass_through(saved, rec):
    _out, _summary, rrd = saved
    blobs = [bytes(row[0]) for row in rrd.rows(FRONT, "EncodedImage:blob")]
    assert blobs == rec.jpegs
    assert {row[0] for row in rrd.rows(FRONT, "EncodedImage:media_type")} == {"image/jpeg"}


def test_timelines_are_log_time_and_frame(saved, rec):
    _out, _summary, rrd = saved
    assert rrd.index(FRONT, "log_time", "EncodedImage:blob") == rec.times_ns
    assert rrd.index(FRONT, "frame", "EncodedImage:blob") == list(range(30))
    assert rrd.index(f"{ROOT}/steering/human", "frame", "Scalars:scalars") == list(range(30))


def test_human_and_model_steering_values(saved):
    _out, _summary, rrd = saved
    human = rrd.scalars(f"{ROOT}/steering/human")
    model = rrd.scalars(f"{ROOT}/steering/model/run-a")
    assert human == pytest.approx([steering_deg(i) for i in range(30)])
    assert model == pytest.approx([model_deg(i) for i in range(30)])
    names = rrd.rows(f"{ROOT}/steering/model/run-a", "SeriesLines:names")
    assert names == [["run-a"]]


def _class_colours() -> np.ndarray:
    colours = np.zeros((256, 3), np.uint8)
    for c in schemas.seg_classes():
        colours[c.id] = c.color
    return colours


def test_segmentation_shown_in_the_class_colours(saved, rec):
    """By default each label goes to Rerun as a PNG in the class colours, half opaque over
    the camera; the info panel names the colours."""
    _out, _summary, rrd = saved
    entity = f"{FRONT}/segmentation"
    blobs = rrd.rows(entity, "EncodedImage:blob")
    assert {row[0] for row in rrd.rows(entity, "EncodedImage:media_type")} == {"image/png"}
    assert rrd.index(entity, "frame", "EncodedImage:blob") == list(range(30))
    for i in (0, 17):
        bgr = cv2.imdecode(np.frombuffer(bytes(blobs[i][0]), np.uint8), cv2.IMREAD_COLOR)
        np.testing.assert_array_equal(bgr[..., ::-1], _class_colours()[label_ids(i)])
    assert rrd.rows(entity, "EncodedImage:opacity") == [[0.5]]
    assert rrd.rows(entity, "EncodedImage:draw_order")[0][0] > 0  # over the camera
    assert not rrd.rows("/", "AnnotationContext:context")  # no class ids to name
    (doc,) = rrd.rows(f"{ROOT}/info", "TextDocument:text")
    for c in schemas.seg_classes():
        assert f"{c.id} `{c.name}`: {c.color}" in doc[0]


def test_segmentation_as_class_ids(rec, tmp_path):
    """--class-ids: the labels decoded, as Rerun's SegmentationImage with the class table."""
    out = tmp_path / "ids.rrd"
    save_rrd([rec.path], out, ViewOptions(class_ids=True))
    rrd = Rrd(out)
    buffers = rrd.rows(f"{FRONT}/segmentation", "SegmentationImage:buffer")
    fmt = rrd.rows(f"{FRONT}/segmentation", "SegmentationImage:format")[0][0]
    assert (fmt["width"], fmt["height"]) == (320, 160)
    assert len(buffers) == 30 and not rrd.rows(f"{FRONT}/segmentation", "EncodedImage:blob")
    for i in (0, 17):
        ids = np.frombuffer(bytes(buffers[i][0]), np.uint8).reshape(160, 320)
        np.testing.assert_array_equal(ids, label_ids(i))
    ((context,),) = rrd.rows("/", "AnnotationContext:context")
    table = {c["class_id"]: c["class_description"]["info"] for c in context}
    for c in schemas.seg_classes():
        r, g, b = c.color
        assert table[c.id]["label"] == c.name
        assert table[c.id]["color"] == (r << 24) | (g << 16) | (b << 8) | 0xFF


def test_rerun_verifies_the_file(saved):
    out, _summary, _rrd = saved
    result = subprocess.run(
        [str(RERUN), "rrd", "verify", str(out)], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0, result.stderr
    assert "verified without error" in result.stderr + result.stdout


def test_no_partial_file_left(saved):
    out, _summary, _rrd = saved
    assert sorted(p.name for p in out.parent.iterdir()) == ["view.rrd"]


def test_garbage_collector_left_as_found(rec, tmp_path):
    """The view freezes older objects out of the collector only while it logs, and leaves a
    process's own frozen objects frozen."""
    assert gc.get_freeze_count() == 0
    save_rrd([rec.path], tmp_path / "a.rrd", ViewOptions(max_frames=3))
    assert gc.get_freeze_count() == 0
    gc.freeze()
    try:
        save_rrd([rec.path], tmp_path / "b.rrd", ViewOptions(max_frames=3))
        assert gc.get_freeze_count() > 0  # (frozen objects may die meanwhile: not a count)
    finally:
        gc.unfreeze()


def test_max_frames_start_end_topics(rec, tmp_path):
    out = tmp_path / "a.rrd"
    save_rrd([rec.path], out, ViewOptions(max_frames=7))
    rrd = Rrd(out)
    assert rrd.index(FRONT, "frame", "EncodedImage:blob") == list(range(7))
    assert len(rrd.scalars(f"{ROOT}/steering/human")) == 7

    # --start 1.0 --end 1.5 at ~15 Hz: frames 15..22 (log time t0 + i * 66.67 ms)
    save_rrd([rec.path], out, ViewOptions(start_s=1.0, end_s=1.5, max_frames=5))
    rrd = Rrd(out)
    assert rrd.index(FRONT, "frame", "EncodedImage:blob") == [15, 16, 17, 18, 19]

    save_rrd([rec.path], out, ViewOptions(start_s=1.0, end_s=1.5))
    frames = Rrd(out).index(FRONT, "frame", "EncodedImage:blob")
    expect = [i for i in range(30) if 1.0e9 <= i * PERIOD_NS < 1.5e9]
    assert frames == expect

    save_rrd([rec.path], out, ViewOptions(topics=("/camera/front", "/model/steering")))
    rrd = Rrd(out)
    logged = {e for e in rrd.entities if e.startswith(ROOT) and not e.endswith("/info")}
    assert logged == {FRONT, f"{ROOT}/steering/model/run-a"}


def test_bad_options_are_refused():
    with pytest.raises(ViewOptionError, match="unknown topic"):
        ViewOptions(topics=("/camera/top",))
    with pytest.raises(ViewOptionError, match="after"):
        ViewOptions(start_s=2.0, end_s=1.0)
    with pytest.raises(ViewOptionError):
        ViewOptions(max_frames=0)


def test_flow_is_logged_as_colour(rec, tmp_path):
    out = tmp_path / "flow.rrd"
    save_rrd([rec.path], out, ViewOptions(flow=True, max_frames=6))
    rrd = Rrd(out)
    rows = rrd.rows(f"{ROOT}/flow", "Image:buffer")
    assert len(rows) == 5  # none for the first frame
    assert rrd.index(f"{ROOT}/flow", "frame", "Image:buffer") == [1, 2, 3, 4, 5]
    img = np.frombuffer(bytes(rows[0][0]), np.uint8).reshape(160, 320, 3)
    assert img.max() > 0  # the lane line moves


def test_flow_colouring():
    still = flow_to_rgb(np.zeros((4, 4, 2), np.float32))
    assert still.max() == 0
    right = flow_to_rgb(np.tile(np.array([4.0, 0.0], np.float32), (4, 4, 1)), max_px=8.0)
    r, g, b = right[0, 0].astype(int)
    assert r > 100 and g < 10 and b < 10  # hue 0 (red), half brightness
    down = flow_to_rgb(np.tile(np.array([0.0, 8.0], np.float32), (4, 4, 1)), max_px=8.0)
    assert down[0, 0].max() == 255 and down[0, 0].argmax() != 0


def test_folder_of_recordings_and_sidecar_predictions(tmp_path):
    folder = tmp_path / "rec"
    a = write_recording(folder / "a.mcap", "suburb-test-1", frames=8, model_id=None)
    write_recording(folder / "b.mcap", "mountain-test-1", frames=5, labels=False, model_id=None)
    run = tmp_path / "eval"
    write_predictions(run / "suburb-test-1.mcap", "suburb-test-1", a.times_ns[2:], "run-b")
    out = tmp_path / "all.rrd"
    summary = save_rrd([folder, run / "suburb-test-1.mcap"], out)
    assert summary.frames == {"suburb-test-1": 8, "mountain-test-1": 5}
    rrd = Rrd(out)
    model = "/suburb-test-1/steering/model/run-b"
    assert rrd.scalars(model) == pytest.approx([model_deg(i) for i in range(6)])
    # the sidecar has no camera: its frames come from the clip's recording
    assert rrd.index(model, "frame", "Scalars:scalars") == list(range(2, 8))
    assert "/mountain-test-1/camera/front/segmentation" not in rrd.entities


def test_same_clip_twice_is_refused_once(rec, tmp_path):
    copy = tmp_path / "copy.mcap"
    copy.write_bytes(rec.path.read_bytes())
    summary = save_rrd([rec.path, copy], tmp_path / "twice.rrd")
    (err,) = summary.errors
    assert "already shown from" in str(err) and str(copy) in str(err)
    assert len(Rrd(tmp_path / "twice.rrd").rows(FRONT, "EncodedImage:blob")) == 30
