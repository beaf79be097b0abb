"""Training: the paper's recipe (Adam, lr 1e-3, betas (0.9, 0.999), learning rate halved when
the validation loss plateaus; MSE on steering plus cross-entropy on segmentation where labels
exist) on windows of curated shards, sampled by the manifest's repeat weights, with the paper's
load-time augmentations. A plain loop (nanoGPT-style): set up, then one epoch after another,
each ending in a resume point (`checkpoint.TrainState`); seeded, CPU by default, CUDA when
present, DistributedDataParallel under torchrun.
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import torch.distributed as dist
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.data import BatchSampler, DataLoader

from atn_data import __version__, runs
from atn_data.augment import TrainAugment
from atn_data.errors import BadInputError, EmptyRecordingError
from atn_data.progress import NO_PROGRESS, Progress, tracked
from atn_data.run_folder import RunFolder, RunRecord
from atn_data.sampling import holdout
from atn_data.shard_set import ShardSet
from atn_data.vehicles import CURVATURE, curvature_of_deg
from atn_data.windows import WindowDataset
from atn_model import checkpoint as ckpt
from atn_model import preprocess, reproducibility
from atn_model.atn import rows_at
from atn_model.backbones import count_params
from atn_model.config import (
    DEFAULT_SIDE_CAMERAS_DEG,
    ModelConfig,
    TrainConfig,
    from_dict,
    model_config_of_run,
    to_dict,
)
from atn_model.devices import Dist, all_sum, init_distributed, resolve_device
from atn_model.models import build_model
from atn_model.normalisation import Normalisation, fit_normalisation, normalisation_of_run
from atn_model.rerun_log import TrainLog

if TYPE_CHECKING:
    from atn_model.seg_mix import SegMix

# -- data -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SideCameras:
    """What training does with side cameras, and why (recorded in config.json)."""

    deg: float
    offset_m: float | None
    cameras: tuple[str, ...]
    note: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "deg": self.deg,
            "offset_m": self.offset_m,
            "cameras": list(self.cameras),
            "note": self.note,
        }


def side_cameras(shards: str | Path | ShardSet, tcfg: TrainConfig) -> SideCameras:
    """Resolve `--side-cameras` from what the shards carry: the default correction when their
    train split has side-camera frames (road-wheel degrees; for steering-wheel angles, times
    the recordings' steer ratio), 0 otherwise; a correction asked of shards without side
    cameras is ignored with a note."""
    shards = ShardSet.of(shards)
    cameras = shards.cameras("train")
    asked = tcfg.side_cameras_deg
    ignored = " (--side-cameras ignored)" if asked else ""
    if asked == 0:
        return SideCameras(0.0, None, cameras, "off (--side-cameras 0)")
    if not cameras:
        kinds = "+".join(shards.source_kinds("train")) or "no"
        note = f"off: the shards ({kinds} recordings) carry no side cameras"
        return SideCameras(0.0, None, (), note + ignored)
    deg, how = _side_correction(shards, asked)
    if deg is None:
        return SideCameras(0.0, None, (), f"off: {how}")
    offset = tcfg.side_offset_m if tcfg.side_offset_m is not None else shards.side_offset_m()
    curb = (
        f"curb distance shifted by {offset:g} m"
        if offset is not None
        else "curb distance masked on side views (mount unknown)"
    )
    return SideCameras(
        deg, offset, cameras, f"{'+'.join(cameras)} at +/-{deg:g} deg ({how}); {curb}"
    )


def _side_correction(shards: ShardSet, asked: float | None) -> tuple[float | None, str]:
    """The side cameras' steering correction in the shards' own angles, and whence it came
    (None: no default for these angles, with the reason)."""
    if asked is not None:
        return float(asked), "--side-cameras"
    if shards.steering_frame("train") == "road_wheel":
        return DEFAULT_SIDE_CAMERAS_DEG, "default"
    if shards.steering_frame("train") == CURVATURE:
        wheelbases = {v.wheelbase_m for v in shards.vehicles("train").values()}
        if len(wheelbases) != 1:
            return None, "curvature of cars of several wheelbases: --side-cameras gives it in 1/m"
        (wheelbase,) = wheelbases
        kappa = curvature_of_deg(DEFAULT_SIDE_CAMERAS_DEG, wheelbase)
        return kappa, f"default {DEFAULT_SIDE_CAMERAS_DEG:g} road-wheel deg on {wheelbase:g} m"
    ratio = shards.steer_ratio()
    if ratio is None:
        return None, (
            "steering-wheel angles and no steer ratio in the recordings to scale the default "
            "by: --side-cameras gives the correction in steering-wheel degrees"
        )
    deg = DEFAULT_SIDE_CAMERAS_DEG * ratio
    return deg, f"default {DEFAULT_SIDE_CAMERAS_DEG:g} road-wheel deg x steer ratio {ratio:g}"


def open_split(
    shards: str | Path | ShardSet,
    split: str,
    mcfg: ModelConfig,
    tcfg: TrainConfig,
    augment: bool,
    sides: SideCameras | None = None,
) -> WindowDataset:
    """The window reader with what this model needs: flow, labels, window length; the side
    cameras only for the windows trained on (validation and evaluation see the front one)."""
    needs_flow = mcfg.uses_dis_flow or (mcfg.flow == "learned" and tcfg.flow_weight > 0)
    return ShardSet.of(shards).windows(
        split,
        window=mcfg.data_window,
        flow=needs_flow,
        labels=mcfg.seg,
        augment=TrainAugment() if augment else None,
        seed=tcfg.seed,
        side_cameras_deg=sides.deg if sides else 0.0,
        side_offset_m=sides.offset_m if sides else None,
    )


def epoch_indices(
    ds: WindowDataset, allowed: np.ndarray, epoch: int, tcfg: TrainConfig, d: Dist
) -> list[int]:
    """This rank's windows for one epoch: the paper's upsampling by repeat weight, shuffled,
    limited to `samples_per_epoch`, split evenly over ranks."""
    keep = np.zeros(len(ds), bool)
    keep[allowed] = True
    idx = ds.epoch_indices(epoch)
    idx = idx[keep[idx]]
    if tcfg.samples_per_epoch:
        idx = idx[: tcfg.samples_per_epoch]
    per_rank = len(idx) // d.world
    return idx[d.rank * per_rank : (d.rank + 1) * per_rank].tolist()


def shares_frames(mcfg: ModelConfig, tcfg: TrainConfig) -> bool:
    """Whether batches are runs of consecutive windows (`WindowDataset.run_batch`), the frames
    they share read and encoded once: `run_length` > 1 and windows of more than one frame."""
    return tcfg.run_length > 1 and mcfg.data_window > 1


def epoch_batches(
    ds: WindowDataset, allowed: np.ndarray, epoch: int, tcfg: TrainConfig, d: Dist
) -> list[list[runs.Run]]:
    """This rank's batches for one epoch, as runs of consecutive windows: every window the
    paper's upsampling draws (`epoch_indices`, inside `allowed`) as often as drawn, cut into
    runs of at most `run_length` (`runs.cover`), the runs shuffled, `samples_per_epoch`
    windows of them fitted into batches of `batch_size` (`runs.fit`; a short last batch
    dropped), dealt to the ranks in turn, the same number each."""
    keep = np.zeros(len(ds), bool)
    keep[allowed] = True
    idx = ds.epoch_indices(epoch)
    counts = np.bincount(idx[keep[idx]], minlength=len(ds))
    rng = np.random.default_rng([tcfg.seed, epoch, 4])
    cut = runs.cover(counts, ds.continues(), tcfg.run_length, rng)
    cut = [cut[k] for k in rng.permutation(len(cut)).tolist()]
    batches = runs.fit(cut, tcfg.batch_size, rng, tcfg.samples_per_epoch)
    if len(batches) > 1 and sum(c for _, c in batches[-1]) < tcfg.batch_size:
        batches.pop()
    per_rank = len(batches) // d.world
    return batches[d.rank : per_rank * d.world : d.world]


def _flow_note(mcfg: ModelConfig) -> str:
    """What the log line says of the flow input ('' when the model takes none)."""
    if mcfg.model != "atn" or mcfg.flow == "none":
        return ""
    kind = "median-subtracted" if mcfg.flow_stabilise else "raw (--flow-raw)"
    return f"flow: {mcfg.flow}, {kind}; "


def to_device(batch: dict[str, Tensor], device: torch.device) -> dict[str, Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def drop_kinematics(batch: dict[str, Tensor], p: float, gen: torch.Generator) -> None:
    """Hide each kinematics value (and the previous steering) with probability p, so the model
    copes with sources that lack them (Comma has no heading or curb distance)."""
    if p <= 0:
        return
    mask = batch["kinematics_mask"]
    keep = (torch.rand(mask.shape, generator=gen) >= p).to(mask.device, mask.dtype)
    batch["kinematics_mask"] = mask * keep
    prev = batch["prev_steering"]
    keep_prev = (torch.rand(prev.shape, generator=gen) >= p).to(prev.device, prev.dtype)
    batch["prev_steering_mask"] = keep_prev


# -- losses -----------------------------------------------------------------------------------


def seg_frame_losses(logits: Tensor, labels: Tensor, mcfg: ModelConfig) -> Tensor:
    """Per-frame mean cross-entropy of SegNet's logits (N, K, h, w) against uint8 (N, H, W)
    class ids, cropped and resized (nearest) as the model's input is."""
    target = preprocess.labels(labels, mcfg, logits.shape[-2:])
    return F.cross_entropy(logits, target, reduction="none").mean(dim=(1, 2))


def losses(
    out: dict[str, Tensor], batch: dict[str, Tensor], mcfg: ModelConfig, tcfg: TrainConfig
) -> dict[str, Tensor]:
    """Steering MSE (in units of `steer_norm_deg`, every frame of the window), segmentation
    cross-entropy on frames with labels, the learned flow's end-point error against DIS, and
    the cross-entropy on a segmentation set's frames mixed in (`seg_mix`)."""
    w = out["steering"].shape[1]
    human = batch["steering"][:, -w:]
    steer = (((out["steering"] - human) / tcfg.steer_norm_deg) ** 2).mean()
    zero = steer.new_zeros(())
    seg, flow, mix = zero, zero, zero
    # Auxiliary outputs are per window frame (B * w), or per encoded frame of a run batch, each
    # counted once for every window frame it is (`window_encoded`): the same loss either way.
    shared = "window_encoded" in out
    if "seg_logits" in out and "labels" in batch:
        logits = out["seg_logits"]
        if shared:
            labels, frame_mask = batch["labels"][out["encoded"]], batch["labels_mask"]
        else:
            labels = batch["labels"][:, -w:].flatten(0, 1)
        per_frame = seg_frame_losses(logits, labels, mcfg)
        if shared:
            per_frame = rows_at(per_frame, out["window_encoded"]).flatten()
            mask = frame_mask[out["encoded"]][out["window_encoded"]].flatten()
        else:
            mask = batch["labels_mask"][:, -w:].flatten()
        seg = (per_frame * mask).sum() / mask.sum().clamp(min=1.0)
    if "flow" in out and "flow" in batch and tcfg.flow_weight > 0:
        if shared:
            target = preprocess.flow(batch["flow"][out["encoded"]], mcfg)
            per_frame = (out["flow"] - target).norm(dim=1).mean(dim=(1, 2))
            flow = rows_at(per_frame, out["window_encoded"]).mean()
        else:
            target = preprocess.flow(batch["flow"][:, -w:].flatten(0, 1), mcfg)
            flow = (out["flow"] - target).norm(dim=1).mean()
    if "mix_seg_logits" in out and "mix_labels" in batch:
        mix = seg_frame_losses(out["mix_seg_logits"], batch["mix_labels"], mcfg).mean()
    total = steer + tcfg.seg_weight * seg + tcfg.flow_weight * flow + tcfg.seg_mix_weight * mix
    return {"loss": total, "steer": steer, "seg": seg, "flow": flow, "seg_mix": mix}


# -- the loop ---------------------------------------------------------------------------------


@dataclass
class TrainResult:
    run: Path
    history: list[dict[str, Any]]
    params: int
    main: bool = True


def batch_loader(
    ds: WindowDataset, indices: list[int], batch_size: int, workers: int, drop_last: bool = False
) -> DataLoader:
    """Whole batches from the window reader (`ds[list]` decodes straight into the batch)."""
    sampler = BatchSampler(indices, batch_size, drop_last=drop_last and len(indices) > batch_size)
    return DataLoader(ds, batch_size=None, sampler=sampler, num_workers=workers)


class RunBatches:
    """The window reader keyed by batches of runs (`WindowDataset.run_batch`), for a DataLoader
    with `batch_size=None` whose sampler yields those batches."""

    def __init__(self, ds: WindowDataset) -> None:
        self.ds = ds

    def __len__(self) -> int:
        return len(self.ds)

    def __getitem__(self, batch: list[runs.Run]) -> dict[str, np.ndarray]:
        return self.ds.run_batch(batch)


def run_loader(ds: WindowDataset, batches: list[list[runs.Run]], workers: int) -> DataLoader:
    """Run batches from the window reader, in the order given."""
    return DataLoader(RunBatches(ds), batch_size=None, sampler=batches, num_workers=workers)


def epoch_loader(
    ds: WindowDataset,
    allowed: np.ndarray,
    epoch: int,
    mcfg: ModelConfig,
    tcfg: TrainConfig,
    d: Dist,
) -> tuple[DataLoader, int]:
    """This rank's training batches of one epoch as training reads them (runs of windows when
    `shares_frames`, else single windows), and how many windows they hold."""
    if shares_frames(mcfg, tcfg):
        layout = epoch_batches(ds, allowed, epoch, tcfg, d)
        return run_loader(ds, layout, tcfg.workers), sum(c for b in layout for _, c in b)
    indices = epoch_indices(ds, allowed, epoch, tcfg, d)
    loader = batch_loader(ds, indices, tcfg.batch_size, tcfg.workers, drop_last=True)
    return loader, len(indices)


def train_step(
    model: nn.Module,
    opt: torch.optim.Optimizer,
    batch: dict[str, Tensor],
    mcfg: ModelConfig,
    tcfg: TrainConfig,
    gen: torch.Generator,
    device: torch.device,
) -> dict[str, Tensor]:
    """One optimiser step on a loaded batch: kinematics dropout, forward (the previous steering
    the model's own within the window unless teacher forcing), losses, backward, Adam."""
    batch = to_device(batch, device)
    drop_kinematics(batch, tcfg.kinematics_dropout, gen)
    out = model(batch, rollout=tcfg.prev_steering == "model")
    parts = losses(out, batch, mcfg, tcfg)
    opt.zero_grad(set_to_none=True)
    parts["loss"].backward()
    opt.step()
    return parts


def _val_loader(
    ds: WindowDataset, indices: list[int], mcfg: ModelConfig, tcfg: TrainConfig
) -> DataLoader:
    """Held-out windows in order; consecutive ones as runs when training shares frames (the
    sums `_validate` makes do not depend on how windows are batched)."""
    if shares_frames(mcfg, tcfg):
        cut = runs.in_order(np.asarray(indices, np.int64), ds.continues(), tcfg.run_length)
        return run_loader(ds, runs.pack(cut, tcfg.batch_size), tcfg.workers)
    return DataLoader(ds, batch_size=tcfg.batch_size, sampler=indices, num_workers=tcfg.workers)


def _validate(
    model: nn.Module,
    ds: WindowDataset,
    indices: list[int],
    mcfg: ModelConfig,
    tcfg: TrainConfig,
    device: torch.device,
    d: Dist,
) -> dict[str, float]:
    """Losses and RMSE on held-out windows; previous steering is the model's own (rollout)."""
    model.eval()
    sums = [0.0, 0.0, 0.0, 0.0]  # loss * n, steer * n, squared error deg, n
    with torch.no_grad():
        for batch in _val_loader(ds, indices, mcfg, tcfg):
            batch = to_device(batch, device)
            out = ckpt.unwrap(model)(batch, rollout=True)
            parts = losses(out, batch, mcfg, tcfg)
            n = out["steering"].shape[0]
            err = out["steering"][:, -1] - batch["steering"][:, -1]
            sums[0] += float(parts["loss"]) * n
            sums[1] += float(parts["steer"]) * n
            sums[2] += float((err**2).sum())
            sums[3] += n
    sums = all_sum(sums, d, device)
    model.train()
    n = max(sums[3], 1.0)
    return {
        "val_loss": sums[0] / n,
        "val_steer_loss": sums[1] / n,
        "val_rmse_deg": (sums[2] / n) ** 0.5,
    }


def _val_frames(
    model: nn.Module, ds: WindowDataset, indices: list[int], device: torch.device
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """A few validation windows for the Rerun log: last frame, human and model angle, seg."""
    samples = [ds[i] for i in indices]
    batch = {k: torch.as_tensor(np.stack([s[k] for s in samples])) for k in samples[0]}
    model.eval()
    with torch.no_grad():
        out = ckpt.unwrap(model)(to_device(batch, device), rollout=True)
    model.train()
    images = np.stack([s["frames"][-1] for s in samples])
    seg = None
    if "seg_logits" in out:
        w = out["steering"].shape[1]
        logits = out["seg_logits"].view(len(samples), w, *out["seg_logits"].shape[1:])[:, -1]
        seg = logits.argmax(1).to(torch.uint8).cpu().numpy()
    human = np.asarray([s["steering"][-1] for s in samples])
    return images, human, out["steering"][:, -1].cpu().numpy(), seg


def _init_weights(model: nn.Module, mcfg: ModelConfig, tcfg: TrainConfig, log: Callable) -> dict:
    """--pretrained (ImageNet backbone) and --init-from (another run) loading, reported."""
    reports = {}
    if tcfg.pretrained:
        if mcfg.model != "atn" or mcfg.backbone == "base":
            raise BadInputError(tcfg.pretrained, "--pretrained needs --backbone vgg or resnet")
        tensors = ckpt.load_pretrained_file(Path(tcfg.pretrained))
        backbone = model.backbone
        rep = ckpt.load_matching(
            backbone.net, tensors, str(tcfg.pretrained), first_conv=backbone.first_conv_key
        )
        if not rep.loaded:
            raise BadInputError(
                tcfg.pretrained,
                f"no tensor matches the {mcfg.backbone} backbone by name and shape "
                "(expected torchvision key names)",
            )
        log(rep.summary())
        reports["pretrained"] = rep.to_dict()
    if tcfg.init_from:
        tensors = ckpt.run_weights(Path(tcfg.init_from))
        rep = ckpt.load_matching(model, tensors, str(tcfg.init_from), strip_prefixes=False)
        log(rep.summary())
        reports["init_from"] = rep.to_dict()
    return reports


# -- set-up -----------------------------------------------------------------------------------


@dataclass
class Data:
    """What a run trains and validates on: windows of the train split, the last part of each
    segment held out (`holdout`), validation seeing the front camera unaugmented."""

    shards: ShardSet
    sides: SideCameras
    train: WindowDataset
    val: WindowDataset
    train_idx: np.ndarray
    val_idx: np.ndarray


@dataclass
class Setup:
    """A run ready for its first epoch: configs as resolved (never the caller's objects), data,
    model with optimiser and scheduler, the record config.json will hold, epochs already done."""

    run: RunFolder
    mcfg: ModelConfig
    tcfg: TrainConfig
    norm: Normalisation
    device: torch.device
    d: Dist
    data: Data
    state: ckpt.TrainState
    config: dict[str, Any]
    history: list[dict[str, Any]]
    start: int
    mix: SegMix | None = None  # the segmentation set training mixes in (`--seg-mix`)

    @property
    def model(self) -> nn.Module:
        return self.state.model


def in_curvature(
    shards: ShardSet, mcfg: ModelConfig, tcfg: TrainConfig
) -> tuple[ModelConfig, TrainConfig]:
    """The configs for shards in curvature (1/m): the output's scale and limit and the loss's
    unit, given in road-wheel degrees, as the curvature they are on the built-in simulator's
    car (the limit at least twice the data's largest curvature, for small cars' tight turns)."""
    if shards.steering_frame("train") != CURVATURE:
        return mcfg, tcfg
    top = float(shards.rows("train")["steering_deg"].abs().max() or 0.0)
    mcfg = replace(
        mcfg,
        steer_scale_deg=round(curvature_of_deg(mcfg.steer_scale_deg), 6),
        max_steer_deg=round(max(curvature_of_deg(45.0), 2 * top), 6),
    )
    return mcfg, replace(tcfg, steer_norm_deg=round(curvature_of_deg(tcfg.steer_norm_deg), 6))


def open_data(shards: ShardSet, mcfg: ModelConfig, tcfg: TrainConfig) -> tuple[TrainConfig, Data]:
    """The window readers and the hold-out; the training settings with the side cameras as
    resolved for these shards."""
    sides = side_cameras(shards, tcfg)
    tcfg = replace(tcfg, side_cameras_deg=sides.deg, side_offset_m=sides.offset_m)
    train_ds = open_split(shards, "train", mcfg, tcfg, augment=tcfg.augment, sides=sides)
    if len(train_ds) == 0:
        raise EmptyRecordingError(shards.root, "the train split has no complete window")
    val_ds = train_ds.plain()
    train_idx, val_idx = holdout(train_ds, tcfg.val_fraction)
    if len(val_idx) > tcfg.val_max_windows:
        pick = np.linspace(0, len(val_idx) - 1, tcfg.val_max_windows).round().astype(int)
        val_idx = val_idx[np.unique(pick)]
    return tcfg, Data(shards, sides, train_ds, val_ds, train_idx, val_idx)


def _resumed_configs(
    run: RunFolder, tcfg: TrainConfig
) -> tuple[ModelConfig, TrainConfig, RunRecord]:
    """A resumed run's configs as stored, going on to `tcfg.epochs` (a run of an older format
    goes on as it was trained: `atn_data.compat` fills what it does not say)."""
    record = RunRecord.read(run.path)
    mcfg = model_config_of_run(record.model)
    stored = from_dict(TrainConfig, record.train)
    return mcfg, replace(stored, epochs=tcfg.epochs), record


def _build(
    mcfg: ModelConfig,
    norm: Normalisation,
    tcfg: TrainConfig,
    s: tuple[torch.device, Dist],
    shards: ShardSet,
    log: Callable[[str], None],
    fresh: bool,
) -> tuple[ckpt.TrainState, dict[str, Any]]:
    """The network (weights loaded as asked when `fresh`), on its device, with Adam over what it
    trains and the plateau schedule; and what was loaded into it, for the record."""
    device, d = s
    model = build_model(mcfg, norm)
    init = {"init": _init_weights(model, mcfg, tcfg, log)} if fresh else {}
    if tcfg.freeze_segnet:
        if not (mcfg.model == "atn" and mcfg.seg):
            raise BadInputError(shards.root, "--freeze-segnet needs an ATN with segmentation")
        model.freeze_segnet()
    model.to(device)
    if d.world > 1:
        model = nn.parallel.DistributedDataParallel(
            model, device_ids=[device.index] if device.type == "cuda" else None
        )
    trained = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(trained, lr=tcfg.lr, betas=tcfg.betas)
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(
        opt, mode="min", factor=tcfg.plateau_factor, patience=tcfg.plateau_patience
    )
    return ckpt.TrainState(model, opt, sched), init


def set_up(
    shards: str | Path | ShardSet,
    run: Path,
    mcfg: ModelConfig,
    tcfg: TrainConfig,
    resume: bool,
    log: Callable[[str], None],
) -> Setup:
    """Everything before the first epoch, seeded: configs, data, normalisation, model and
    optimiser, and on resume the state and history of the epochs done."""
    folder = RunFolder(Path(run))
    device = resolve_device(tcfg.device, int(os.environ.get("LOCAL_RANK", "0")))
    d = init_distributed(device)
    if d.main:
        _check_out(folder, resume)
    record = None
    if resume:
        mcfg, tcfg, record = _resumed_configs(folder, tcfg)
    tcfg, mix = _open_seg_mix(mcfg, tcfg, record)
    torch.manual_seed(tcfg.seed)
    np.random.seed(tcfg.seed)
    shards = ShardSet.of(shards)
    if record is None:
        mcfg, tcfg = in_curvature(shards, mcfg, tcfg)
    tcfg, data = open_data(shards, mcfg, tcfg)
    norm = fit_normalisation(data.shards) if record is None else normalisation_of_run(record)
    state, init = _build(mcfg, norm, tcfg, (device, d), data.shards, log, record is None)
    s = Setup(folder, mcfg, tcfg, norm, device, d, data, state, {}, [], 0, mix)
    if record is None:
        s.config = _run_config(s, init)
        s.config["params"] = count_params(ckpt.unwrap(state.model)).total
        if mix is not None:
            s.config["seg_mix"] = mix.record(tcfg)
    else:
        s.start = state.load(folder.path)
        s.history = ckpt.read_json(folder.metrics).get("epochs", [])[: s.start]
        s.config = record.raw
        s.config["train"]["epochs"] = tcfg.epochs
    s.config["data"]["validation_windows"] = int(len(data.val_idx))
    s.config["distributed"] = {"world_size": d.world, "device": str(device)}
    return s


def _open_seg_mix(
    mcfg: ModelConfig, tcfg: TrainConfig, record: RunRecord | None
) -> tuple[TrainConfig, SegMix | None]:
    """The segmentation set `--seg-mix` names, opened (None when off), with the training
    settings naming its file by absolute path; a resumed run refuses a set whose bytes differ
    from those it was trained with."""
    if not tcfg.seg_mix:
        return tcfg, None
    from atn_model import seg_mix  # the simulator's set reader: only when mixing

    path = seg_mix.check(mcfg, tcfg)
    assert path is not None
    mix = seg_mix.open_mix(path)
    if record is not None:
        had = (record.raw.get("seg_mix") or {}).get("sha256")
        if had and had != mix.sha256:
            raise BadInputError(path, "differs from the set this run was trained with (sha256)")
    return replace(tcfg, seg_mix=str(path.resolve())), mix


def _run_config(s: Setup, init: dict[str, Any]) -> dict[str, Any]:
    """The run record config.json starts as (weights and epochs done follow at the end)."""
    ds = s.data.train
    return {
        "format": ckpt.RUN_FORMAT,
        "tool_version": __version__,
        "model": to_dict(s.mcfg),
        "normalisation": to_dict(s.norm),
        "train": to_dict(s.tcfg),
        "prev_steering": {
            "train": "human (teacher forcing)"
            if s.tcfg.prev_steering == "teacher"
            else "model's own prediction within the window (first frame: human)",
            "evaluation": "model's own previous prediction",
        },
        "side_cameras": s.data.sides.to_dict(),
        "data": {
            "shards": str(s.data.shards.root.resolve()),
            "steering_frame": ds.steering_frame,
            **_vehicles(s.data.shards),
            "train_windows": len(ds),
            "frame_rate_hz": s.data.shards.frame_rate_hz("train"),
            "clips": sorted(set(ds.clips)),
        },
        "weights": {},
        "reproducibility": reproducibility.machine(),
        **init,
    }


def _vehicles(shards: ShardSet) -> dict[str, Any]:
    """The cars of the train split's clips, for shards in curvature: what `drive`, `simulate`
    and `evaluate` convert the model's curvature back to a wheel angle with ({} otherwise)."""
    cars = shards.vehicles("train")
    return {"vehicles": {c: v.to_dict() for c, v in sorted(cars.items())}} if cars else {}


def _check_out(run: RunFolder, resume: bool) -> None:
    if run.started() and not resume:
        raise BadInputError(
            run.path, "already holds a run: pass --resume to continue it, or pick --out"
        )
    if resume and not run.last.exists():
        raise BadInputError(run.path, "nothing to resume: no last.safetensors")


def _open_log(s: Setup, log: Callable[[str], None]) -> TrainLog:
    """The run folder made, its record written, the set-up said in one line, the training log
    opened (curves of epochs done logged again)."""
    if not s.d.main:
        return TrainLog(None, s.run.path.name)
    s.run.path.mkdir(parents=True, exist_ok=True)
    log(
        f"{s.mcfg.describe()}: {s.config['params']:,} parameters; {len(s.data.train_idx)} train "
        f"and {len(s.data.val_idx)} validation windows ({s.data.train.steering_frame}); "
        f"previous steering in training: {s.config['prev_steering']['train']}; side cameras: "
        f"{s.data.sides.note}; {_flow_note(s.mcfg)}device {s.device}"
        + (f" x{s.d.world}" if s.d.world > 1 else "")
    )
    tlog = TrainLog(s.run.train_rrd, s.run.path.name)
    ckpt.write_json(s.run.config, s.config)
    for rec in s.history:
        tlog.epoch(rec["epoch"], rec)
    return tlog


# -- epochs -----------------------------------------------------------------------------------


def _train_batches(
    s: Setup, loader: DataLoader, epoch: int, progress: Progress, tlog: TrainLog, step: int
) -> tuple[np.ndarray, int, int]:
    """One pass over the epoch's batches (each with its mixed segmentation frames, when
    `--seg-mix`): loss sums (`LOSS_KEYS`), batches, and the global step after them."""
    gen = torch.Generator().manual_seed(s.tcfg.seed * 1_000_003 + epoch)
    sums = np.zeros(len(LOSS_KEYS))
    n_batches = 0
    describe = f"epoch {epoch + 1}/{s.tcfg.epochs}"
    batches = tracked(loader, progress, describe, len(loader)) if s.d.main else loader
    mixed = _mix_loader(s, len(loader), epoch)
    keys = LOSS_KEYS if mixed is not None else LOSS_KEYS[:-1]
    extras = mixed if mixed is not None else itertools.repeat({})
    for batch, extra in zip(batches, extras, strict=False):
        parts = train_step(s.model, s.state.opt, {**batch, **extra}, s.mcfg, s.tcfg, gen, s.device)
        vals = [float(parts[k].detach()) for k in LOSS_KEYS]
        sums += vals
        n_batches += 1
        if s.d.main and n_batches % 10 == 0:
            tlog.step(step, {k: v for k, v in zip(LOSS_KEYS, vals, strict=True) if k in keys})
        step += 1
    return sums, n_batches, step


LOSS_KEYS = ("loss", "steer", "seg", "flow", "seg_mix")


def _mix_loader(s: Setup, steps: int, epoch: int) -> DataLoader | None:
    """The epoch's mixed segmentation batches, one a step (None: training mixes none in)."""
    if s.mix is None or s.tcfg.seg_mix_weight == 0:
        return None
    from atn_model import seg_mix

    return seg_mix.epoch_loader(s.mix, steps, epoch, s.tcfg, s.d)


def run_epoch(
    s: Setup, epoch: int, progress: Progress, tlog: TrainLog, step: int
) -> tuple[dict[str, Any], int]:
    """Train one epoch, validate, step the schedule; the epoch's record and the step after."""
    t0 = time.perf_counter()
    s.data.train.set_epoch(epoch)
    loader, n_windows = epoch_loader(s.data.train, s.data.train_idx, epoch, s.mcfg, s.tcfg, s.d)
    if not n_windows:
        raise EmptyRecordingError(s.data.shards.root, "no training windows left after the hold-out")
    sums, n_batches, step = _train_batches(s, loader, epoch, progress, tlog, step)
    sums = np.asarray(all_sum(sums.tolist() + [n_batches], s.d, s.device))
    n = max(sums[len(LOSS_KEYS)], 1.0)
    record: dict[str, Any] = {
        "epoch": epoch,
        "lr": s.state.opt.param_groups[0]["lr"],
        "train_loss": sums[0] / n,
        "train_steer_loss": sums[1] / n,
        "train_seg_loss": sums[2] / n,
        "train_flow_loss": sums[3] / n,
        "samples": n_windows * s.d.world,
        "batches": n_batches,
    }
    if s.mix is not None and s.tcfg.seg_mix_weight > 0:
        record["train_seg_mix_loss"] = sums[4] / n
    if len(s.data.val_idx):
        vals_idx = s.data.val_idx[s.d.rank :: s.d.world].tolist()
        record.update(_validate(s.model, s.data.val, vals_idx, s.mcfg, s.tcfg, s.device, s.d))
    s.state.sched.step(record.get("val_loss", record["train_loss"]))
    record["seconds"] = time.perf_counter() - t0
    return record, step


def _rrd_pick(s: Setup) -> np.ndarray:
    """The few validation windows (train ones without a hold-out) the log shows each epoch."""
    idx = s.data.val_idx if len(s.data.val_idx) else s.data.train_idx
    return idx[np.linspace(0, len(idx) - 1, min(s.tcfg.rrd_frames, len(idx))).astype(int)]


def _end_epoch(s: Setup, epoch: int, tlog: TrainLog, log: Callable[[str], None]) -> None:
    """The resume point, metrics.json, the log's curves and frames, the epoch's line."""
    if s.d.main:
        record = s.history[-1]
        s.state.save(s.run.path, epoch)
        ckpt.write_json(s.run.metrics, {"epochs": s.history})
        tlog.epoch(epoch, record)
        pick = _rrd_pick(s)
        if len(pick):
            tlog.frames(epoch, *_val_frames(s.model, s.data.val, pick.tolist(), s.device))
        log(_epoch_line(record))
    if s.d.world > 1:
        dist.barrier()


def _finish(s: Setup) -> None:
    """The final weights, and the record saying which and how many epochs they hold."""
    if s.d.main:
        sha = ckpt.save_tensors(s.run.model, ckpt.unwrap(s.model).state_dict())
        s.config["weights"] = {ckpt.MODEL: sha}
        s.config["epochs_done"] = len(s.history)
        ckpt.write_json(s.run.config, s.config)
    if s.d.world > 1:
        dist.barrier()


def train(
    shards: str | Path | ShardSet,
    run: Path,
    mcfg: ModelConfig,
    tcfg: TrainConfig,
    resume: bool = False,
    progress: Progress = NO_PROGRESS,
    log: Callable[[str], None] = lambda s: None,
) -> TrainResult:
    """Train one model on `shards` into the run folder `run` (the configs given are not
    changed: what training resolves goes into the run's record)."""
    s = set_up(shards, run, mcfg, tcfg, resume, log)
    tlog = _open_log(s, log)
    step = sum(int(r.get("batches", 0)) for r in s.history)
    try:
        for epoch in range(s.start, s.tcfg.epochs):
            record, step = run_epoch(s, epoch, progress, tlog, step)
            s.history.append(record)
            _end_epoch(s, epoch, tlog, log)
        _finish(s)
    finally:
        tlog.close()
        if s.d.world > 1 and dist.is_initialized():
            dist.destroy_process_group()
    return TrainResult(s.run.path, s.history, count_params(ckpt.unwrap(s.model)).total, s.d.main)


def _epoch_line(r: dict[str, Any]) -> str:
    val = (
        f"  val loss {r['val_loss']:.4f}  val RMSE {r['val_rmse_deg']:.2f} deg"
        if "val_loss" in r
        else ""
    )
    mix = f", mixed seg {r['train_seg_mix_loss']:.4f}" if "train_seg_mix_loss" in r else ""
    return (
        f"epoch {r['epoch'] + 1}: train loss {r['train_loss']:.4f} "
        f"(steer {r['train_steer_loss']:.4f}, seg {r['train_seg_loss']:.4f}{mix}){val}  "
        f"lr {r['lr']:.2e}  {r['seconds']:.0f}s"
    )
