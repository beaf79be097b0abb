"""`atn-data curate` on recordings written the way the importers write them: stretches dropped
and reported, frames passed through to shards, split, balance, determinism, bad inputs, crash
safety."""

from __future__ import annotations

import json
import os

import numpy as np
import polars as pl
import pytest

from atn_data.curate import CurateConfig, curate, read_manifest
from atn_data.curate import shards as shards_mod
from atn_data.curate import split as split_mod
from atn_data.errors import MixedSteeringFramesError, NoUsableInputError
from atn_data.layout import CAMERA_FRONT, KINEMATICS, LABELS, STEERING
from atn_data.offsets import message_locations
from atn_data.reader import RecordingReader
from tests.fixtures.recordings import (
    Phase,
    source_images,
    write_comma,
    write_no_camera,
    write_udacity,
)
from tests.fixtures.seeds import seed

CLIP_A = "2016-01-30--11-24-51"
CLIP_B = "2016-02-02--10-16-58"
CLIP_C = "2016-06-08--11-46-01"
PHASES_A = [
    Phase(8, steer_wave_deg=12),  # 0-8 s kept
    Phase(6, luma=15),  # 8-14 night
    Phase(4),  # 14-18
    Phase(6, speed_mps=2.0),  # 18-24 jam
    Phase(1, steer_deg=None),  # 24-25 NaN steering (rows not written)
    Phase(3),  # 25-28
    Phase(2, speed_mps=2.0),  # 28-30 slow, but shorter than min-segment-s: kept
    Phase(2, luma=15),  # 30-32 dark, but short: kept
    Phase(3),  # 32-35
    Phase(1, gap=True),  # 35-36 nothing recorded
    Phase(5),  # 36-41
]
PHASES_B = [Phase(12, steer_deg=3.0, steer_wave_deg=10)]
PHASES_C = [Phase(4), Phase(1, steer_deg=200.0), Phase(2, speed_mps=None), Phase(3)]
CFG = CurateConfig(min_segment_s=5.0, shard_frames=100)


@pytest.fixture(scope="module")
def recs(tmp_path_factory):
    d = tmp_path_factory.mktemp("recs")
    return {
        "a": write_comma(d / "a.mcap", CLIP_A, PHASES_A),
        "b": write_comma(d / "b.mcap", CLIP_B, PHASES_B),
        "c": write_comma(d / "c.mcap", CLIP_C, PHASES_C),
        "desert": write_udacity(
            d / "desert.mcap", "desert-driver1-lap1", [Phase(8, steer_wave_deg=9)]
        ),
        "suburb": write_udacity(d / "suburb.mcap", "suburb-test-1", [Phase(4, steer_wave_deg=6)]),
        "mountain": write_udacity(d / "mountain.mcap", "mountain-test-1", [Phase(4)], labels=False),
    }


@pytest.fixture(scope="module")
def comma(recs, tmp_path_factory):
    out = tmp_path_factory.mktemp("comma") / "shards"
    result = curate([recs["a"], recs["b"], recs["c"]], out, CFG)
    return out, result


def _drops(report, clip):
    return [
        (d["reason"], d["start_s"], d["end_s"], d["frames"])
        for d in report["dropped"]
        if d["clip"] == clip
    ]


def test_stretches_dropped_and_reported(comma):
    out, result = comma
    report = json.loads((out / "report.json").read_text())
    assert report == json.loads(json.dumps(result.report))
    drops = _drops(report, CLIP_A)
    assert ("night", 8.0, 14.0, 120) in drops
    assert ("jam", 18.0, 24.0, 120) in drops
    # The frame at 24.00 s still has a steering sample 10 ms before it; the next 19 do not.
    assert ("steering_missing", 24.05, 25.0, 19) in drops
    assert ("time_gap", 35.0, 36.0, 0) in drops
    assert len(drops) == 4  # the short slow and dark stretches at 28-32 s are kept
    gap = next(d for d in report["dropped"] if d["reason"] == "time_gap")
    assert gap["duration_s"] == pytest.approx(1.0)
    drops_c = _drops(report, CLIP_C)
    assert ("steering_range", 4.0, 5.0, 20) in drops_c
    assert ("no_kinematics", 5.0, 7.0, 40) in drops_c
    totals = report["totals"]
    assert totals["dropped"]["night"]["frames"] == 120
    assert totals["dropped"]["jam"]["hours"] == pytest.approx(6 / 3600, abs=1e-4)
    m = read_manifest(out)
    assert totals["kept_frames"] == m.height == 800 - 120 - 120 - 19 + 240 + 200 - 60
    a = m.filter(pl.col("clip") == CLIP_A)
    rel = (a["log_time_ns"].to_numpy() - 1_453_926_291_000_000_000) / 1e9
    for lo, hi in ((8.0, 14.0), (18.0, 24.0), (24.05, 25.0)):
        assert not ((rel >= lo - 1e-9) & (rel < hi - 1e-9)).any()
    assert (a["speed_mps"].to_numpy() >= 2.0).all()
    assert "night" in result.summary and "jam" in result.summary
    assert (out / "summary.txt").read_text() == result.summary


