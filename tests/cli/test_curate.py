"""`atn-data curate` from the command line: replacing an earlier result takes --overwrite."""

from __future__ import annotations

from tests.fixtures.recordings import Phase, write_comma


def test_other_options_into_an_earlier_result_is_one_line_exit_2(tmp_path, run_cli):
    write_comma(tmp_path / "rec" / "a.mcap", "2016-01-30--11-24-51", [Phase(6, steer_wave_deg=9)])
    out = tmp_path / "shards"
    assert run_cli("-q", "curate", tmp_path / "rec", "--out", out).code == 0
    assert run_cli("-q", "curate", tmp_path / "rec", "--out", out).code == 0  # same again
    r = run_cli("-q", "curate", tmp_path / "rec", "--out", out, "--balance", "bins")
    assert r.code == 2 and "Traceback" not in r.err
    lines = r.err.strip().splitlines()
    assert len(lines) == 1, r.err  # the whole of stderr, should another line come
    assert lines[0].startswith(f"error: {out}: ") and "--overwrite" in lines[0]
    r = run_cli("-q", "curate", tmp_path / "rec", "--out", out, "--balance", "bins", "--overwrite")
    assert r.code == 0, r.err
