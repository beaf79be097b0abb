"""Evaluation reports are named by their split and scoring settings, so one evaluation never
replaces another made with other settings (`ablate` keeps its own names)."""

from __future__ import annotations

from atn_model.evaluate import EvalConfig, report_name


def test_report_names_follow_the_scoring_settings():
    assert report_name(EvalConfig()) == "eval-test.json"
    assert report_name(EvalConfig(split="train", closed_loop=False)) == "eval-train-no-loop.json"
    assert report_name(EvalConfig(closed_loop_km=0.5, seed=2)) == "eval-test-0.5km-seed2.json"
    assert report_name(EvalConfig(failure_run=12, reliance=True)) == (
        "eval-test-fail12-reliance.json"
    )
    assert report_name(EvalConfig(tracks=("suburb",))) == "eval-test-suburb.json"
    # settings that change only the speed of an evaluation do not change its name
    assert report_name(EvalConfig(batch_size=8, workers=2, device="cpu")) == "eval-test.json"
