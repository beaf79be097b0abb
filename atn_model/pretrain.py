"""Segmentation pretraining: SegNet and the ATN's backbone learn the simulator's classes from a
set of varied scenery (`atn_sim.segmentation_set`) before `train --init-from` fine-tunes them on
the driving data, as the paper pretrains its SegNet on public benchmark sets ("Implementation
Detail").

What is trained, and how the backbone learns from segmentation labels:

- **SegNet** exactly as inside the ATN: `ATN.encode` runs it on the model's own crop and resize
  (`atn_model.preprocess`) at `seg_scale`, and the loss is the one `atn_model.train.losses`
  puts on it: unweighted per-pixel cross-entropy against the labels cropped and resized (nearest)
  to the logits' size, averaged per frame.
- **The backbone** as an encoder with a light per-region head. `ATN.encode` stacks the image,
  SegNet's class probabilities and the (median-subtracted) DIS flow from the sample's previous
  frame, exactly as the ATN does, and runs the backbone; its pooled feature map (for the base
  backbone 64 x 1 x 18: one feature vector per column strip of the image) goes through a 1x1
  convolution that predicts, for each cell, the class mix of `region_rows` bands of that strip
  (far, middle, near): a soft target, the label image's one-hot classes averaged over the
  region. Loss: soft cross-entropy. To tell the road's layout from the scenery each column
  strip must see where road, lane markings, kerbs, buildings and trees are: the features a
  steering head reads. Half the batches (`seg_dropout`) see SegNet's channels replaced by equal
  probabilities (the ATN's own knock-out), so the backbone learns the scene from the image and
  the flow too, not only to pool SegNet's map. The head is dropped afterwards.

The run folder holds `config.json` (this tool's run format, `kind: pretrain`) and
`model.safetensors` with only the ATN's `segnet.*` and `backbone.*` tensors, named and shaped
as the ATN built from the same `ModelConfig` names them (the backbone's first convolution has
the image + classes + flow input channels), so `train --init-from RUN` loads them by name and
leaves the LSTM and the head as initialised. `metrics.json` holds the epochs and the per-class
IoU and mIoU of SegNet on the held-out roads (per kind of road) and, when asked, on curated
shards (`atn_model.evaluate.segmentation_scores`, the figures `evaluate` reports).
"""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset

import schemas
from atn_data import __version__
from atn_data.errors import BadInputError, OutputExistsError
from atn_data.flow import DisFlow
from atn_data.progress import NO_PROGRESS, Progress, tracked
from atn_data.safe_write import output_error
from atn_model import checkpoint as ckpt
from atn_model import preprocess, reproducibility
from atn_model.atn import ATN
from atn_model.backbones import count_params
from atn_model.config import ModelConfig, PretrainConfig, to_dict
from atn_model.devices import resolve_device
from atn_sim import segmentation_set as segset

SET_NAME = "segmentation-set.zip"
# Sample seeds whose test drives (and closed-loop roads) a set is checked against.
CHECKED_SAMPLE_SEEDS = tuple(range(10))
KINDS = ("desert", "suburb", "mountain", "highway")


class RegionHead(nn.Module):
    """1x1 convolution from each cell of the backbone's pooled map (C, h, w) to the class mix
    of `rows` horizontal bands of that cell's region: logits (N, K, h * rows, w)."""

    def __init__(self, channels: int, rows: int, classes: int = schemas.NUM_CLASSES) -> None:
        super().__init__()
        self.rows, self.classes = rows, classes
        self.conv = nn.Conv2d(channels, classes * rows, 1)

    def forward(self, fmap: Tensor) -> Tensor:
        n, _c, h, w = fmap.shape
        x = self.conv(fmap).view(n, self.classes, self.rows, h, w)
        return x.permute(0, 1, 3, 2, 4).reshape(n, self.classes, h * self.rows, w)


def backbone_map_shape(model: ATN) -> tuple[int, int, int]:
    """(C, h, w) of the backbone's pooled map that `encode`'s features flatten."""
    cfg = model.cfg
    with torch.no_grad():
        was = model.backbone.training
        model.backbone.eval()
        x = torch.zeros(1, model.in_channels, cfg.input_height, cfg.input_width)
        x = preprocess.rescale(x, cfg.backbone_input_scale)
        fmap = model.backbone.pool(model.backbone.net(x))
        model.backbone.train(was)
    return int(fmap.shape[1]), int(fmap.shape[2]), int(fmap.shape[3])


