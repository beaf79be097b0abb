"""`atn-data import` and `atn-data info` from the command line: exit codes, skipping, viewers."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.fixtures.sources import COMMA_CLIP, write_comma_clip, write_udacity_recording

RERUN = Path(sys.executable).parent / "rerun"


def test_import_several_sources_then_skip_when_current(tmp_path, run_cli):
    write_comma_clip(tmp_path / "comma", frames=10)
    write_udacity_recording(tmp_path / "runs" / "lap1", rows=4)
    write_udacity_recording(tmp_path / "runs" / "lap2", rows=4, form="sample")
    out = tmp_path / "rec"
    r = run_cli("-q", "import", tmp_path / "comma", tmp_path / "runs", "--out", out)
    assert r.code == 0, r.err
    assert sorted(p.name for p in out.iterdir()) == [f"{COMMA_CLIP}.mcap", "lap1.mcap", "lap2.mcap"]
    before = {p: p.stat().st_mtime_ns for p in out.iterdir()}
    r = run_cli("-q", "import", tmp_path / "comma", tmp_path / "runs", "--out", out)
    assert r.code == 0 and r.out.count("up to date") == 3
    assert {p: p.stat().st_mtime_ns for p in out.iterdir()} == before
    # a changed input is no longer current
    write_udacity_recording(tmp_path / "runs" / "lap1", rows=5)
    r = run_cli("-q", "import", tmp_path / "runs", "--out", out)
    assert r.out.count("up to date") == 1


def test_parallel_workers_give_the_same_files(tmp_path, run_cli):
    for name in ("a", "b"):
        write_udacity_recording(tmp_path / "runs" / name, rows=4)
    r1 = run_cli("-q", "import", tmp_path / "runs", "--out", tmp_path / "seq")
    r2 = run_cli("-q", "import", tmp_path / "runs", "--out", tmp_path / "par", "--workers", "2")
    assert r1.code == r2.code == 0
    for name in ("a.mcap", "b.mcap"):
        assert (tmp_path / "seq" / name).read_bytes() == (tmp_path / "par" / name).read_bytes()


def test_bad_input_is_one_line_exit_2_and_others_still_import(tmp_path, run_cli):
    write_udacity_recording(tmp_path / "good", rows=3)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "driving_log.csv").write_text("")
    bad = tmp_path / "bad" / "camera" / f"{COMMA_CLIP}.h5"
    write_comma_clip(tmp_path / "bad", frames=3)
    bad.write_bytes(b"this is not HDF5")
    out = tmp_path / "rec"
    r = run_cli("import", tmp_path / "good", tmp_path / "empty", tmp_path / "bad", "--out", out)
    assert r.code == 2
    errors = [line for line in r.err.splitlines() if line.startswith("error:")]
    assert len(errors) == 2
    assert any("driving_log.csv: empty CSV" in e for e in errors)
    assert any(f"{bad}: not an HDF5 file" in e for e in errors)
    assert "Traceback" not in r.err
    assert sorted(p.name for p in out.iterdir()) == ["good.mcap"]


def test_only_bad_input_leaves_no_output_folder(tmp_path, run_cli):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "driving_log.csv").write_text("")
    r = run_cli("import", tmp_path / "empty", "--out", tmp_path / "rec")
    assert r.code == 2 and not (tmp_path / "rec").exists()
    r = run_cli("import", tmp_path / "nowhere", "--out", tmp_path / "rec")
    assert r.code == 2 and "no such file or folder" in r.err


def test_debug_shows_the_traceback(tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "driving_log.csv").write_text("")
    cmd = [sys.executable, "-m", "cli", "--debug", "import", str(tmp_path / "empty")]
    proc = subprocess.run([*cmd, "--out", str(tmp_path / "o")], capture_output=True, text=True)
    assert proc.returncode != 0 and "Traceback" in proc.stderr


def test_info_reports_channels_rates_gaps_and_provenance(tmp_path, run_cli):
    write_comma_clip(tmp_path / "comma", frames=20, nan_steering_rows=(40, 41, 42))
    run_cli("-q", "import", tmp_path / "comma", "--out", tmp_path / "rec")
    r = run_cli("info", tmp_path / "rec", "--json")
    assert r.code == 0
    (info,) = json.loads(r.out)
    channels = {c["topic"]: c for c in info["channels"]}
    assert channels["/camera/front"]["count"] == 20
    assert round(channels["/camera/front"]["rate_hz"]) == 20
    assert round(channels["/vehicle/steering"]["rate_hz"]) == 100
    (gap,) = channels["/vehicle/steering"]["gaps"]
    assert abs(gap["duration_s"] - 0.04) < 1e-6
    assert info["provenance"]["source_format"] == "comma"
    r = run_cli("info", tmp_path / "rec")
    assert "/camera/front" in r.out and "comma" in r.out


def test_rerun_converts_an_output_to_images(tmp_path, run_cli):
    write_udacity_recording(tmp_path / "lap1", rows=3)
    run_cli("-q", "import", tmp_path / "lap1", "--out", tmp_path / "rec")
    rrd = tmp_path / "lap1.rrd"
    subprocess.run(
        [RERUN, "mcap", "convert", tmp_path / "rec" / "lap1.mcap", "-o", rrd],
        check=True,
        capture_output=True,
    )
    printed = subprocess.run([RERUN, "rrd", "print", rrd], capture_output=True, text=True)
    front = [line for line in printed.stdout.splitlines() if "- /camera/front -" in line]
    assert any("EncodedImage:blob" in line and "with 3 rows" in line for line in front)


def test_info_on_damaged_mcap_is_one_line(tmp_path, run_cli):
    write_udacity_recording(tmp_path / "lap1", rows=3)
    run_cli("-q", "import", tmp_path / "lap1", "--out", tmp_path / "rec")
    data = (tmp_path / "rec" / "lap1.mcap").read_bytes()
    (tmp_path / "magic.mcap").write_bytes(data[:8])
    (tmp_path / "half.mcap").write_bytes(data[: len(data) // 2])
    for name in ("magic.mcap", "half.mcap"):
        r = run_cli("info", tmp_path / name)
        assert r.code == 2 and "Traceback" not in r.err
        assert f"{tmp_path / name}: damaged or truncated MCAP" in r.err
