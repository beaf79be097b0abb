"""DonkeyCar tubs (v2) import as the layout says: deleted records honoured, bad images skipped
and counted, the unitless angle mapped to road-wheel degrees with the layout's sign."""

from __future__ import annotations

import hashlib
import json
import os

import pytest

from atn_data.errors import BadFieldError, ChangedSourceError, EmptyRecordingError, UnsafePathError
from atn_data.importers import ImportOptions, discover, run_job
from atn_data.importers.common import DONKEY_MAX_ANGLE_DEG
from atn_data.layout import CAMERA_FRONT, CONTROLS, KINEMATICS, STEERING
from atn_data.reader import RecordingReader
from tests.fixtures.donkey_tub import BEND, LOOP_MS, T0_MS, steering_by_bend, write_donkey_tub


def _messages(path, topic):
    with RecordingReader(path) as rec:
        return list(rec.messages([topic]))


def _import(tub, out, **options):
    (job,) = discover(tub)
    return run_job(job, out, ImportOptions(**options))


def _tree_digest(root) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode() + p.read_bytes())
    return h.hexdigest()


def test_records_images_and_times_as_the_tub_holds_them(tmp_path):
    tub = tmp_path / "tub_3_21-04-23"
    records = write_donkey_tub(tub, records=24, max_len=10)  # three catalogs
    result = _import(tub, tmp_path / "out")
    assert result.job.format == "donkey" and result.job.clip_id == "tub_3_21-04-23"
    assert result.frames == 24 and not result.skipped
    frames = _messages(result.output, CAMERA_FRONT)
    assert [m.value.data for m in frames] == [
        (tub / "images" / r["cam/image_array"]).read_bytes() for r in records
    ]
    assert frames[0].value.format == "jpeg"
    assert [m.log_time_ns for m in frames] == [(T0_MS + LOOP_MS * i) * 10**6 for i in range(24)]
    controls = _messages(result.output, CONTROLS)
    assert controls[0].value == {"throttle": 0.35, "brake": None}
    assert _messages(result.output, KINEMATICS)[0].value["speed_mps"] is None
    with RecordingReader(result.output) as rec:
        prov = rec.provenance()
    assert prov.source_format == "donkey"
    assert prov.sample_rates_hz["camera"] == 20.0
    names = [f["name"] for f in prov.source_files]
    assert names[:3] == ["manifest.json", "catalog_0.catalog", "catalog_0.catalog_manifest"]
    assert "images/" in names and all("blake3" in f for f in prov.source_files)


def test_sign_on_a_left_and_a_right_bend(tmp_path):
    """user/angle -1 is full left; the layout steers positive right."""
    tub = tmp_path / "tub"
    records = write_donkey_tub(tub, records=30)
    result = _import(tub, tmp_path / "out")
    steering = [m.value["angle_deg"] for m in _messages(result.output, STEERING)]
    by_bend = steering_by_bend(steering, records, list(range(30)))
    assert by_bend["left"] == pytest.approx(-BEND * DONKEY_MAX_ANGLE_DEG)
    assert by_bend["right"] == pytest.approx(BEND * DONKEY_MAX_ANGLE_DEG)
    assert by_bend["straight"] == 0.0
    assert _messages(result.output, STEERING)[0].value["frame"] == "road_wheel"
    with RecordingReader(result.output) as rec:
        units = rec.provenance().units
    assert "-1 full left" in units["steering_source"]


def test_max_angle_option_scales_and_is_recorded(tmp_path):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=12)
    result = _import(tub, tmp_path / "out", donkey_max_angle_deg=30.0)
    steering = [m.value["angle_deg"] for m in _messages(result.output, STEERING)]
    assert min(steering) == pytest.approx(-BEND * 30.0)
    with RecordingReader(result.output) as rec:
        assert rec.provenance().parameters["donkey_max_angle_deg"] == 30.0


def test_deleted_records_are_never_imported_and_are_counted(tmp_path):
    tub = tmp_path / "tub"
    records = write_donkey_tub(tub, records=20, max_len=8, deleted=(0, 9, 10, 19))
    result = _import(tub, tmp_path / "out")
    assert result.frames == 16
    assert result.skipped == {"records marked deleted": 4}
    frames = _messages(result.output, CAMERA_FRONT)
    kept = [r for r in records if r["_index"] not in (0, 9, 10, 19)]
    assert [m.value.data for m in frames] == [
        (tub / "images" / r["cam/image_array"]).read_bytes() for r in kept
    ]


