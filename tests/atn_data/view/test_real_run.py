"""`atn-data view` on what the real tools write: curation's shards, a PilotNet trained for one
short epoch and its evaluation's prediction sidecars."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from atn_data.curate.config import CurateConfig
from atn_data.curate.pipeline import curate
from atn_data.layout import MODEL_STEERING
from atn_data.reader import RecordingReader
from atn_data.view import save_results, save_rrd
from atn_data.view.entities import model_steering
from atn_model.config import ModelConfig, TrainConfig
from atn_model.evaluate import EvalConfig, evaluate
from atn_model.train import train
from tests.fixtures.views import Rrd, write_recording

pytestmark = pytest.mark.slow

RERUN = Path(sys.executable).with_name("rerun")
TEST_CLIP = "suburb-test-1"


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    base = tmp_path_factory.mktemp("real")
    write_recording(base / "rec" / "a.mcap", "desert-driver3-lap1", frames=40, model_id=None)
    write_recording(base / "rec" / "b.mcap", TEST_CLIP, frames=20, model_id=None)
    curate([base / "rec"], base / "shards", CurateConfig(test_clips=("suburb-*",), balance="none"))
    tcfg = TrainConfig(epochs=1, batch_size=8, samples_per_epoch=16, device="cpu", rrd_frames=0)
    train(base / "shards", base / "run", ModelConfig(model="nvidia"), tcfg)
    evaluate(base / "run", base / "shards", EvalConfig(closed_loop=False))
    return base


def _sidecar(run: Path) -> tuple[list[int], list[float], str]:
    (path,) = sorted((run / "predictions").rglob("*.mcap"))
    with RecordingReader(path, require_camera=False) as r:
        msgs = list(r.messages([MODEL_STEERING]))
    return (
        [m.log_time_ns for m in msgs],
        [m.value["angle_deg"] for m in msgs],
        msgs[0].value["model_id"],
    )


def test_results_of_a_real_run(evaluated):
    run = evaluated / "run"
    out, summary = save_results(run, evaluated / "results.rrd")
    assert not summary.errors
    rrd = Rrd(out)
    times, angles, model_id = _sidecar(run)
    entity = model_steering(f"/{TEST_CLIP}", model_id)
    assert rrd.index(entity, "log_time", "Scalars:scalars") == times
    assert rrd.scalars(entity) == pytest.approx(angles)
    # the scored clip's frames come from the shards evaluation names, the human's angle too
    assert summary.frames == {TEST_CLIP: 20}
    assert len(rrd.scalars(f"/{TEST_CLIP}/steering/human")) == 20
    assert ("TimeSeries", f"/{TEST_CLIP}/steering") in rrd.views
    states = [r[0] if r else None for r in rrd.rows(f"/{TEST_CLIP}/curation", "StateChange:state")]
    assert states == ["kept (test)", None]
    # curves from metrics.json on the epoch timeline
    (epoch,) = json.loads((run / "metrics.json").read_text())["epochs"]
    assert rrd.scalars("/run/run/loss/train_loss") == pytest.approx([epoch["train_loss"]])
    result = subprocess.run(
        [str(RERUN), "rrd", "verify", str(out)], capture_output=True, timeout=60
    )
    assert result.returncode == 0, result.stderr


def test_a_pipeline_folder_at_once(evaluated, tmp_path):
    """recordings, shards and run side by side in one folder: each taken for what it is."""
    out = tmp_path / "all.rrd"
    summary = save_rrd([evaluated], out)
    assert not summary.errors
    assert summary.frames == {"desert-driver3-lap1": 40, TEST_CLIP: 20}  # from the recordings
    rrd = Rrd(out)
    _times, angles, model_id = _sidecar(evaluated / "run")
    assert rrd.scalars(model_steering(f"/{TEST_CLIP}", model_id)) == pytest.approx(angles)
    assert rrd.index(f"/{TEST_CLIP}/curation", "frame", "StateChange:state") == [0, 19]
    assert rrd.timeline == "frame"
