"""`train --seg-mix SET`: a segmentation set's frames mixed into every step reach SegNet through
the loss (weight 0: the run is the one without), drawn the same for the same seed, recorded in
config.json; sets that are none, frozen SegNets and models without SegNet are refused in one
line; `ablate --seg-mix` passes it to the rows with SegNet and reuses a row only if it mixed
the same."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace

import numpy as np
import pytest
import torch

from atn_data.errors import BadInputError
from atn_model import checkpoint as ckpt
from atn_model import seg_mix
from atn_model.config import ModelConfig, TrainConfig
from atn_model.devices import Dist
from atn_model.train import train
from atn_sim import segmentation_set as segset

TINY = dict(epochs=1, batch_size=8, samples_per_epoch=16, rrd_frames=0, device="cpu")


@pytest.fixture(scope="module")
def set_file(tmp_path_factory):
    """A set as `atn-data pretrain` renders it: 8 training and 1 held-out sample per road kind."""
    path = tmp_path_factory.mktemp("segmix") / "pre" / "segmentation-set.zip"
    path.parent.mkdir()
    plan = segset.plan_segmentation_set(8, 1, 0, frames_per_clip=4)
    return segset.write_segmentation_set(path, plan, workers=1)


@pytest.fixture(scope="module")
def runs(train_data, set_file, tmp_path_factory):
    """Tiny runs from the same seed: without the mix, with it (twice), with weight 0."""
    root = tmp_path_factory.mktemp("segmix-runs")
    out = {}
    for name, extra in (
        ("plain", {}),
        ("mix", {"seg_mix": str(set_file.parent)}),
        ("mix-again", {"seg_mix": str(set_file)}),
        ("mix-0", {"seg_mix": str(set_file), "seg_mix_weight": 0.0}),
    ):
        train(train_data["sim"], root / name, ModelConfig(), TrainConfig(**TINY, **extra))
        out[name] = root / name
    return out


def test_the_mixed_frames_reach_segnet_through_the_loss(runs):
    plain, mix, zero = (ckpt.run_weights(runs[k]) for k in ("plain", "mix", "mix-0"))
    seg = [k for k in plain if k.startswith("segnet.") and plain[k].is_floating_point()]
    assert any(not torch.equal(plain[k], mix[k]) for k in seg)
    assert all(torch.equal(plain[k], zero[k]) for k in plain)  # weight 0: nothing drawn
    epochs = json.loads((runs["mix"] / "metrics.json").read_text())["epochs"]
    assert epochs[0]["train_seg_mix_loss"] > 0
    plain_epochs = json.loads((runs["plain"] / "metrics.json").read_text())["epochs"]
    assert "train_seg_mix_loss" not in plain_epochs[0]


def test_the_same_seed_gives_the_same_bytes(runs):
    """A folder and the set file in it are the same set; the weights come out byte for byte."""
    a = (runs["mix"] / ckpt.MODEL).read_bytes()
    assert a == (runs["mix-again"] / ckpt.MODEL).read_bytes()
    assert a != (runs["plain"] / ckpt.MODEL).read_bytes()


def test_the_set_is_recorded(runs, set_file):
    config = json.loads((runs["mix"] / "config.json").read_text())
    assert config["train"]["seg_mix"] == str(set_file.resolve())
    assert config["train"]["seg_mix_weight"] == 0.5
    rec = config["seg_mix"]
    assert rec["set"] == str(set_file.resolve()) and rec["train_samples"] == 8
    assert rec["weight"] == 0.5 and rec["batch"] == TrainConfig().seg_mix_batch
    import hashlib

    assert rec["sha256"] == hashlib.sha256(set_file.read_bytes()).hexdigest()
    assert "seg_mix" not in json.loads((runs["plain"] / "config.json").read_text())


def test_the_loss_adds_weight_times_the_mixed_frames_cross_entropy(set_file):
    from atn_model.atn import ATN
    from atn_model.pretrain import load_batch, seg_loss
    from atn_model.train import losses

    mcfg = ModelConfig(flow="none", lstm=False)
    model = ATN(mcfg).eval()
    ds = segset.SegmentationSet(set_file)
    mixed = load_batch(ds, ds.indices("train")[:3], None, seg_mix.AUGMENT, None)
    frames = torch.from_numpy(np.stack([ds.arrays(i)[1] for i in range(2)]))[:, None]
    batch = {
        "frames": frames,
        "steering": torch.zeros(2, 1),
        "kinematics": torch.zeros(2, 1, 4),
        "kinematics_mask": torch.ones(2, 1, 4),
        "prev_steering": torch.zeros(2, 1),
        "mix_frames": mixed["frames"],
        "mix_labels": mixed["labels"],
    }
    with torch.no_grad():
        out = model(batch)
        want = seg_loss(out["mix_seg_logits"], mixed["labels"], mcfg)
        for w in (0.0, 0.5, 2.0):
            parts = losses(out, batch, mcfg, TrainConfig(seg_mix_weight=w))
            torch.testing.assert_close(parts["seg_mix"], want)
            torch.testing.assert_close(parts["loss"], parts["steer"] + w * want)


def test_draws_cover_the_set_and_differ_between_ranks():
    tcfg = TrainConfig(seg_mix_batch=3, seed=4)
    one = seg_mix.epoch_draws(10, 6, 0, tcfg, Dist())
    assert one == seg_mix.epoch_draws(10, 6, 0, tcfg, Dist())
    assert one != seg_mix.epoch_draws(10, 6, 1, tcfg, Dist())  # a new order each epoch
    flat = [i for b in one for i in b]
    assert sorted(flat[:10]) == list(range(10)) and len(set(flat[10:])) == 8  # lap after lap
    ranks = [seg_mix.epoch_draws(10, 3, 0, tcfg, Dist(rank=r, world=2)) for r in (0, 1)]
    interleaved = [i for k in range(3) for r in (0, 1) for i in ranks[r][k]]
    assert interleaved == flat  # rank r takes global batch 2k + r


def _one_line(res, name: str) -> None:
    assert res.code == 2, res.err
    lines = res.err.strip().splitlines()
    assert len(lines) == 1 and name in lines[0], res.err


def test_refusals_are_one_line(run_cli, train_data, set_file, tmp_path):
    base = ["train", train_data["sim"], "--epochs", "1", "--samples-per-epoch", "8"]
    not_a_set = tmp_path / "not-a-set.zip"
    with zipfile.ZipFile(not_a_set, "w") as zf:
        zf.writestr("hello.txt", "no index here")
    res = run_cli(*base, "--seg-mix", not_a_set, "--out", tmp_path / "a")
    _one_line(res, "not-a-set.zip")
    assert "not a segmentation set" in res.err and not (tmp_path / "a").exists()
    text = tmp_path / "notes.txt"
    text.write_text("frames\n")
    _one_line(run_cli(*base, "--seg-mix", text, "--out", tmp_path / "b"), "notes.txt")
    _one_line(run_cli(*base, "--seg-mix", tmp_path, "--out", tmp_path / "c"), str(tmp_path))
    res = run_cli(*base, "--seg-mix", set_file, "--freeze-segnet", "--out", tmp_path / "d")
    _one_line(res, "segmentation-set.zip")
    assert "--freeze-segnet" in res.err
    for model in (["--model", "nvidia"], ["--no-seg"]):
        res = run_cli(*base, *model, "--seg-mix", set_file, "--out", tmp_path / "e")
        _one_line(res, "segmentation-set.zip")
        assert "needs an ATN with SegNet" in res.err
    assert not any((tmp_path / n).exists() for n in "bcde")


def test_a_changed_set_is_refused_on_resume(train_data, set_file, tmp_path):
    other = tmp_path / "other.zip"
    plan = segset.plan_segmentation_set(8, 1, 1, frames_per_clip=4)
    segset.write_segmentation_set(other, plan, workers=1)
    copy = tmp_path / "set.zip"
    copy.write_bytes(set_file.read_bytes())
    tcfg = TrainConfig(**TINY, seg_mix=str(copy))
    train(train_data["sim"], tmp_path / "run", ModelConfig(), tcfg)
    copy.write_bytes(other.read_bytes())
    with pytest.raises(BadInputError, match="differs from the set"):
        train(train_data["sim"], tmp_path / "run", ModelConfig(), replace(tcfg, epochs=2), True)


def test_ablate_reuses_a_row_only_with_the_same_mix(runs, set_file, train_data, tmp_path):
    from atn_data.shard_set import ShardSet
    from atn_model.ablate import _check_reusable

    shards = ShardSet.of(train_data["sim"])
    same = TrainConfig(**TINY, seg_mix=str(set_file.parent))
    _check_reusable(runs["mix"], shards, ModelConfig(), same)
    _check_reusable(runs["plain"], shards, ModelConfig(), replace(same, seg_mix_weight=0.0))
    for run, asked, words in (
        (runs["mix"], replace(same, seg_mix=None), "asked no --seg-mix"),
        (runs["mix"], replace(same, seg_mix_weight=1.0), "weight 1"),
        (runs["plain"], same, "trained with no --seg-mix"),
    ):
        with pytest.raises(BadInputError, match=words):
            _check_reusable(run, shards, ModelConfig(), asked)


@pytest.mark.slow
def test_ablate_mixes_into_the_rows_with_segnet(run_cli, train_data, set_file, tmp_path):
    out = tmp_path / "abl"
    args = ["-q", "ablate", "--sim", train_data["sim"], "--rows", "no-seg,no-lstm"]
    args += ["--epochs", "1", "--batch-size", "8", "--samples-per-epoch", "16"]
    args += ["--closed-loop-km", "0.02", "--out", out]
    res = run_cli(*args, "--seg-mix", set_file.parent)
    assert res.code == 0, res.err
    lstm = json.loads((out / "runs" / "sim" / "no-lstm" / "config.json").read_text())
    assert lstm["seg_mix"]["set"] == str(set_file.resolve())
    no_seg = json.loads((out / "runs" / "sim" / "no-seg" / "config.json").read_text())
    assert "seg_mix" not in no_seg and no_seg["train"]["seg_mix"] is None
    table = json.loads((out / "table.json").read_text())
    assert table["settings"]["seg_mix"] == str(set_file.resolve())
    assert table["settings"]["seg_mix_weight"] == 0.5
    assert "--seg-mix" in (out / "table.md").read_text()
    res = run_cli(*args, "--seg-mix", set_file, "--seg-mix-weight", "1")
    _one_line(res, "no-lstm")
    assert "pick another --out" in res.err
    res = run_cli(*args, "--seg-mix", set_file, "--init-from", out / "runs" / "sim" / "no-lstm",
                  "--freeze-segnet")  # fmt: skip
    _one_line(res, "segmentation-set.zip")