def test_segments_break_at_drops_and_gaps(comma):
    m = read_manifest(comma[0])
    a = m.filter(pl.col("clip") == CLIP_A)
    # kept runs: 0-8, 14-18, 24.00 alone, 25-35, 36-41
    runs = a.group_by("segment", maintain_order=True).len()["len"].to_list()
    assert runs == [160, 80, 1, 200, 100]
    for _, seg in m.group_by("segment"):
        dt = np.diff(seg["log_time_ns"].to_numpy())
        assert (dt == 50_000_000).all()
        assert seg["split"].n_unique() == 1 and seg["clip"].n_unique() == 1


def test_shards_pass_frames_through(comma, recs):
    out, result = comma
    m = read_manifest(out)
    by_clip = {CLIP_A: recs["a"], CLIP_B: recs["b"], CLIP_C: recs["c"]}
    source = {c: source_images(p) for c, p in by_clip.items()}
    for shard in sorted(set(m["shard"].to_list())):
        rows = m.filter(pl.col("shard") == shard)
        assert rows.height <= CFG.shard_frames and rows["clip"].n_unique() == 1
        path = out / shard
        with RecordingReader(path) as rec:
            assert rec.provenance().clip_id == rows["clip"][0]
            steering = [(x.log_time_ns, x.value) for x in rec.messages(topics=[STEERING])]
            kin = [x.log_time_ns for x in rec.messages(topics=[KINEMATICS])]
        times = rows["log_time_ns"].to_list()
        assert [t for t, _ in steering] == times == kin
        assert [v["angle_deg"] for _, v in steering] == rows["steering_deg"].to_list()
        assert {v["frame"] for _, v in steering} == {"steering_wheel"}
        locs = message_locations(path, CAMERA_FRONT)
        assert [x.log_time_ns for x in locs] == times
        fd = os.open(path, os.O_RDONLY)
        try:
            for r in rows.iter_rows(named=True):
                data = os.pread(fd, r["frame_length"], r["frame_offset"])
                assert data == source[r["clip"]][r["log_time_ns"]]
        finally:
            os.close(fd)
    sizes = {s["name"]: s["bytes"] for s in result.report["shards"]}
    assert sizes == {p.name: p.stat().st_size for p in out.glob("shard-*.mcap")}


def test_kinematics_and_prev_steering_in_manifest(comma):
    m = read_manifest(comma[0])
    assert m["heading_deg"].null_count() == m.height  # Comma has no heading or curb
    assert m["curb_distance_m"].null_count() == m.height
    assert (m["accel_mps2"] == 0.1).all()
    a = m.filter(pl.col("clip") == CLIP_A)
    assert a["prev_steering_deg"][0] == 0.0  # clip start
    seg = a.filter(pl.col("segment") == a["segment"][0])
    assert seg["prev_steering_deg"][1:].to_list() == seg["steering_deg"][:-1].to_list()
    assert set(m["steering_frame"].unique()) == {"steering_wheel"}


def test_split_by_clip_keeps_clips_whole(comma):
    m = read_manifest(comma[0])
    per_clip = m.group_by("clip").agg(pl.col("split").n_unique())
    assert (per_clip["split"] == 1).all()
    assert set(m["split"].unique()) == {"train", "test"}
    split = comma[1].report["split"]
    assert split["train"]["frames"] + split["test"]["frames"] == m.height


