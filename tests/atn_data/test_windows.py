"""WindowDataset over curated shards: the documented sample dict, windows inside segments,
frames identical to the source, labels and flow, DataLoader workers, and the augmentations."""

from __future__ import annotations

import pickle
import subprocess
import sys

import cv2
import numpy as np
import polars as pl
import pytest

from atn_data.augment import TrainAugment, brightness, crop, hflip
from atn_data.curate import CurateConfig, curate
from atn_data.windows import CAMERAS, FRAME_KEYS, KINEMATICS_INPUTS, SIDE_SIGN, WindowDataset
from tests.fixtures.recordings import (
    H,
    Phase,
    W,
    label_png,
    source_images,
    write_comma,
    write_udacity,
)
from tests.fixtures.seeds import seed

DESERT = "desert-driver1-lap1"


@pytest.fixture(scope="module")
def udacity(tmp_path_factory):
    d = tmp_path_factory.mktemp("wu")
    recs = [
        write_udacity(
            d / "desert.mcap", DESERT, [Phase(4, steer_wave_deg=9), Phase(0.5, gap=True), Phase(2)]
        ),
        write_udacity(d / "suburb.mcap", "suburb-test-1", [Phase(2, steer_wave_deg=6)]),
        write_udacity(d / "mountain.mcap", "mountain-test-1", [Phase(2)], labels=False),
    ]
    out = d / "shards"
    curate(recs, out, CurateConfig(test_clips=("suburb-*", "mountain-*"), shard_frames=40))
    return out, recs


@pytest.fixture(scope="module")
def comma(tmp_path_factory):
    d = tmp_path_factory.mktemp("wc")
    rec = write_comma(d / "c.mcap", "2016-01-30--11-24-51", [Phase(3, steer_wave_deg=12)])
    out = d / "shards"
    curate([rec], out, CurateConfig(test_fraction=0))
    return out


def test_sample_contract(udacity):
    ds = WindowDataset(udacity[0], "train", window=3, flow=True, labels=True)
    s = ds[0]
    want = {
        "frames": (np.uint8, (3, H, W, 3)),
        "kinematics": (np.float32, (3, 4)),
        "kinematics_mask": (np.float32, (3, 4)),
        "prev_steering": (np.float32, (3,)),
        "steering": (np.float32, (3,)),
        "flow": (np.float32, (3, H, W, 2)),
        "labels": (np.uint8, (3, H, W)),
        "labels_mask": (np.float32, (3,)),
        "speed_mps": (np.float32, (3,)),
        "log_time_ns": (np.int64, (3,)),
    }
    assert set(s) == set(want)
    for key, (dtype, shape) in want.items():
        assert s[key].dtype == dtype and s[key].shape == shape, key
    assert ds.steering_frame == "road_wheel"
    assert len(ds.weights) == len(ds.clips) == len(ds)
    assert set(ds.clips) == {DESERT}
    plain = WindowDataset(udacity[0], "train")
    assert "flow" not in plain[0] and "labels" not in plain[0]


def test_windows_stay_inside_segments(udacity):
    ds = WindowDataset(udacity[0], "train", window=3)
    # desert: 60 frames, a gap, 30 frames: windows end at every frame but the first two of each
    assert len(ds) == (60 - 2) + (30 - 2)
    period = None
    for i in range(len(ds)):
        t = ds[i]["log_time_ns"]
        dt = np.diff(t)
        period = period or int(dt[0])
        assert (np.abs(dt - period) <= 1).all()  # consecutive source frames, never across the gap
    rows = ds.frame_rows()
    assert rows.height == len(ds) and rows["window"].to_list() == list(range(len(ds)))
    assert rows["log_time_ns"].to_list() == [int(ds[i]["log_time_ns"][-1]) for i in range(len(ds))]
    test = WindowDataset(udacity[0], "test", window=3)
    assert set(test.clips) == {"suburb-test-1", "mountain-test-1"}
    assert (test.weights == 1.0).all()
    everything = WindowDataset(udacity[0], None, window=1)
    assert len(everything) == 90 + 30 + 30


