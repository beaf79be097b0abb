"""`atn-data pretrain` through the real entry point: bad input is one line and exit 2, an
earlier run is kept unless --overwrite, and a small run prints its scores and what it wrote."""

from __future__ import annotations

import pytest

SMALL = ("--frames", "4", "--heldout", "1", "--epochs", "1", "--batch-size", "4")


def _one_error(r, *words: str) -> None:
    assert r.code == 2 and "Traceback" not in r.err, r.err
    errors = [ln for ln in r.err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, r.err
    for w in words:
        assert w in errors[0], r.err


def test_bad_inputs_are_one_line_exit_2(tmp_path, run_cli):
    junk = tmp_path / "junk.zip"
    junk.write_text("not a zip")
    _one_error(
        run_cli("-q", "pretrain", "--out", tmp_path / "a", "--set", junk),
        str(junk),
        "not a segmentation set",
    )
    _one_error(
        run_cli("-q", "pretrain", "--out", tmp_path / "b", "--set", tmp_path),
        str(tmp_path),
        "not a file",
    )
    _one_error(
        run_cli("-q", "pretrain", "--out", tmp_path / "c", "--eval-shards", tmp_path / "none"),
        "not a curated shards folder",
    )
    r = run_cli("-q", "pretrain", "--out", tmp_path / "d", "--epochs", "0")
    assert r.code == 2 and "epochs" in r.err and "Traceback" not in r.err
    r = run_cli("-q", "pretrain", "--out", tmp_path / "e", "--backbone", "alexnet")
    assert r.code == 2 and "backbone" in r.err and "Traceback" not in r.err
    (tmp_path / "file").write_text("x")
    _one_error(run_cli("-q", "pretrain", "--out", tmp_path / "file"), "not a run folder")


@pytest.mark.slow
def test_small_run_then_refuses_to_overwrite(tmp_path, run_cli):
    run = tmp_path / "pre"
    r = run_cli("-q", "pretrain", "--out", run, *SMALL, "--no-flow", "--workers", "1")
    assert r.code == 0, r.err
    assert "held-out suburb" in r.out and "mIoU" in r.out and "tensors for --init-from" in r.out
    assert (run / "model.safetensors").exists() and (run / "segmentation-set.zip").exists()
    before = (run / "model.safetensors").read_bytes()
    _one_error(run_cli("-q", "pretrain", "--out", run, *SMALL), str(run), "--overwrite")
    assert (run / "model.safetensors").read_bytes() == before
    r = run_cli("-q", "pretrain", "--out", run, *SMALL, "--no-flow", "--overwrite")
    assert r.code == 0, r.err