def region_targets(labels: Tensor, cfg: ModelConfig, grid: tuple[int, int]) -> Tensor:
    """uint8 (N, H, W) class ids to (N, K, rows, cols) class fractions per region of the
    model's crop (labels resized to the network input first, nearest)."""
    ids = preprocess.labels(labels, cfg, (cfg.input_height, cfg.input_width))
    onehot = F.one_hot(ids, schemas.NUM_CLASSES).permute(0, 3, 1, 2).float()
    return F.adaptive_avg_pool2d(onehot, grid)


def seg_loss(logits: Tensor, labels: Tensor, cfg: ModelConfig) -> Tensor:
    """`atn_model.train.losses`' segmentation term on frames that all carry labels."""
    target = preprocess.labels(labels, cfg, logits.shape[-2:])
    return F.cross_entropy(logits, target, reduction="none").mean(dim=(1, 2)).mean()


def soft_cross_entropy(logits: Tensor, target: Tensor) -> Tensor:
    return -(target * F.log_softmax(logits, dim=1)).sum(dim=1).mean()


# -- the set ----------------------------------------------------------------------------------


def open_set(
    path: Path, pcfg: PretrainConfig, progress: Progress = NO_PROGRESS, log: Callable = print
) -> segset.SegmentationSet:
    """The set at `path`, rendered there first when it does not exist; refused when it holds a
    road of the sample's test drives."""
    path = Path(path)
    if not path.exists():
        plan = segset.plan_segmentation_set(pcfg.frames, pcfg.heldout_per_kind, pcfg.set_seed)
        segset.check_disjoint(plan, CHECKED_SAMPLE_SEEDS)
        path.parent.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        progress.start("rendering", len(plan))
        try:
            segset.write_segmentation_set(path, plan, pcfg.workers, progress.advance)
        except OSError as exc:
            raise output_error(path, exc) from exc
        mb, secs = path.stat().st_size / 1e6, time.perf_counter() - t0
        log(f"rendered {len(plan)} samples into {path} ({mb:.1f} MB, {secs:.0f} s)")
    return read_set(path)


def read_set(path: Path, splits: tuple[str, ...] = ("train", "heldout")) -> segset.SegmentationSet:
    """The segmentation set file at `path`, read sample by sample; refused when it is not one,
    holds a road of the sample's test drives, or has no samples in one of `splits`."""
    path = Path(path)
    if path.is_dir():
        raise BadInputError(path, "is a folder, not a segmentation set file")
    try:
        ds = segset.SegmentationSet(path)
    except ValueError as exc:
        raise BadInputError(path, str(exc)) from exc
    shared = ds.roads() & segset.roads_of_test_drives(CHECKED_SAMPLE_SEEDS)
    if shared:
        kind, seed = sorted(shared)[0]
        raise BadInputError(
            path, f"holds a road the sample's test drives use ({kind} seed {seed}); refusing it"
        )
    for split in splits:
        if not ds.indices(split):
            raise BadInputError(path, f"has no {split} samples")
    return ds


def scale_value(frames: np.ndarray, factor: float) -> np.ndarray:
    """`atn_data.augment.brightness` in closed form: HSV's V is the largest of R, G, B, so
    scaling V by `factor` (clipped at full scale) with hue and saturation kept scales each
    pixel's RGB by min(factor, 255 / V). The same pixels, several times faster."""
    rgb = frames.astype(np.float32)
    v = rgb.max(axis=-1, keepdims=True)
    gain = np.minimum(factor, 255.0 / np.maximum(v, 1.0))
    return np.clip(np.rint(rgb * gain), 0, 255).astype(np.uint8)


def load_batch(
    ds: segset.SegmentationSet,
    indices: list[int],
    rng: np.random.Generator | None,
    pcfg: PretrainConfig,
    flow: DisFlow | None,
) -> dict[str, Tensor]:
    """Frames, labels and (DIS) flow of `indices`; flipped and brightened when `rng` is given."""
    frames, labels, flows = [], [], []
    for i in indices:
        prev, frame, lab = ds.arrays(i)
        if rng is not None:
            if rng.random() < 0.5:
                prev, frame, lab = prev[:, ::-1], frame[:, ::-1], lab[:, ::-1]
            prev, frame = scale_value(
                np.stack([prev, frame]), float(rng.uniform(*pcfg.brightness_range))
            )
        prev, frame = np.ascontiguousarray(prev), np.ascontiguousarray(frame)
        frames.append(frame)
        labels.append(np.ascontiguousarray(lab))
        if flow is not None:
            flows.append(flow(prev, frame))
    out = {
        "frames": torch.from_numpy(np.stack(frames)),
        "labels": torch.from_numpy(np.stack(labels)),
    }
    if flow is not None:
        out["flow"] = torch.from_numpy(np.stack(flows))
    return out