def test_frames_and_scalars_match_the_source(udacity):
    out, recs = udacity
    src = source_images(recs[0])
    ds = WindowDataset(out, "train", window=3, labels=True)
    for i in (0, 17, len(ds) - 1):
        s = ds[i]
        for j, t in enumerate(s["log_time_ns"].tolist()):
            bgr = cv2.imdecode(np.frombuffer(src[t], np.uint8), cv2.IMREAD_COLOR)
            assert np.array_equal(s["frames"][j], cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        assert np.array_equal(s["prev_steering"][1:], s["steering"][:-1])
        assert (s["kinematics_mask"] == 1).all()
        assert np.allclose(s["kinematics"][:, 1], 25.0)  # speed
        assert np.allclose(s["kinematics"][:, 3], -0.3)  # curb offset
        assert (s["labels_mask"] == 1).all()
    first = ds[0]
    assert first["prev_steering"][0] == 0.0  # the clip's first frame has none before it
    k = 2  # the third frame of the clip ends window 0
    lab = cv2.imdecode(np.frombuffer(label_png(k), np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(first["labels"][2], lab)


def test_missing_signals_are_masked(comma, udacity):
    ds = WindowDataset(comma, "train", window=3)
    s = ds[5]
    heading, curb = (
        KINEMATICS_INPUTS.index("heading_deg"),
        KINEMATICS_INPUTS.index("curb_distance_m"),
    )
    assert (s["kinematics_mask"][:, [heading, curb]] == 0).all()
    assert (s["kinematics"][:, [heading, curb]] == 0).all()
    assert (s["kinematics_mask"][:, [0, 1]] == 1).all()
    assert ds.steering_frame == "steering_wheel"
    mountain = WindowDataset(udacity[0], "test", window=2, labels=True)
    i = mountain.clips.index("mountain-test-1")
    s = mountain[i]
    assert (s["labels_mask"] == 0).all() and not s["labels"].any()


def test_flow_between_consecutive_frames(udacity):
    ds = WindowDataset(udacity[0], "train", window=3, flow=True)
    first = ds[0]["flow"]
    assert not first[0].any()  # no frame before the clip's first
    # The synthetic scene slides 2 px left per frame.
    dx = np.median(first[1][20:-20, 20:-20, 0])
    assert dx == pytest.approx(-2.0, abs=0.3)
    later = ds[5]["flow"]
    assert np.median(later[0][20:-20, 20:-20, 0]) == pytest.approx(-2.0, abs=0.3)


def test_weights_and_epoch_indices(udacity):
    ds = WindowDataset(udacity[0], "train", window=3)
    m = pl.read_parquet(udacity[0] / "manifest.parquet").filter(pl.col("split") == "train")
    assert np.array_equal(ds.weights, ds.frame_rows()["weight"].to_numpy())
    assert set(np.unique(ds.weights)) <= {1.0, 5.0, 10.0} and ds.weights.max() > 1
    assert m.height == 90
    idx = ds.epoch_indices(0)
    assert len(idx) == ds.weights.sum()
    counts = np.bincount(idx, minlength=len(ds))
    assert np.array_equal(counts, ds.weights.astype(int))
    assert np.array_equal(idx, ds.epoch_indices(0)) and not np.array_equal(idx, ds.epoch_indices(1))


def test_pickle_and_dataloader_workers(udacity):
    torch = pytest.importorskip("torch")
    ds = WindowDataset(udacity[0], "train", window=3, flow=True)
    direct = [ds[i] for i in range(6)]  # opens files in this process before the fork
    clone = pickle.loads(pickle.dumps(ds))
    assert np.array_equal(clone[3]["frames"], direct[3]["frames"])
    loader = torch.utils.data.DataLoader(ds, batch_size=3, num_workers=2, shuffle=False)
    batches = [b for _, b in zip(range(2), loader, strict=False)]
    got = torch.cat([b["frames"] for b in batches]).numpy()
    assert np.array_equal(got, np.stack([d["frames"] for d in direct]))
    flow = torch.cat([b["flow"] for b in batches]).numpy()
    assert np.array_equal(flow, np.stack([d["flow"] for d in direct]))


def test_reader_does_not_import_torch():
    code = (
        "import sys, atn_data.windows, atn_data.augment, atn_data.flow; "
        "sys.exit(1 if 'torch' in sys.modules else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


# -- augmentations ----------------------------------------------------------------------------


def _sample(udacity):
    ds = WindowDataset(udacity[0], "train", window=3, flow=True, labels=True)
    return ds[10]


def test_hflip_mirrors_and_negates(udacity):
    s = _sample(udacity)
    f = hflip(s)
    assert np.array_equal(f["frames"], s["frames"][:, :, ::-1])
    assert np.array_equal(f["labels"], s["labels"][:, :, ::-1])
    assert np.array_equal(f["steering"], -s["steering"])
    assert np.array_equal(f["prev_steering"], -s["prev_steering"])
    k = s["kinematics"]
    assert np.array_equal(f["kinematics"][:, [0, 1]], k[:, [0, 1]])  # accel, speed unchanged
    assert np.array_equal(f["kinematics"][:, [2, 3]], -k[:, [2, 3]])  # heading, curb negated
    assert np.array_equal(f["flow"][..., 0], -s["flow"][:, :, ::-1, 0])
    assert np.array_equal(f["flow"][..., 1], s["flow"][:, :, ::-1, 1])
    back = hflip(f)
    for key in ("frames", "steering", "kinematics", "flow", "labels"):
        assert np.array_equal(back[key], s[key])


def test_brightness_scales_value_channel(udacity):
    s = _sample(udacity)
    hsv = cv2.cvtColor(s["frames"][0], cv2.COLOR_RGB2HSV)
    dark = brightness(s, 0.5)
    hsv_dark = cv2.cvtColor(dark["frames"][0], cv2.COLOR_RGB2HSV)
    assert hsv_dark[..., 2].mean() == pytest.approx(0.5 * hsv[..., 2].mean(), rel=0.03)
    assert np.array_equal(dark["steering"], s["steering"])
    same = brightness(s, 1.0)
    assert np.abs(same["frames"].astype(int) - s["frames"]).max() <= 1  # HSV round trip
    for j, rgb in enumerate(s["frames"]):  # the frames of a window at once, each as alone
        one = brightness({"frames": rgb[None]}, 0.5)["frames"][0]
        assert np.array_equal(dark["frames"][j], one)
        hsv = cv2.cvtColor(rgb.astype(np.float32) * (1.0 / 255.0), cv2.COLOR_RGB2HSV)
        hsv[..., 2] = np.minimum(hsv[..., 2] * 0.5, 1.0)
        back = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        assert np.array_equal(one, np.clip(np.rint(back * 255.0), 0, 255).astype(np.uint8))


def test_crop_removes_sky_and_hood(udacity):
    s = _sample(udacity)
    c = crop(s, top=60, bottom=25)
    assert c["frames"].shape == (3, H - 85, W, 3) and c["labels"].shape == (3, H - 85, W)
    assert np.array_equal(c["frames"], s["frames"][:, 60 : H - 25])
    r = crop(s, 60, 25, size=(66, 200))
    assert r["frames"].shape == (3, 66, 200, 3) and r["flow"].shape == (3, 66, 200, 2)
    assert r["labels"].dtype == np.uint8 and set(np.unique(r["labels"])) <= set(
        np.unique(s["labels"])
    )


def test_augment_hook_is_deterministic_per_epoch(udacity):
    aug = TrainAugment(flip_p=0.5, brightness_range=(0.5, 1.5))
    ds = WindowDataset(udacity[0], "train", window=3, augment=aug, seed=seed(1))
    a, b = ds[4], ds[4]
    assert np.array_equal(a["frames"], b["frames"])
    draws = set()
    for epoch in range(8):
        ds.set_epoch(epoch)
        draws.add(float(ds[4]["steering"][-1]) > 0)
    plain = WindowDataset(udacity[0], "train", window=3)[4]
    assert np.abs(plain["steering"]).max() > 0 and draws == {True, False}  # flipped some epochs


def test_batch_equals_stacked_windows(udacity):
    ds = WindowDataset(udacity[0], "train", window=3, flow=True, labels=True)
    idx = [0, 40, 7]
    batch = ds.batch(idx)
    singles = [ds[i] for i in idx]
    assert set(batch) == set(singles[0])
    for key in batch:
        assert np.array_equal(batch[key], np.stack([s[key] for s in singles])), key
    again = ds[np.asarray(idx)]
    assert np.array_equal(again["frames"], batch["frames"])
    aug = WindowDataset(udacity[0], "train", window=3, augment=TrainAugment(crop_rows=(60, 25)))
    assert aug.batch(idx)["frames"].shape == (3, 3, H - 85, W, 3)


# -- runs of consecutive windows --------------------------------------------------------------


def test_run_batch_reads_each_shared_frame_once(udacity):
    ds = WindowDataset(udacity[0], "train", window=3, flow=True, labels=True)
    cont = ds.continues()
    assert not cont[57] and cont[:57].all() and cont[58:].all()  # the gap after 60 frames
    layout = [(0, 5), (50, 8), (60, 1)]
    batch = ds.run_batch(layout)
    idx = [first + j for first, count in layout for j in range(count)]
    assert batch["frames"].shape[0] == (5 + 2) + (8 + 2) + (1 + 2)
    assert batch["labels_mask"].shape == (20,) and batch["window_frames"].shape == (14, 3)
    stacked = ds.batch(idx)
    assert set(batch) == set(stacked) | {"window_frames"}
    for key, value in stacked.items():
        got = batch[key][batch["window_frames"]] if key in FRAME_KEYS else batch[key]
        assert np.array_equal(got, value), key
    with pytest.raises(ValueError, match="not one run"):
        ds.run_batch([(55, 5)])  # crosses the gap
    with pytest.raises(IndexError):
        ds.run_rows(len(ds) - 2, 3)


def test_a_run_takes_one_camera_and_one_augmentation(udacity):
    aug = TrainAugment(flip_p=0.5, brightness_range=(0.5, 1.5))
    kw = {"window": 3, "seed": seed(1), "side_cameras_deg": 2.0}
    ds = WindowDataset(udacity[0], "train", augment=aug, **kw)
    plain = WindowDataset(udacity[0], "train", **kw)
    front = WindowDataset(udacity[0], "train", window=3).run(10, 6)
    seen = set()
    for epoch in range(6):
        ds.set_epoch(epoch)
        plain.set_epoch(epoch)
        for first in (0, 10, 60):  # a run of one window is that window
            one, single = ds.run(first, 1), ds[first]
            assert all(np.array_equal(one[k], single[k]) for k in single)
        run = ds.run(10, 6)
        assert run["frames"].shape == (8, H, W, 3)
        assert np.array_equal(run["frames"], ds.run(10, 6)["frames"])  # deterministic
        camera = CAMERAS[plain.run_camera(10, 6)]
        shift = plain.run(10, 6)["steering"] - front["steering"]
        assert np.allclose(shift, SIDE_SIGN.get(camera, 0.0) * 2.0)  # one camera, every frame
        sign = np.sign(run["steering"] * plain.run(10, 6)["steering"])
        assert len(set(sign[sign != 0].tolist())) == 1  # flipped all together or not at all
        seen.add((camera, int(sign[sign != 0][0])))
    assert len({c for c, _ in seen}) > 1 and len({f for _, f in seen}) == 2


@pytest.mark.parametrize(("fmt", "size"), [("png", (H, W)), ("jpeg", (2 * H, 2 * W))])
def test_png_and_other_sizes_decode_through_opencv(tmp_path, fmt, size):
    rec = write_udacity(
        tmp_path / "r.mcap", "desert-odd", [Phase(1)], labels=False, fmt=fmt, size=size
    )
    curate([rec], tmp_path / "s", CurateConfig(test_fraction=0))
    ds = WindowDataset(tmp_path / "s", "train", window=2)
    src = source_images(rec)
    s = ds[3]
    for j, t in enumerate(s["log_time_ns"].tolist()):
        img = cv2.imdecode(np.frombuffer(src[t], np.uint8), cv2.IMREAD_COLOR_RGB)
        if img.shape[:2] != (H, W):
            img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
        assert np.array_equal(s["frames"][j], img)
