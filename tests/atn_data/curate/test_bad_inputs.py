"""Recordings whose fields are of another schema or encoding: curate reports each one line,
naming the file, and still curates the good recording given beside it."""

from __future__ import annotations

import pytest

from atn_data.layout import CAMERA_FRONT, RecordingWriter
from tests.fixtures.bad_recordings import BAD_RECORDINGS, T0, write_bad_payload
from tests.fixtures.recordings import frame_rgb, jpeg


@pytest.mark.parametrize("kind", sorted(BAD_RECORDINGS))
def test_curate_reports_a_bad_recording_and_curates_the_good_one(kind, tmp_path, run_cli):
    make, message = BAD_RECORDINGS[kind]
    bad = make(tmp_path / f"{kind}.mcap")
    good = write_bad_payload(tmp_path / "good.mcap", frames=120)
    r = run_cli("-q", "curate", bad, good, "--out", tmp_path / "shards", "--min-speed", "0")
    assert r.code == 2, r.err
    assert "Traceback" not in r.err
    errors = [ln for ln in r.err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and str(bad) in errors[0] and message in errors[0], r.err
    assert (tmp_path / "shards" / "manifest.parquet").exists()


def test_a_clip_whose_frames_all_fail_to_decode_is_said_on_the_terminal(tmp_path, run_cli):
    good = write_bad_payload(tmp_path / "good.mcap", frames=120)
    broken = tmp_path / "broken.mcap"
    with RecordingWriter(broken) as w:
        for i in range(120):
            t = T0 + i * 50_000_000
            w.image(CAMERA_FRONT, t, jpeg(frame_rgb(i, 140))[:30], "jpeg")  # truncated
            w.steering(t, 1.0, "road_wheel")
    r = run_cli("-q", "curate", broken, good, "--out", tmp_path / "shards", "--min-speed", "0")
    assert r.code == 0, r.err
    assert f"warning: {broken}: all 120 frames dropped (bad_image 120)" in r.err