class BatchSource(Dataset):
    """One epoch's batches for a DataLoader: item k is batch k, loaded and augmented with its
    own seeded generator, so the batches are the same whatever the number of loader workers."""

    def __init__(
        self,
        ds: segset.SegmentationSet,
        batches: list[list[int]],
        pcfg: PretrainConfig,
        flow: DisFlow | None,
        epoch: int,
    ) -> None:
        self.ds, self.batches, self.pcfg, self.flow, self.epoch = ds, batches, pcfg, flow, epoch

    def __len__(self) -> int:
        return len(self.batches)

    def rng(self, k: int, stream: int = 0) -> np.random.Generator:
        return np.random.default_rng([self.pcfg.seed, self.epoch, k, stream])

    def __getitem__(self, k: int) -> dict[str, Tensor]:
        rng = self.rng(k) if self.pcfg.augment else None
        return load_batch(self.ds, self.batches[k], rng, self.pcfg, self.flow)


# -- training ---------------------------------------------------------------------------------


@dataclass
class PretrainResult:
    run: Path
    history: list[dict[str, Any]]
    heldout: dict[str, Any]
    shards: dict[str, Any]
    timing: dict[str, float]
    init_tensors: int


def _check_out(run: Path, overwrite: bool) -> None:
    if run.exists() and not run.is_dir():
        raise BadInputError(run, "is a file, not a run folder")
    held = [n for n in (ckpt.CONFIG, ckpt.MODEL) if (run / n).exists()]
    if held and not overwrite:
        raise OutputExistsError(
            run, "already holds a run: pass --overwrite to replace it, or pick another --out"
        )


def _step(
    model: ATN,
    head: RegionHead | None,
    batch: dict[str, Tensor],
    grid: tuple[int, int],
    map_shape: tuple[int, int, int],
    pcfg: PretrainConfig,
    knock_seg: bool,
) -> dict[str, Tensor]:
    model.knockout = frozenset({"segmentation"}) if knock_seg else frozenset()
    try:
        enc = model.encode(batch["frames"], batch.get("flow"))
    finally:
        model.knockout = frozenset()
    seg = seg_loss(enc["seg_logits"], batch["labels"], model.cfg)
    out = {"seg": seg, "region": seg.new_zeros(()), "logits": enc["seg_logits"]}
    if head is not None:
        fmap = enc["features"].view(-1, *map_shape)
        region_logits = head(fmap)
        target = region_targets(batch["labels"], model.cfg, grid)
        out["region"] = soft_cross_entropy(region_logits, target)
        out["region_hit"] = (region_logits.argmax(1) == target.argmax(1)).float().mean()
    out["loss"] = out["seg"] + pcfg.region_weight * out["region"]
    return out


@contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """torch's intra-op threads set to `threads` (0: left as they are) for the block, and put
    back however it ends: the caller's process goes on with its own setting."""
    before = torch.get_num_threads()
    if threads:
        torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def pretrain(
    run: Path,
    mcfg: ModelConfig,
    pcfg: PretrainConfig,
    set_path: Path | None = None,
    eval_shards: Path | None = None,
    overwrite: bool = False,
    progress: Progress = NO_PROGRESS,
    log: Callable[[str], None] = lambda s: None,
) -> PretrainResult:
    """Pretrain SegNet (and the backbone) of the ATN `mcfg` describes into the run folder."""
    if mcfg.model != "atn" or not mcfg.seg:
        raise ValueError("pretraining needs the ATN with segmentation")
    if mcfg.flow == "learned":
        raise ValueError("pretraining takes DIS flow or none (--no-flow), not the learned flow")
    run = Path(run)
    _check_out(run, overwrite)
    wall0, cpu0 = time.perf_counter(), _cpu_s()
    load0 = os.getloadavg()
    set_path = Path(set_path) if set_path else run / SET_NAME
    if set_path.exists():  # a bad set given is refused before the run folder is made
        ds = open_set(set_path, pcfg, progress, log)
    run.mkdir(parents=True, exist_ok=True)
    if not set_path.exists():
        ds = open_set(set_path, pcfg, progress, log)
    render_cpu = _cpu_s() - cpu0

    torch.manual_seed(pcfg.seed)
    with torch_threads(pcfg.threads):
        device = resolve_device(pcfg.device)
        model = ATN(mcfg)
        map_shape = backbone_map_shape(model)
        grid = (map_shape[1] * pcfg.region_rows, map_shape[2])
        head = RegionHead(map_shape[0], pcfg.region_rows) if pcfg.backbone else None
        model.to(device)
        if head is not None:
            head.to(device)
        params = list(model.segnet.parameters())
        if head is not None:
            params += list(model.backbone.parameters()) + list(head.parameters())
        opt = torch.optim.Adam(params, lr=pcfg.lr, betas=pcfg.betas)
        flow = DisFlow() if mcfg.uses_dis_flow else None
        train_idx = ds.indices("train")
        log(
            f"{mcfg.describe()}: SegNet {count_params(model.segnet).total:,} and backbone "
            f"{count_params(model.backbone).total:,} parameters"
            + ("" if head is not None else " (backbone not trained: --no-backbone)")
            + f"; {len(train_idx)} training and {len(ds.indices('heldout'))} held-out samples; "
            f"region grid {grid[0]}x{grid[1]}; flow: {'dis' if flow else 'none'}; device {device}"
        )
        history: list[dict[str, Any]] = []
        model.train()
        for epoch in range(pcfg.epochs):
            t0 = time.perf_counter()
            rng = np.random.default_rng([pcfg.seed, epoch])
            order = rng.permutation(len(train_idx))
            batches = [
                [train_idx[j] for j in order[a : a + pcfg.batch_size]]
                for a in range(0, len(order), pcfg.batch_size)
            ]
            sums = np.zeros(3)
            source = BatchSource(ds, batches, pcfg, flow, epoch)
            loader = DataLoader(source, batch_size=None, num_workers=pcfg.loader_workers)
            epoch_name = f"epoch {epoch + 1}/{pcfg.epochs}"
            for k, batch in enumerate(tracked(loader, progress, epoch_name, len(batches))):
                batch = {key: v.to(device) for key, v in batch.items()}
                knock = head is not None and source.rng(k, 1).random() < pcfg.seg_dropout
                parts = _step(model, head, batch, grid, map_shape, pcfg, knock)
                opt.zero_grad(set_to_none=True)
                parts["loss"].backward()
                opt.step()
                sums += [float(parts[key].detach()) for key in ("loss", "seg", "region")]
            n = max(len(batches), 1)
            held = _heldout_losses(model, head, ds, grid, map_shape, pcfg, flow, device)
            record = {
                "epoch": epoch,
                "train_loss": sums[0] / n,
                "train_seg_loss": sums[1] / n,
                "train_region_loss": sums[2] / n,
                **held,
                "seconds": time.perf_counter() - t0,
            }
            history.append(record)
            log(_epoch_line(record))

        model.eval()
        heldout = heldout_scores(model, ds, flow, device)
        shards_scores: dict[str, Any] = {}
        if eval_shards is not None:
            from atn_model.evaluate import segmentation_scores

            shards_scores = segmentation_scores(model, mcfg, Path(eval_shards), 120)
        tensors = {
            k: v
            for k, v in model.state_dict().items()
            if k.startswith("segnet.") or (head is not None and k.startswith("backbone."))
        }
        sha = ckpt.save_tensors(run / ckpt.MODEL, tensors, metadata={"kind": "pretrain"})
        wall, cpu = time.perf_counter() - wall0, _cpu_s() - cpu0
        timing = {
            "wall_s": round(wall, 1),
            "cpu_s": round(cpu, 1),
            "render_cpu_s": round(render_cpu, 1),
            "load_average_start": [round(v, 2) for v in load0],
            "load_average_end": [round(v, 2) for v in os.getloadavg()],
        }
        config = {
            "format": ckpt.RUN_FORMAT,
            "kind": "pretrain",
            "tool_version": __version__,
            "model": to_dict(mcfg),
            "pretrain": to_dict(pcfg),
            "set": {
                "path": str(ds.path.resolve()),
                "sha256": file_sha256(ds.path),
                "samples": len(ds),
                "train": len(train_idx),
                "heldout": len(ds.indices("heldout")),
                "seed": ds.index.get("seed"),
            },
            "tensors": {
                "segnet": sum(k.startswith("segnet.") for k in tensors),
                "backbone": sum(k.startswith("backbone.") for k in tensors),
            },
            "eval_shards": str(Path(eval_shards).resolve()) if eval_shards else None,
            "timing": timing,
            "weights": {ckpt.MODEL: sha},
            "reproducibility": reproducibility.machine(),
        }
        ckpt.write_json(
            run / ckpt.METRICS, {"epochs": history, "heldout": heldout, "shards": shards_scores}
        )
        ckpt.write_json(run / ckpt.CONFIG, config)
        return PretrainResult(run, history, heldout, shards_scores, timing, len(tensors))