def test_split_by_time_blocks(recs, tmp_path, monkeypatch):
    monkeypatch.setattr(split_mod, "TIME_BLOCK_S", 3.0)
    cfg = CurateConfig(split_by="time", test_fraction=0.25, seed=seed(3), shard_frames=1000)
    curate([recs["a"], recs["b"]], tmp_path / "s", cfg)
    m = read_manifest(tmp_path / "s")
    test = m.filter(pl.col("split") == "test")
    assert 0.15 < test.height / m.height < 0.35
    for clip, t0 in ((CLIP_A, 1_453_926_291_000_000_000), (CLIP_B, 1_453_926_291_000_000_000)):
        c = m.filter(pl.col("clip") == clip)
        block = (c["log_time_ns"].to_numpy() - t0) // 3_000_000_000
        splits = c["split"].to_numpy()
        for b in np.unique(block):  # every block lies wholly in one split
            assert len(set(splits[block == b])) == 1
    for _, seg in m.group_by("segment"):
        assert seg["split"].n_unique() == 1
    # the same seed gives the same split; another seed another one
    curate([recs["a"], recs["b"]], tmp_path / "s2", cfg)
    assert read_manifest(tmp_path / "s2")["split"].to_list() == m["split"].to_list()
    other = CurateConfig(split_by="time", test_fraction=0.25, seed=seed(4), shard_frames=1000)
    curate([recs["a"], recs["b"]], tmp_path / "s3", other)
    assert read_manifest(tmp_path / "s3")["split"].to_list() != m["split"].to_list()


def test_test_clips_glob(recs, tmp_path):
    cfg = CurateConfig(test_clips=("suburb-*", "mountain-*"))
    ins = [recs["desert"], recs["suburb"], recs["mountain"]]
    result = curate(ins, tmp_path / "u", cfg)
    m = read_manifest(tmp_path / "u")
    split = dict(m.group_by("clip").agg(pl.col("split").first()).iter_rows())
    assert split == {
        "desert-driver1-lap1": "train",
        "suburb-test-1": "test",
        "mountain-test-1": "test",
    }
    assert result.report["split"]["method"] == "test-clips"
    assert result.report["steering_frame"] == "road_wheel"
    # labels pass through; the mountain clip has none
    labelled = m.filter(pl.col("label_offset") >= 0)
    assert set(labelled["clip"].unique()) == {"desert-driver1-lap1", "suburb-test-1"}
    src = source_images(recs["desert"], LABELS)
    r = labelled.row(0, named=True)
    with open(tmp_path / "u" / r["shard"], "rb") as f:
        f.seek(r["label_offset"])
        assert f.read(r["label_length"]) == src[r["log_time_ns"]]
    assert m["heading_deg"].null_count() == 0


def test_balance_weights(comma, recs, tmp_path):
    m = read_manifest(comma[0])
    train = m.filter(pl.col("split") == "train")
    s = np.abs(train["steering_deg"].to_numpy())
    want = np.where(s > 10, 10.0, np.where(s > 5, 5.0, 1.0))
    assert np.array_equal(train["weight"].to_numpy(), want)
    assert (m.filter(pl.col("split") == "test")["weight"] == 1.0).all()
    bal = comma[1].report["balance"]
    assert sum(bal["before"]) == train.height
    assert sum(bal["after"]) == pytest.approx(want.sum())
    curate([recs["a"], recs["b"]], tmp_path / "bins", CurateConfig(balance="bins", test_fraction=0))
    w = read_manifest(tmp_path / "bins")["weight"].to_numpy()
    assert w.min() == 1.0 and len(np.unique(w)) > 2  # equal shares: test_balance.py
    curate([recs["b"]], tmp_path / "none", CurateConfig(balance="none"))
    assert (read_manifest(tmp_path / "none")["weight"] == 1.0).all()


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_same_inputs_same_bytes(comma, recs, tmp_path):
    out2 = tmp_path / "again"
    curate([recs["c"], recs["b"], recs["a"]], out2, CFG)  # argument order does not matter
    first, second = _files(comma[0]), _files(out2)
    assert first.keys() == second.keys()
    for name in first:
        if name not in ("report.json", "summary.txt"):  # these quote the arguments as given
            assert first[name] == second[name], name
    out3 = tmp_path / "same-order"
    curate([recs["a"], recs["b"], recs["c"]], out3, CFG)
    third = _files(out3)
    rep1, rep3 = json.loads(first["report.json"]), json.loads(third["report.json"])
    assert rep1 == rep3 and first["summary.txt"] == third["summary.txt"]


