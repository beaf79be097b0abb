"""`ablate --init-from RUN`: every ATN row starts from RUN's weights (the pretrain step's
SegNet and backbone), NVIDIA from scratch, and a finished row is reused only from the same."""

from __future__ import annotations

import json

import pytest


@pytest.mark.slow
def test_atn_rows_start_from_the_given_run(atn_run, tmp_path, run_cli):
    out = tmp_path / "abl"
    args = ["-q", "ablate", "--sim", atn_run.shards, "--rows", "nvidia,no-lstm", "--epochs", "1"]
    args += ["--batch-size", "8", "--samples-per-epoch", "16", "--closed-loop-km", "0.02"]
    res = run_cli(*args, "--init-from", atn_run.run, "--out", out)
    assert res.code == 0, res.err
    atn = json.loads((out / "runs" / "sim" / "no-lstm" / "config.json").read_text())
    loaded = atn["init"]["init_from"]
    assert loaded["source"] == str(atn_run.run)
    assert any(k.startswith("segnet.") for k in loaded["loaded"])
    assert any(k.startswith("backbone.") for k in loaded["loaded"])
    nvidia = json.loads((out / "runs" / "sim" / "nvidia" / "config.json").read_text())
    assert "init_from" not in nvidia["init"]
    table = json.loads((out / "table.json").read_text())
    assert table["settings"]["init_from"] == str(atn_run.run)
    assert "ATN rows start from the SegNet and backbone of" in (out / "table.md").read_text()
    # the finished ATN row was trained from that run: not reused as if from scratch
    res = run_cli(*args, "--out", out)
    assert res.code == 2 and "trained from" in res.err and "asked scratch" in res.err