def test_zero_byte_and_corrupt_images_are_skipped_and_counted(tmp_path):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=12, zero_byte=(2, 5), corrupt=(7,))
    (tub / "images" / "9_cam_image_array_.jpg").unlink()
    result = _import(tub, tmp_path / "out")
    assert result.frames == 8
    assert result.skipped == {"zero-byte or corrupt images": 3, "records whose image is missing": 1}


def test_autopilot_records_keep_their_frame_but_no_human_steering(tmp_path):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=10, pilot=(3, 4))
    result = _import(tub, tmp_path / "out")
    assert result.frames == 10
    assert result.skipped == {"records steered by the autopilot (no human steering)": 2}
    assert len(_messages(result.output, STEERING)) == 8


def test_odometry_speed_is_read_when_the_tub_has_it(tmp_path):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=6, speed=True)
    result = _import(tub, tmp_path / "out")
    speeds = [m.value["speed_mps"] for m in _messages(result.output, KINEMATICS)]
    assert speeds == pytest.approx([2.5 + 0.01 * i for i in range(6)])


def test_reimport_is_byte_identical_and_the_tub_is_untouched(tmp_path):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=12, deleted=(4,), corrupt=(6,))
    before = _tree_digest(tub)
    a = _import(tub, tmp_path / "a")
    b = _import(tub, tmp_path / "b")
    assert a.output.read_bytes() == b.output.read_bytes()
    assert _tree_digest(tub) == before
    again = _import(tub, tmp_path / "a")
    assert again.up_to_date


def test_linked_images_are_read_inside_the_tub_only_and_hashed_as_a_fresh_listing(tmp_path):
    """An image linked to another inside the tub is read through the link; one linked out of
    the tub is refused and counted; the images' digest is the one a fresh listing gives."""
    from atn_data.importers import current_sources

    tub = tmp_path / "tub"
    records = write_donkey_tub(tub, records=6)
    images = tub / "images"
    inside, outside = images / records[1]["cam/image_array"], images / records[3]["cam/image_array"]
    inside.unlink()
    inside.symlink_to(records[0]["cam/image_array"])
    away = tmp_path / "elsewhere.jpg"
    away.write_bytes(outside.read_bytes())
    outside.unlink()
    outside.symlink_to(away)
    (images / "not-a-record.jpg").write_bytes(b"\xff\xd8 stray bytes")
    result = _import(tub, tmp_path / "out")
    assert result.frames == 5
    assert result.skipped == {"images refused (links outside the recording folder)": 1}
    frames = _messages(result.output, CAMERA_FRONT)
    assert frames[1].value.data == (images / records[0]["cam/image_array"]).read_bytes()
    with RecordingReader(result.output) as rec:
        kept = rec.provenance().source_files
    assert kept == current_sources(result.job)
    assert _import(tub, tmp_path / "out").up_to_date


@pytest.mark.parametrize(
    "mangle, match",
    [
        (lambda t: (t / "manifest.json").write_text('["cam/image_array"]\n'), "1 lines, a tub"),
        (
            lambda t: (t / "manifest.json").write_text("[]\n[]\n{}\n{}\n{not json\n"),
            "not JSON lines",
        ),
        (
            lambda t: (t / "manifest.json").write_text(
                '[]\n[]\n{}\n{}\n{"paths": ["../../etc/passwd"], "deleted_indexes": []}\n'
            ),
            "is not a catalog_N.catalog name",
        ),
    ],
    ids=["short", "not-json", "escaping-catalog"],
)
def test_a_bad_manifest_is_one_error_naming_it(tmp_path, mangle, match):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=4)
    mangle(tub)
    with pytest.raises(BadFieldError, match=match) as err:
        _import(tub, tmp_path / "out")
    assert str(err.value).startswith(str(tub / "manifest.json"))
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_a_tub_of_only_deleted_records_is_empty(tmp_path):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=3, deleted=(0, 1, 2))
    with pytest.raises(EmptyRecordingError, match="3 records marked deleted"):
        _import(tub, tmp_path / "out")
    assert not list((tmp_path / "out").glob("*"))


