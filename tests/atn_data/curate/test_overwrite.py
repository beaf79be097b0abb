"""Curating into an --out folder that holds an earlier result: the same inputs and options are
curated again; other inputs or options are refused before any work unless overwrite, and the
earlier result is left as it was."""

from __future__ import annotations

import pytest

from atn_data.curate import CurateConfig, curate
from atn_data.errors import OutputExistsError
from tests.fixtures.recordings import Phase, write_comma

CLIP_A = "2016-01-30--11-24-51"
CLIP_B = "2016-02-02--10-16-58"
CFG = CurateConfig(test_fraction=0.0)


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    d = tmp_path_factory.mktemp("recs")
    a = write_comma(d / "a.mcap", CLIP_A, [Phase(6, steer_wave_deg=12)])
    b = write_comma(d / "b.mcap", CLIP_B, [Phase(6, steer_wave_deg=4)])
    return a, b


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_same_inputs_and_options_are_curated_again(recs, tmp_path, monkeypatch):
    out = tmp_path / "shards"
    curate([recs[0]], out, CFG)
    before = _files(out)
    monkeypatch.chdir(recs[0].parent)  # the same input named by a relative path
    result = curate([recs[0].relative_to(recs[0].parent)], out, CFG)
    after = _files(out)
    assert after.pop("report.json") != before.pop("report.json")  # it names the input as given
    assert after == before and result.report["inputs_given"] == ["a.mcap"]


@pytest.mark.parametrize(
    "change",
    [
        lambda a, b: ([a], CurateConfig(test_fraction=0.0, balance="bins")),
        lambda a, b: ([a, b], CFG),
        lambda a, b: ([b], CFG),
    ],
    ids=["other-options", "more-inputs", "other-inputs"],
)
def test_a_different_result_is_refused_unless_overwrite(recs, tmp_path, change):
    out = tmp_path / "shards"
    curate([recs[0]], out, CFG)
    before = _files(out)
    inputs, cfg = change(*recs)
    with pytest.raises(OutputExistsError, match="--overwrite"):
        curate(inputs, out, cfg)
    assert _files(out) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left
    result = curate(inputs, out, cfg, overwrite=True)
    assert _files(out) != before
    assert result.report["parameters"]["balance"] == cfg.balance


def test_unreadable_earlier_report_is_refused(recs, tmp_path):
    out = tmp_path / "shards"
    curate([recs[0]], out, CFG)
    (out / "report.json").write_text("{not json")
    with pytest.raises(OutputExistsError):
        curate([recs[0]], out, CFG)
    curate([recs[0]], out, CFG, overwrite=True)