@torch.no_grad()
def _heldout_losses(model, head, ds, grid, map_shape, pcfg, flow, device) -> dict[str, float]:
    """Mean losses (and the region head's dominant-class hit rate) on the held-out samples."""
    model.eval()
    idx = ds.indices("heldout")
    sums, n = np.zeros(3), 0
    for a in range(0, len(idx), 64):
        part = idx[a : a + 64]
        batch = {k: v.to(device) for k, v in load_batch(ds, part, None, pcfg, flow).items()}
        out = _step(model, head, batch, grid, map_shape, pcfg, False)
        hit = float(out.get("region_hit", torch.zeros(())))
        sums += np.array([float(out["seg"]), float(out["region"]), hit]) * len(part)
        n += len(part)
    model.train()
    out = {"heldout_seg_loss": sums[0] / n}
    if head is not None:
        out["heldout_region_loss"] = sums[1] / n
        out["heldout_region_hit"] = sums[2] / n
    return out


@torch.no_grad()
def heldout_scores(
    model: ATN, ds: segset.SegmentationSet, flow: DisFlow | None, device: torch.device
) -> dict[str, Any]:
    """SegNet's pixel accuracy, IoU per class and mIoU over the classes present on the held-out
    samples, per kind of road and all together, at the logits' resolution of the model's crop
    (as `atn_model.evaluate.segmentation_scores` scores shards)."""
    classes = [c.name for c in schemas.seg_classes()]
    k = len(classes)
    confs: dict[str, np.ndarray] = {}
    pcfg = PretrainConfig()
    for kind in KINDS:
        idx = ds.indices("heldout", kind)
        if not idx:
            continue
        conf = np.zeros((k, k), np.int64)
        for a in range(0, len(idx), 64):
            batch = load_batch(ds, idx[a : a + 64], None, pcfg, None)
            frames = batch["frames"].to(device)
            zero = frames.new_zeros((*frames.shape[:3], 2), dtype=torch.float32)
            logits = model.encode(frames, zero if model.cfg.uses_dis_flow else None)["seg_logits"]
            target = preprocess.labels(batch["labels"], model.cfg, logits.shape[-2:])
            pred = logits.argmax(1).cpu()
            conf += np.bincount(
                target.flatten().numpy() * k + pred.flatten().numpy(), minlength=k * k
            ).reshape(k, k)
        confs[kind] = conf
    out = {
        kind: confusion_summary(c, classes, len(ds.indices("heldout", kind)))
        for kind, c in confs.items()
    }
    if confs:
        total = sum(confs.values())
        out["all"] = confusion_summary(total, classes, len(ds.indices("heldout")))
    return out


def confusion_summary(conf: np.ndarray, classes: list[str], frames: int) -> dict[str, Any]:
    """Pixel accuracy, IoU of every class present in the labels, their mean."""
    inter = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - inter
    present = conf.sum(1) > 0
    iou = {c: float(inter[i] / union[i]) for i, c in enumerate(classes) if present[i]}
    return {
        "frames": frames,
        "pixel_accuracy": float(inter.sum() / max(conf.sum(), 1)),
        "miou": float(np.mean(list(iou.values()))) if iou else float("nan"),
        "iou": iou,
    }


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def file_sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _epoch_line(r: dict[str, Any]) -> str:
    region = (
        f", region {r['train_region_loss']:.3f}; held-out region {r['heldout_region_loss']:.3f} "
        f"(hit {r['heldout_region_hit']:.2f})"
        if "heldout_region_loss" in r
        else ""
    )
    return (
        f"epoch {r['epoch'] + 1}: train seg {r['train_seg_loss']:.3f}{region}; held-out seg "
        f"{r['heldout_seg_loss']:.3f}  {r['seconds']:.0f}s"
    )