def _rewrite_record(tub, index: int, line: str) -> None:
    """Replace the catalog line of record `index` (one catalog) with `line`, as raw text."""
    cat = tub / "catalog_0.catalog"
    lines = cat.read_text().splitlines()
    lines[index] = line
    cat.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "line",
    [
        '{"_timestamp_ms": 1' + "0" * 5000 + "}",  # more digits than Python converts
        "[" * 100_000 + "]" * 100_000,  # deeper than the parser recurses
    ],
    ids=["5000-digits", "deeply-nested"],
)
def test_catalog_lines_json_cannot_read_are_skipped_and_counted(tmp_path, line):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=6)
    _rewrite_record(tub, 2, line)
    result = _import(tub, tmp_path / "out")
    assert result.frames == 5
    assert result.skipped == {"catalog lines that are not JSON": 1}


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("_timestamp_ms", "1e20", "line 3 \\(record 2\\) `_timestamp_ms`: time 1000000000000000"),
        ("_timestamp_ms", "1" + "0" * 400, "`_timestamp_ms`: time about 2\\^"),
        ("user/angle", "1" + "0" * 400, "line 3 \\(record 2\\): `user/angle` is beyond what a"),
        ("user/angle", "1e308", "`user/angle` is beyond what a float holds"),  # x 25 degrees
        ("enc/speed", "-" + "9" * 400, "`enc/speed` is beyond what a float holds"),
    ],
    ids=["time-1e20", "time-huge-int", "angle-huge-int", "angle-scaled-past-float", "speed"],
)
def test_a_number_no_recording_holds_is_one_error_naming_the_record(tmp_path, field, value, match):
    tub = tmp_path / "tub"
    records = write_donkey_tub(tub, records=6, speed=True)
    fields = {k: json.dumps(v) for k, v in records[2].items()}
    fields[field] = value
    _rewrite_record(tub, 2, "{" + ", ".join(f'"{k}": {v}' for k, v in fields.items()) + "}")
    with pytest.raises(BadFieldError, match=match) as err:
        _import(tub, tmp_path / "out")
    assert str(err.value).startswith(f"{tub / 'catalog_0.catalog'}: line 3 (record 2)")
    assert "\n" not in str(err.value) and not list((tmp_path / "out").iterdir())


def test_a_catalog_line_longer_than_a_line_may_be_is_one_error(tmp_path, monkeypatch):
    """The line is refused once the limit is read, never read whole."""
    from atn_data.importers import common

    monkeypatch.setattr(common, "MAX_LINE_BYTES", 64 * 1024, raising=False)
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=6)
    _rewrite_record(tub, 3, '{"pad": "' + "x" * 4_000_000 + '"}')
    with pytest.raises(BadFieldError, match="line 4 is longer than 65536 characters") as err:
        _import(tub, tmp_path / "out")
    assert err.value.path == tub / "catalog_0.catalog"
    assert not list((tmp_path / "out").iterdir())


def test_a_catalog_manifest_linking_out_of_the_tub_is_never_hashed(tmp_path):
    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=6)
    side = tub / "catalog_0.catalog_manifest"
    outside = tmp_path / "elsewhere"
    outside.write_bytes(side.read_bytes())
    side.unlink()
    side.symlink_to(outside)
    with pytest.raises(UnsafePathError, match="links outside the recording folder") as err:
        _import(tub, tmp_path / "out")
    assert err.value.path == side and not list((tmp_path / "out").iterdir())


def _cut(path):
    os.truncate(path, path.stat().st_size // 2)


def _append(path):
    with open(path, "ab") as f:
        f.write(b"\n")


@pytest.mark.parametrize(
    "change, victim",
    [
        (_cut, "images/5_cam_image_array_.jpg"),  # not read yet when it changes
        (_cut, "images/0_cam_image_array_.jpg"),  # read already
        (_append, "catalog_0.catalog"),
        (lambda p: os.utime(p, ns=(1, 1)), "manifest.json"),
    ],
    ids=["image-ahead", "image-behind", "catalog", "manifest"],
)
def test_a_tub_changed_during_its_import_is_one_error_and_no_output(
    tmp_path, monkeypatch, change, victim
):
    from atn_data.importers import donkey

    tub = tmp_path / "tub"
    write_donkey_tub(tub, records=8)
    image = donkey._image
    calls = []

    def change_then_read(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            change(tub / victim)
        return image(*args, **kwargs)

    monkeypatch.setattr(donkey, "_image", change_then_read)
    with pytest.raises(ChangedSourceError, match="while it was imported") as err:
        _import(tub, tmp_path / "out")
    assert err.value.path == tub / victim
    assert not list((tmp_path / "out").iterdir())
