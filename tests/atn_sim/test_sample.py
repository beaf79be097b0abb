"""`atn-data sample`: the plan, the layout of docs/interfaces.md, and that it imports through
the Udacity and Comma importers."""

from __future__ import annotations

import json
import math

import h5py
import numpy as np
import pytest
from numpy.lib.stride_tricks import sliding_window_view

from atn_data.layout import CAMERA_FRONT, KINEMATICS, LABELS, STEERING
from atn_data.reader import RecordingReader
from atn_sim.record_comma import CommaClip, _record
from atn_sim.record_udacity import drive
from atn_sim.sample import DEFAULT_MINUTES, VAL_ROAD_OFFSET, plan_sample
from atn_sim.track import make_track
from atn_sim.vehicle import WHEELBASE_M
from schemas.constants import COMMA_STEER_RATIO
from tests.fixtures.seeds import seed


def test_plan_has_six_drivers_twice_on_desert_test_and_validation_drives_and_comma_clips():
    plan = plan_sample(DEFAULT_MINUTES, seed=seed(0))
    names = [c.name for c in plan.udacity]
    assert names[:2] == ["desert-driver1-lap1", "desert-driver1-lap2"]
    assert sum(n.startswith("desert-driver") for n in names) == 12
    assert len({c.style for c in plan.udacity if c.track == "desert"}) == 6
    for track in ("suburb", "mountain"):
        tests = [c for c in plan.udacity if c.name.startswith(f"{track}-test-")]
        vals = [c for c in plan.udacity if c.name.startswith(f"{track}-val-")]
        assert len(tests) == 3 and len({c.style for c in tests}) == 3  # several drivers
        assert {c.seed for c in tests} == {seed(0)} and {c.track for c in tests} == {track}
        assert len(vals) == 2 and {c.seed for c in vals} == {seed(0) + VAL_ROAD_OFFSET}
    assert len(plan.comma) == 6 and sum(not c.night and c.jam is None for c in plan.comma) == 4
    assert sum(c.night for c in plan.comma) == 1 and sum(c.jam is not None for c in plan.comma) == 1
    for c in plan.comma:
        assert len(c.name) == 20 and c.name[10:12] == "--"
    # A few thousand frames per source at the default size.
    desert_rows = sum(c.duration_s for c in plan.udacity if c.track == "desert") * 14
    assert desert_rows > 3000 and sum(c.duration_s for c in plan.comma) * 20 > 3000
    # --minutes scales every clip; the same seed plans the same sample.
    half = plan_sample(DEFAULT_MINUTES / 2, seed=seed(0))
    assert half.udacity[0].duration_s == pytest.approx(plan.udacity[0].duration_s / 2)
    assert plan_sample(DEFAULT_MINUTES, seed=seed(0)) == plan
    assert plan_sample(DEFAULT_MINUTES, seed=seed(1)) != plan


def test_the_benchmark_preset_holds_ten_minutes_of_test_driving_per_track():
    bench = plan_sample(seed=seed(0), preset="benchmark")
    assert bench.preset == "benchmark"
    laps = [c for c in bench.udacity if c.track == "desert"]
    assert len(laps) == 24 and len({c.style for c in laps}) == 6
    assert len({round(c.start_s) for c in laps}) == 24  # each lap its own stretch of desert
    for track in ("suburb", "mountain"):
        tests = [c for c in bench.udacity if c.name.startswith(f"{track}-test-")]
        assert len({c.style for c in tests}) == len(tests) >= 4
        assert sum(c.duration_s for c in tests) >= 600.0 - 1e-6
        vals = [c for c in bench.udacity if c.name.startswith(f"{track}-val-")]
        assert sum(c.duration_s for c in vals) >= 300.0 - 1e-6
        assert {c.seed for c in vals}.isdisjoint({c.seed for c in tests})
    assert len(bench.comma) == 8 and sum(c.night for c in bench.comma) == 1
    assert sum(c.jam is not None for c in bench.comma) == 1
    assert len({c.name for c in bench.comma}) == 8
    with pytest.raises(ValueError, match="preset"):
        plan_sample(seed=0, preset="huge")


def test_test_drives_go_through_the_curves_on_stretches_of_their_own():
    """Test drives are placed on the most curved stretches of their road, most curved first,
    each on a stretch of its own: the first is more curved than three in four stretches."""
    plan = plan_sample(seed=seed(0))
    for track in ("suburb", "mountain"):
        drives = [c for c in plan.udacity if c.name.startswith(f"{track}-test-")]
        kappa = np.abs(make_track(track, seed(0), length_m=9000.0).kappa)
        span = int(drives[0].duration_s * float(np.mean(make_track(track, seed(0)).speed_mps)))
        cum = np.concatenate([[0.0], np.cumsum(kappa)])
        curv = [cum[int(c.start_s) + span] - cum[int(c.start_s)] for c in drives]
        windows = cum[span:] - cum[:-span]
        assert curv[0] > np.quantile(windows, 0.75), (curv, np.quantile(windows, 0.75))
        assert curv == sorted(curv, reverse=True)
        starts = sorted(c.start_s for c in drives)
        assert all(b - a >= span for a, b in zip(starts, starts[1:], strict=False))