def test_mixed_steering_frames_refused(recs, tmp_path, run_cli):
    with pytest.raises(MixedSteeringFramesError, match="road_wheel.*steering_wheel"):
        curate([recs["a"], recs["desert"]], tmp_path / "mixed", CFG)
    assert not (tmp_path / "mixed").exists()
    res = run_cli("-q", "curate", recs["a"], recs["desert"], "--out", tmp_path / "mixed")
    assert res.code == 2
    assert res.err.strip().count("\n") == 0 and "mix steering frames" in res.err
    assert not (tmp_path / "mixed").exists()


def test_bad_inputs_named_and_others_curated(recs, tmp_path, run_cli):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap at all")
    nocam = write_no_camera(tmp_path / "nocam.mcap")
    out = tmp_path / "out"
    res = run_cli("-q", "curate", junk, recs["b"], nocam, "--out", out)
    assert res.code == 2
    errors = [line for line in res.err.splitlines() if line.startswith("error:")]
    assert len(errors) == 2
    assert str(junk) in errors[0] and "not an MCAP" in errors[0]
    assert str(nocam) in errors[1] and "no camera" in errors[1]
    m = read_manifest(out)
    assert set(m["clip"].unique()) == {CLIP_B}
    report = json.loads((out / "report.json").read_text())
    assert [e["path"] for e in report["errors"]] == [str(junk), str(nocam)]
    res = run_cli("-q", "curate", junk, "--out", tmp_path / "none")
    assert res.code == 2 and "no usable recording" in res.err
    assert not (tmp_path / "none").exists()
    with pytest.raises(NoUsableInputError):
        curate([nocam], tmp_path / "none", CFG)


