"""Segmentation frames mixed into ATN training (`train --seg-mix SET`): fine-tuning SegNet on the
shards' labels alone (one desert track) erases the classes that track lacks, buildings first;
each step also draws a small batch of a pretraining set's training frames (`atn-data pretrain`'s,
`atn_sim.segmentation_set`) and adds their cross-entropy, so SegNet keeps its classes while it
learns the shards' scenery.

The frames are read as `atn_model.pretrain` reads them (`read_set`, `load_batch`: decoded from
the zip one batch at a time, flipped and brightened when training augments) and go through
SegNet alone (`ATN.forward`'s `mix_seg_logits`); the set's held-out roads are never drawn. The
draw is fixed by the seed: per epoch the training frames in a seeded order, pass after pass,
rank r taking global batch k * world + r at step k, so a resumed run draws what it would have.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from atn_data.errors import BadInputError
from atn_model import pretrain
from atn_model.config import ModelConfig, PretrainConfig, TrainConfig
from atn_model.devices import Dist
from atn_sim.segmentation_set import SegmentationSet

# Random streams of the draw: the frames' order per pass, each batch's augmentation.
ORDER_STREAM, AUGMENT_STREAM = 11, 12
# Flip and brightness as pretraining augments (its brightness range).
AUGMENT = PretrainConfig()


def set_file(path: str | Path) -> Path:
    """The set file `path` names: the file itself, or a pretrain run folder's set."""
    path = Path(path)
    if path.is_dir():
        inner = path / pretrain.SET_NAME
        if not inner.is_file():
            raise BadInputError(
                path, f"holds no {pretrain.SET_NAME}: give a segmentation set or a pretrain run"
            )
        return inner
    if not path.exists():
        raise BadInputError(path, "does not exist (--seg-mix takes a segmentation set)")
    return path


def check(mcfg: ModelConfig, tcfg: TrainConfig) -> Path | None:
    """The set file `tcfg.seg_mix` names (None when off), refused with a model that has no
    SegNet or with SegNet frozen."""
    if not tcfg.seg_mix:
        return None
    path = set_file(tcfg.seg_mix)
    if not (mcfg.model == "atn" and mcfg.seg):
        raise BadInputError(path, f"--seg-mix needs an ATN with SegNet, not {mcfg.describe()}")
    if tcfg.freeze_segnet:
        raise BadInputError(
            path, "--seg-mix with --freeze-segnet: a frozen SegNet learns nothing from it"
        )
    return path


@dataclass
class SegMix:
    """An open set and what training draws from it: its training samples."""

    ds: SegmentationSet
    train_idx: list[int]
    sha256: str

    def record(self, tcfg: TrainConfig) -> dict[str, Any]:
        """config.json's `seg_mix`: which set (and its bytes), how much of it, how weighted."""
        return {
            "set": str(self.ds.path.resolve()),
            "sha256": self.sha256,
            "train_samples": len(self.train_idx),
            "weight": tcfg.seg_mix_weight,
            "batch": tcfg.seg_mix_batch,
        }


def open_mix(path: Path) -> SegMix:
    """The set at `path`, refused as pretraining refuses one (not a set, a test drive's road,
    no training samples)."""
    ds = pretrain.read_set(path, ("train",))
    return SegMix(ds, ds.indices("train"), pretrain.file_sha256(ds.path))


def epoch_draws(n: int, steps: int, epoch: int, tcfg: TrainConfig, d: Dist) -> list[list[int]]:
    """This rank's positions among the `n` training samples for each of `steps` steps."""
    orders: dict[int, np.ndarray] = {}
    out = []
    b = tcfg.seg_mix_batch
    for k in range(steps):
        g = k * d.world + d.rank
        batch = []
        for p in range(g * b, (g + 1) * b):
            lap = p // n
            if lap not in orders:
                rng = np.random.default_rng([tcfg.seed, epoch, lap, ORDER_STREAM])
                orders[lap] = rng.permutation(n)
            batch.append(int(orders[lap][p % n]))
        out.append(batch)
    return out


class MixBatches(Dataset):
    """Step k's batch of mixed frames, loaded and augmented with its own seeded generator (the
    same whatever the number of loader workers)."""

    def __init__(
        self, mix: SegMix, draws: list[list[int]], epoch: int, tcfg: TrainConfig, d: Dist
    ) -> None:
        self.ds, self.draws = mix.ds, [[mix.train_idx[i] for i in b] for b in draws]
        self.epoch, self.seed, self.augment, self.d = epoch, tcfg.seed, tcfg.augment, d

    def __len__(self) -> int:
        return len(self.draws)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        g = k * self.d.world + self.d.rank
        rng = (
            np.random.default_rng([self.seed, self.epoch, g, AUGMENT_STREAM])
            if self.augment
            else None
        )
        batch = pretrain.load_batch(self.ds, self.draws[k], rng, AUGMENT, None)
        return {"mix_frames": batch["frames"], "mix_labels": batch["labels"]}


def epoch_loader(mix: SegMix, steps: int, epoch: int, tcfg: TrainConfig, d: Dist) -> DataLoader:
    """The mixed frames of this rank's `steps` steps of one epoch, in step order."""
    draws = epoch_draws(len(mix.train_idx), steps, epoch, tcfg, d)
    source = MixBatches(mix, draws, epoch, tcfg, d)
    return DataLoader(source, batch_size=None, num_workers=tcfg.workers)
