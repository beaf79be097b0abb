"""`atn-data view` on a training run folder: curves from metrics.json and the predictions
evaluation logs back, placed on their clips."""

from __future__ import annotations

import json

import pytest

from atn_data.curate.config import CurateConfig
from atn_data.curate.pipeline import curate
from atn_data.view import save_results, save_rrd
from atn_data.view.entities import model_steering
from atn_data.view.run import curve_group
from tests.fixtures.views import Rrd, model_deg, steering_deg, write_predictions, write_recording

CLIP = "mountain-test-1"
MODEL = "pilotnet-1@0123456789ab"  # evaluate's model id: run name @ weights sha


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A run folder laid out as docs/interfaces.md says, with a predictions sidecar."""
    base = tmp_path_factory.mktemp("run")
    rec = write_recording(base / "rec" / "m.mcap", CLIP, frames=10, model_id=None)
    run = base / "pilotnet-1"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"model": {"name": "pilotnet"}, "seed": 0}))
    epochs = [
        {
            "epoch": e,
            "train_loss": 1.0 / (e + 1),
            "val_loss": 1.5 / (e + 1),
            "val_mae_deg": 3.0 - e,
            "lr": 1e-3,
            "samples": 64,
            "seconds": 1.5,
        }
        for e in range(3)
    ]
    (run / "metrics.json").write_text(json.dumps({"epochs": epochs}))
    write_predictions(run / "predictions" / "test" / f"{CLIP}.mcap", CLIP, rec.times_ns, MODEL)
    return base, rec, run


@pytest.fixture(scope="module")
def scored_run(tmp_path_factory):
    """A run whose predictions name the shards they were scored on (real curation output)."""
    base = tmp_path_factory.mktemp("scored")
    rec = write_recording(
        base / "rec" / "m.mcap", CLIP, frames=60, model_id=None, jam=range(20, 40)
    )
    curate([base / "rec"], base / "shards", CurateConfig(min_segment_s=1.0, balance="none"))
    run = base / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"model": {"name": "atn"}}))
    kept = [t for i, t in enumerate(rec.times_ns) if i not in range(20, 40)]
    write_predictions(
        run / "predictions" / "test" / f"{CLIP}.mcap", CLIP, kept, MODEL, base / "shards"
    )
    return base, rec, run, kept


def test_curves_on_the_epoch_timeline(run_dir, tmp_path):
    _base, _rec, run = run_dir
    out = tmp_path / "run.rrd"
    save_rrd([run], out)
    rrd = Rrd(out)
    loss = "/run/pilotnet-1/loss/train_loss"
    assert [r[0] for r in rrd.rows(loss, "Scalars:scalars")] == pytest.approx([1.0, 0.5, 1 / 3])
    epochs = [
        rb.column("epoch").to_pylist() for rb in rrd.chunks[loss] if "epoch" in rb.schema.names
    ]
    assert sum(epochs, []) == [0, 1, 2]
    assert "/run/pilotnet-1/metrics/val_mae_deg" in rrd.entities
    assert rrd.scalars("/run/pilotnet-1/learning_rate/lr") == pytest.approx([1e-3] * 3)
    assert not [e for e in rrd.entities if e.endswith(("/samples", "/seconds", "/epoch"))]
    (doc,) = rrd.rows("/run/pilotnet-1/config", "TextDocument:text")
    assert '"pilotnet"' in doc[0]


def test_predictions_alone_show_model_and_human(run_dir, tmp_path):
    _base, _rec, run = run_dir
    out = tmp_path / "alone.rrd"
    save_rrd([run], out)
    rrd = Rrd(out)
    root = f"/{CLIP}/steering"
    assert rrd.scalars(model_steering(f"/{CLIP}", MODEL)) == pytest.approx(
        [model_deg(i) for i in range(10)]
    )
    # the sidecar's human_deg stands in for the recording that was not given
    assert rrd.scalars(f"{root}/human") == pytest.approx([steering_deg(i) for i in range(10)])


def test_run_with_its_recording(run_dir, tmp_path):
    base, _rec, run = run_dir
    out = tmp_path / "both.rrd"
    summary = save_rrd([run, base / "rec"], out)
    rrd = Rrd(out)
    assert summary.frames[CLIP] == 10
    model = model_steering(f"/{CLIP}", MODEL)
    assert rrd.index(model, "frame", "Scalars:scalars") == list(range(10))
    assert len(rrd.scalars(f"/{CLIP}/steering/human")) == 10  # from the recording, once


def test_run_alone_shows_its_scored_frames(scored_run, tmp_path):
    _base, rec, run, kept = scored_run
    out = tmp_path / "scored.rrd"
    summary = save_rrd([run], out)
    rrd = Rrd(out)
    assert summary.frames == {CLIP: 40}  # kept frames, from the shards named by the sidecar
    cam = rrd.index(f"/{CLIP}/camera/front", "log_time", "EncodedImage:blob")
    assert cam == kept
    model = model_steering(f"/{CLIP}", MODEL)
    assert rrd.index(model, "frame", "Scalars:scalars") == list(range(40))
    states = [r[0] if r else None for r in rrd.rows(f"/{CLIP}/curation", "StateChange:state")]
    assert states == ["kept (train)", "dropped: jam", "kept (train)", None]
    assert len(rrd.scalars(f"/{CLIP}/steering/human")) == 40  # the shards', not the sidecar's


def test_save_results_defaults_into_the_run(scored_run):
    _base, _rec, run, kept = scored_run
    out, summary = save_results(run)
    assert out == run / "results.rrd" and out.is_file()
    assert summary.frames == {CLIP: 40} and not summary.errors
    assert len(Rrd(out).scalars(model_steering(f"/{CLIP}", MODEL))) == len(kept)
    out.unlink()  # leave the module's run as the other tests expect it


def test_curve_groups():
    assert curve_group("val_steer_loss") == "loss"
    assert curve_group("lr") == "learning_rate"
    assert curve_group("val_mae_deg") == "metrics"