def test_crash_midway_leaves_nothing_finished(recs, tmp_path, monkeypatch):
    out = tmp_path / "shards"
    curate([recs["b"]], out, CFG)
    before = _files(out)
    real = shards_mod._write_frame
    calls = {"n": 0}

    def failing(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 150:
            raise OSError("disk full")
        return real(*args, **kwargs)

    monkeypatch.setattr(shards_mod, "_write_frame", failing)
    with pytest.raises(OSError, match="disk full"):
        curate([recs["a"], recs["b"]], out, CFG, overwrite=True)
    assert _files(out) == before  # the earlier output is untouched
    assert sorted(p.name for p in tmp_path.iterdir()) == ["shards"]  # no partial folder left
    calls["n"] = 0
    with pytest.raises(OSError):
        curate([recs["a"]], tmp_path / "fresh", CFG)
    assert not (tmp_path / "fresh").exists()


def test_refuses_to_replace_a_foreign_folder(recs, tmp_path):
    (tmp_path / "mine.txt").write_text("keep me")
    from atn_data.errors import BadInputError

    with pytest.raises(BadInputError, match="did not write"):
        curate([recs["b"]], tmp_path, CFG)
    assert (tmp_path / "mine.txt").read_text() == "keep me"


def test_cli_options_reach_the_config(recs, tmp_path, run_cli):
    out = tmp_path / "o"
    res = run_cli(
        "-q", "curate", recs["a"], "--out", out, "--min-speed", "1", "--night-threshold", "0",
        "--min-segment-s", "2", "--max-steer-deg", "11", "--balance", "none",
        "--test-fraction", "0", "--shard-frames", "50", "--seed", "5",
    )  # fmt: skip
    assert res.code == 0, res.err
    report = json.loads((out / "report.json").read_text())
    p = report["parameters"]
    assert (p["min_speed_mph"], p["night_threshold"], p["min_segment_s"]) == (1.0, 0.0, 2.0)
    assert (p["max_steer_deg"], p["balance"], p["shard_frames"], p["seed"]) == (11.0, "none", 50, 5)
    reasons = {d["reason"] for d in report["dropped"]}
    assert "night" not in reasons and "jam" not in reasons and "steering_range" in reasons
    assert max(s["frames"] for s in report["shards"]) == 50
    assert "kept" in res.out
    res = run_cli("curate", recs["a"], "--out", out, "--balance", "random")
    assert res.code == 2


def test_file_not_in_time_order_is_read_in_time_order(recs, tmp_path):
    """A valid MCAP whose messages are stored out of log-time order (another tool wrote it)
    curates exactly like the same recording stored in order."""
    from atn_data.layout import RecordingWriter
    from atn_data.reader import RecordingReader as Reader

    src = recs["suburb"]
    with Reader(src) as rec:
        msgs = [(m.topic, m.log_time_ns, m.value) for m in rec.messages(decode=False)]
        meta = rec.metadata()
    half = len(msgs) // 2
    shuffled = tmp_path / "shuffled.mcap"
    with RecordingWriter(shuffled, chunk_size=64 * 1024) as w:
        for name, data in meta.items():
            w.add_metadata(name, data)
        for topic, t, data in msgs[half:] + msgs[:half]:
            w.write_raw(topic, t, data)
    from atn_data.curate.scan import scan_recording

    assert scan_recording(src).file_order and not scan_recording(shuffled).file_order
    curate([src], tmp_path / "a", CFG)
    curate([shuffled], tmp_path / "b", CFG)
    cols = ["log_time_ns", "steering_deg", "segment", "split", "speed_mps", "label_length"]
    assert (
        read_manifest(tmp_path / "a")
        .select(cols)
        .equals(read_manifest(tmp_path / "b").select(cols))
    )


def _zstd_copy(src, dst):
    """The same recording as another MCAP tool might write it: zstd-compressed chunks."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    with open(src, "rb") as f, open(dst, "wb") as g:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="atn-data", library="another tool")
        for sc in summary.schemas.values():
            w.register_schema(sc.name, sc.encoding, sc.data)
        for ch in summary.channels.values():
            w.register_channel(ch.topic, ch.message_encoding, ch.schema_id)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        for _s, ch, msg in reader.iter_messages():
            w.add_message(ch.id, msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    return dst


def test_compressed_input_is_streamed_to_the_same_shards(recs, tmp_path):
    """Compressed chunks give no payload offsets: the shard pass streams the recording."""
    (tmp_path / "z").mkdir()
    zipped = _zstd_copy(recs["desert"], tmp_path / "z" / recs["desert"].name)
    with pytest.raises(shards_mod.NotARecordingError, match="compressed"):
        message_locations(zipped, CAMERA_FRONT)
    curate([recs["desert"]], tmp_path / "fast", CFG)
    curate([zipped], tmp_path / "slow", CFG)
    fast, slow = _files(tmp_path / "fast"), _files(tmp_path / "slow")
    for name in fast:
        if name not in ("report.json", "summary.txt"):
            assert fast[name] == slow[name], name


def test_output_inside_an_input_folder_is_not_read_back(recs, tmp_path):
    import shutil

    folder = tmp_path / "rec"
    folder.mkdir()
    shutil.copy(recs["b"], folder / "b.mcap")
    for _ in range(2):  # the second run finds the first run's shards under rec/ and skips them
        result = curate([folder], folder / "shards", CFG)
        assert not result.errors and [i["clip"] for i in result.report["inputs"]] == [CLIP_B]


def test_jam_reported_whole_whatever_its_frames_fail(tmp_path):
    """Stop-and-go with large wheel angles at walking pace is one jam, not a mosaic."""
    rec = write_comma(
        tmp_path / "j.mcap",
        "2016-03-29--10-50-20",
        [
            Phase(6),
            Phase(3, speed_mps=2.0),
            Phase(1, speed_mps=1.0, steer_deg=200.0),  # beyond --max-steer-deg, inside the jam
            Phase(0.5, speed_mps=6.0),  # a moment above 10 mph: not the end of the jam
            Phase(3, speed_mps=2.0, steer_deg=None),
            Phase(6),
        ],
    )
    result = curate([rec], tmp_path / "out", CFG)
    assert _drops(result.report, "2016-03-29--10-50-20") == [("jam", 6.0, 13.5, 150)]