def test_comma_clips_steer_through_bends(tmp_path):
    """The highway has bends, as comma's Bay Area freeways do: a clip through one turns the
    steering wheel as far as the bend's geometry asks, not just by the hands' noise. The clip
    is placed before the sharpest sustained bend of its road, so the check holds for any seed."""
    s = seed(0)
    kappa = make_track("highway", s, 6000.0).kappa
    sustained = sliding_window_view(np.abs(kappa[300:5000]), 100).min(axis=1)  # 100 m of arc
    at = int(np.argmax(sustained)) + 300
    geometric = math.degrees(math.atan(WHEELBASE_M * sustained.max())) * COMMA_STEER_RATIO
    assert geometric > 2.3  # every highway bend has a radius of at most 1000 m
    clip = CommaClip("2016-02-02--10-16-58", 40.0, seed=s, start_s=float(at - 300))
    wheel = _record(clip, tmp_path / "cam.h5", None, 0.0, None)["steering_angle"] / 10.0
    assert np.abs(wheel).max() > 0.8 * geometric, (np.abs(wheel).max(), geometric)
    # 100 m of arc at highway speed is at least 3 s of the 40: a spread well past the noise.
    assert wheel.std() > 0.2 * geometric, (wheel.std(), geometric)
    assert np.sign(np.median(wheel[wheel != 0])) == np.sign(kappa[at])  # turned into the bend


def test_default_desert_laps_cover_bends_with_sharp_turns_and_recoveries():
    """What the training laps hold (driven exactly as recorded, without rendering): several
    bends each, a few percent of frames past the paper's 5 degree upsampling threshold and
    some past 10, and drifts off the lane centre with the way back."""
    plan = plan_sample(DEFAULT_MINUTES, seed=seed(0))
    steer, drifts = [], []
    for clip in (c for c in plan.udacity if c.track == "desert"):
        pairs = list(drive(clip))
        sim, states = pairs[0][0], [st for _sim, st in pairs]
        track = sim.track
        s0, s1 = states[0].s_m, states[-1].s_m
        assert s1 - s0 > 350, clip.name  # a stretch of road, not a few car lengths
        k = np.abs(track.kappa[int(s0) : int(s1)])
        bends = int(np.sum(np.diff((k > 1 / 600).astype(int)) == 1))
        assert bends >= 2, (clip.name, bends)
        curb = np.array([st.curb_distance_m for st in states])
        assert np.abs(curb).max() > 0.3, clip.name  # it leaves the centre line ...
        assert np.abs(curb).max() < sim.limit_m - 0.15, clip.name  # ... and keeps in lane
        assert sim.failures == 0, clip.name
        steer += [st.steering_deg for st in states]
        drifts.append(np.abs(curb).max())
    assert np.median(drifts) > 0.45, drifts  # ... well past a driver's own wander, most laps
    a = np.abs(steer)
    assert 0.01 < np.mean(a > 5.0) < 0.12, np.mean(a > 5.0)
    assert np.mean(a > 10.0) > 0.001, np.mean(a > 10.0)
    assert np.std(steer) > 1.0


@pytest.fixture(scope="module")
def sample_dir(tmp_path_factory):
    import sys

    from cli.app import main

    out = tmp_path_factory.mktemp("s") / "sample"
    argv = sys.argv
    sys.argv = ["atn-data", "--quiet", "sample", "--out", str(out), "--minutes", "0.4"]
    try:
        main()
    except SystemExit as exc:
        assert exc.code in (0, None)
    finally:
        sys.argv = argv
    return out


def test_sample_writes_the_documented_layout(sample_dir):
    ud = sorted(p.name for p in (sample_dir / "udacity").iterdir())
    assert len(ud) == 22 and "suburb-test-1" in ud and "mountain-val-2" in ud
    for clip in (sample_dir / "udacity").iterdir():
        assert (clip / "driving_log.csv").is_file() and (clip / "ground_truth.csv").is_file()
        assert any((clip / "IMG").iterdir()) and any((clip / "LABELS").iterdir())
    cams = sorted(p.name for p in (sample_dir / "comma" / "camera").iterdir())
    logs = sorted(p.name for p in (sample_dir / "comma" / "log").iterdir())
    assert cams == logs and len(cams) == 6
    with h5py.File(sample_dir / "comma" / "camera" / cams[0], "r") as f:
        assert f["X"].shape[1:] == (3, 160, 320)
    plan = json.loads((sample_dir / "sample.json").read_text())
    assert plan["minutes"] == 0.4 and len(plan["udacity"]) == 22
    assert not [p for p in sample_dir.rglob(".*partial*")]


def test_sample_refuses_a_folder_that_holds_one(sample_dir, run_cli):
    res = run_cli("sample", "--out", sample_dir, "--minutes", "0.1")
    assert res.code == 2
    assert "already exists" in res.err and len(res.err.strip().splitlines()) == 1


def test_sample_imports_through_the_importers(sample_dir, tmp_path, run_cli):
    rec = tmp_path / "rec"
    clips = sorted(str(p) for p in (sample_dir / "udacity").iterdir())
    res = run_cli("--quiet", "import", *clips, str(sample_dir / "comma"), "--out", rec)
    assert res.code == 0, res.err
    files = sorted(rec.glob("*.mcap"))
    assert len(files) == 28
    with RecordingReader(rec / "suburb-test-1.mcap") as r:
        assert r.message_count(LABELS) == r.message_count(CAMERA_FRONT) > 0
        kin = next(m.value for m in r.messages([KINEMATICS]))
        assert kin["curb_distance_m"] is not None and kin["heading_deg"] is not None
        steer = next(m.value for m in r.messages([STEERING]))
        assert steer["frame"] == "road_wheel"
    comma = [f for f in files if f.name.startswith("2016-")]
    with RecordingReader(comma[0]) as r:
        assert next(m.value for m in r.messages([STEERING]))["frame"] == "steering_wheel"
        assert r.message_count(CAMERA_FRONT) > 0
