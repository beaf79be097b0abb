"""Evaluation of a trained run: RMSE, MCE and failures per 10 km on recorded data (the paper's
definitions, `atn_model.metrics`), closed-loop failures per 10 km on the simulator's tracks for
models trained on simulator data, and the predictions logged back as `/model/steering`.

Recorded data is scored the way the car would drive: frame by frame through each contiguous
stretch with the policy's own `Stepper`, so the previous steering is the model's own
prediction. The per-frame encoders run in batches; only the cheap window decode is sequential.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl
import torch
from torch import nn

import schemas
from atn_data.errors import BadInputError, EmptyRecordingError, OutputExistsError
from atn_data.layout import Provenance, RecordingWriter
from atn_data.progress import NO_PROGRESS, Progress, tracked
from atn_data.run_folder import RunFolder, RunRecord
from atn_data.shard_set import ShardSet, segment_bounds, segment_starts
from atn_data.vehicles import CURVATURE, Vehicle
from atn_data.windows import WindowDataset
from atn_model import metrics, preprocess, reproducibility
from atn_model.checkpoint import load_run_model, write_json
from atn_model.config import SIM_TRACKS as SIM_TRACKS  # re-exported (the CLI reads config)
from atn_model.config import EvalConfig, ModelConfig
from atn_model.policy import Stepper
from atn_model.train import batch_loader
from schemas.constants import KINEMATICS_INPUTS

if TYPE_CHECKING:
    from atn_sim.closed_loop import ClosedLoopResult

# What `reliance` knocks out one at a time: the CNN's stacked inputs, each kinematics value and
# the previous steering.
CNN_INPUTS = frozenset({"image", "segmentation", "flow"})
RELIANCE_INPUTS = ("image", "segmentation", "flow", *KINEMATICS_INPUTS, "prev_steering")
# Closed-loop command rate of a run that does not record its data's frame rate (the paper's
# system ran at 10 Hz).
DEFAULT_CONTROL_HZ = 10.0


def control_hz_of(run_config: dict[str, Any]) -> float:
    """The rate a run is driven at in closed loop: the frame rate of the data it was trained on,
    so `evaluate` and `simulate` drive it alike and it sees the motion between frames it
    learnt from."""
    return float(RunRecord(run_config).frame_rate_hz or DEFAULT_CONTROL_HZ)


@dataclass
class Predictions:
    """Per clip stretch: the model's and the human's angle on every scored frame."""

    stretches: list[metrics.Stretch] = field(default_factory=list)


@dataclass
class EvalReport:
    """What `evaluate` found for a run on a split, as its JSON report holds it: the recorded
    metrics (the paper's, overall and per clip) beside the constant predictor's, and where
    asked the reliance, segmentation, logged predictions and closed loop; `made_from` says
    what the report was made from, `extra` holds the caller's keys (written last)."""

    run: str
    model: str
    shards: str
    split: str
    steering_frame: str
    prev_steering: dict[str, Any]
    metric_definitions: dict[str, str]
    recorded: dict[str, Any]
    constant_predictor: dict[str, Any] | None
    reproducibility: dict[str, Any]
    reliance: dict[str, Any] | None = None
    segmentation: dict[str, Any] | None = None
    predictions: list[str] | None = None
    closed_loop: dict[str, Any] | None = None
    closed_loop_skipped: str | None = None
    by_tag: dict[str, Any] | None = None  # RMSE and MCE per scenario tag (evaluate --by tag)
    made_from: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The JSON report (non-finite numbers as null; sections not made left out)."""
        return _finite(_present(self, _OPTIONAL_SECTIONS) | self.extra)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EvalReport:
        """A report as `to_dict` (or the JSON file) has it."""
        return _from_dict(cls, data)


@dataclass
class ConstantReport:
    """The constant predictor (the train split's mean steering) scored like a model
    (`evaluate_constant`): recorded metrics, and for road-wheel data the closed loop."""

    model: str
    steering_deg: float
    shards: str
    split: str
    steering_frame: str
    recorded: dict[str, Any]
    closed_loop: dict[str, Any] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The JSON report (non-finite numbers as null; no closed loop: left out)."""
        return _finite(_present(self, ("closed_loop",)) | self.extra)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ConstantReport:
        return _from_dict(cls, data)


_OPTIONAL_SECTIONS = (
    "reliance", "segmentation", "predictions", "closed_loop", "closed_loop_skipped", "by_tag",
    "made_from",
)  # fmt: skip


def _present(report: Any, optional: tuple[str, ...]) -> dict[str, Any]:
    """A report's fields in order, `extra` apart and the optional ones only where made."""
    out = {}
    for f in fields(report):
        value = getattr(report, f.name)
        if f.name != "extra" and not (f.name in optional and value is None):
            out[f.name] = value
    return out


def _from_dict(cls: type, data: dict[str, Any]) -> Any:
    """A report dataclass from its JSON: known keys to fields, the rest to `extra`."""
    known = {f.name for f in fields(cls)} - {"extra"}
    extra = {k: v for k, v in data.items() if k not in known}
    return cls(**{k: v for k, v in data.items() if k in known}, extra=extra)


def _prev_frames(frames: torch.Tensor, seg: np.ndarray, carry: tuple[int, torch.Tensor] | None):
    """Previous frame of each frame for the learned flow (itself at a stretch start)."""
    prev = frames.clone()
    prev[1:] = frames[:-1]
    starts = np.r_[True, seg[1:] != seg[:-1]]
    if carry is not None and carry[0] == seg[0]:
        prev[0] = carry[1]
        starts[0] = False
    prev[torch.from_numpy(starts)] = frames[torch.from_numpy(starts)]
    return prev


@torch.inference_mode()
def predict_recorded(
    model: nn.Module,
    cfg: ModelConfig,
    shards: Path | ShardSet,
    split: str | None,
    batch_size: int = 64,
    workers: int = 0,
    progress: Progress = NO_PROGRESS,
    knockout: frozenset[str] = frozenset(),
    seed: int = 0,
) -> Predictions:
    """Stream the model through every contiguous stretch of a split, in time order. Inputs
    named in `knockout` are made uninformative (`reliance`): CNN inputs replaced, a
    kinematics value taken from another frame of the split, the previous steering hidden."""
    data = ShardSet.of(shards)
    ds = data.windows(split, window=1, flow=cfg.uses_dis_flow, labels=False)
    trained_on = model.norm.steering_frame
    if ds.steering_frame and ds.steering_frame != trained_on:
        raise BadInputError(
            data.root,
            f"steering is in the {ds.steering_frame} frame but the model was trained on "
            f"{trained_on} angles",
        )
    if len(ds) == 0:
        raise EmptyRecordingError(data.root, f"split {split!r} has no frames")
    stepper = Stepper(model, cfg, without_prev="prev_steering" in knockout)
    shuffled = _shuffled_kinematics(ds, knockout, seed)
    if hasattr(model, "knockout"):
        model.knockout = frozenset(knockout) & CNN_INPUTS
    try:
        return _stream(model, cfg, ds, batch_size, workers, progress, split, stepper, shuffled)
    finally:
        if hasattr(model, "knockout"):
            model.knockout = frozenset()


def _stream(
    model: nn.Module,
    cfg: ModelConfig,
    ds: WindowDataset,
    batch_size: int,
    workers: int,
    progress: Progress,
    split: str | None,
    stepper: Stepper,
    shuffled: tuple[list[int], np.ndarray, np.ndarray] | None,
) -> Predictions:
    """predict_recorded's loop: encoders in batches, the window decode frame by frame."""
    device = next(model.parameters()).device
    rows = ds.frame_rows()
    segment = rows["segment"].to_numpy()
    clips = rows["clip"].to_list()
    start_of = segment_starts(segment)
    first = start_of == np.arange(len(segment))
    scored = np.arange(len(segment)) - start_of >= cfg.data_window - 1
    out = Predictions()
    cur: dict[str, list] | None = None
    carry = None
    loader = batch_loader(ds, list(range(len(ds))), batch_size, workers)
    i = 0
    for batch in tracked(loader, progress, f"predict {split}", len(loader)):
        frames = batch["frames"][:, 0]
        n = frames.shape[0]
        seg = segment[i : i + n]
        prev = _prev_frames(frames, seg, carry) if cfg.flow == "learned" else None
        carry = (seg[-1], frames[-1])
        flow = batch["flow"][:, 0].to(device) if "flow" in batch else None
        feats = model.encode(frames.to(device), flow, None if prev is None else prev.to(device))
        feats = feats["features"]
        kin = batch["kinematics"][:, 0].numpy()
        kin_mask = batch["kinematics_mask"][:, 0].numpy()
        if shuffled is not None:
            cols, values, masks = shuffled
            kin, kin_mask = kin.copy(), kin_mask.copy()
            kin[:, cols], kin_mask[:, cols] = values[i : i + n], masks[i : i + n]
        for j in range(n):
            r = i + j
            if first[r]:
                stepper.reset()
                if cur is not None:
                    out.stretches.append(_stretch(cur))
                cur = {"clip": clips[r], "pred": [], "human": [], "speed": [], "time": []}
            y = stepper.step(feats[j], kin[j], kin_mask[j])
            if scored[r]:
                cur["pred"].append(y)
                cur["human"].append(float(batch["steering"][j, 0]))
                cur["speed"].append(float(batch["speed_mps"][j, 0]))
                cur["time"].append(int(batch["log_time_ns"][j, 0]))
        i += n
    if cur is not None:
        out.stretches.append(_stretch(cur))
    out.stretches = [s for s in out.stretches if s.pred.size]
    return out


def _shuffled_kinematics(
    ds: WindowDataset, knockout: frozenset[str], seed: int
) -> tuple[list[int], np.ndarray, np.ndarray] | None:
    """For the kinematics inputs named in `knockout`: their columns, and each frame's value and
    mask taken from a random other frame of the split (the marginal kept, the link cut)."""
    cols = [i for i, name in enumerate(KINEMATICS_INPUTS) if name in knockout]
    if not cols:
        return None
    values, masks = ds.window_kinematics()
    perm = np.random.default_rng([seed, 7]).permutation(len(values))
    return cols, values[perm][:, cols], masks[perm][:, cols]


def _stretch(cur: dict[str, list]) -> metrics.Stretch:
    return metrics.Stretch(
        clip=cur["clip"],
        pred=np.asarray(cur["pred"], np.float64),
        human=np.asarray(cur["human"], np.float64),
        speed_mps=np.asarray(cur["speed"], np.float64),
        log_time_ns=np.asarray(cur["time"], np.int64),
    )


def model_inputs(cfg: ModelConfig) -> list[str]:
    """The inputs of RELIANCE_INPUTS this network takes (PilotNet: the image alone)."""
    if cfg.model != "atn":
        return []
    have = {"image"}
    have |= {"segmentation"} if cfg.seg else set()
    have |= {"flow"} if cfg.flow != "none" else set()
    have |= set(KINEMATICS_INPUTS) if cfg.kinematics else set()
    have |= {"prev_steering"} if cfg.kinematics and cfg.prev_steering_input else set()
    return [name for name in RELIANCE_INPUTS if name in have]


def reliance(
    model: nn.Module,
    cfg: ModelConfig,
    shards: Path | ShardSet,
    ecfg: EvalConfig,
    base: metrics.RecordedMetrics,
    progress: Progress = NO_PROGRESS,
) -> dict[str, Any]:
    """How much the model leans on each input: the split scored again with one input made
    uninformative at a time (CNN inputs replaced, a kinematics value shuffled across frames,
    the previous steering hidden); the RMSE it costs, against the unchanged model's."""
    out: dict[str, Any] = {}
    for name in model_inputs(cfg):
        preds = predict_recorded(
            model,
            cfg,
            shards,
            ecfg.split,
            ecfg.batch_size,
            ecfg.workers,
            progress,
            knockout=frozenset({name}),
            seed=ecfg.seed,
        )
        scored = recorded_report(preds, ecfg)
        m = scored["overall"]
        out[name] = {
            "rmse_deg": m["rmse_deg"],
            "rmse_change_deg": m["rmse_deg"] - base.rmse_deg,
            "mce_deg": m["mce_deg"],
            "per_clip_rmse_deg": {c: v["rmse_deg"] for c, v in scored["per_clip"].items()},
        }
    return out


@torch.inference_mode()
def segmentation_scores(
    model: nn.Module,
    cfg: ModelConfig,
    shards: Path | ShardSet,
    frames_per_track: int,
    batch_size: int = 32,
) -> dict[str, Any]:
    """SegNet against the recorded labels, per track (the clip name's first word: desert,
    suburb, mountain) over both splits: pixel accuracy, IoU per class and mIoU over the classes
    present, at the logits' resolution, on up to `frames_per_track` evenly spaced frames."""
    if getattr(model, "segnet", None) is None:
        return {}
    data = ShardSet.of(shards)
    ds = data.windows(None, window=1, labels=True)
    rows = ds.frame_rows()
    tracks = np.asarray([c.split("-")[0] for c in rows["clip"].to_list()])
    splits = data.split_of(rows)
    classes = [c.name for c in schemas.seg_classes()]
    device = next(model.parameters()).device
    out: dict[str, Any] = {}
    for name in sorted(set(tracks.tolist())):
        idx = np.flatnonzero(tracks == name)
        idx = idx[np.linspace(0, len(idx) - 1, min(frames_per_track, len(idx))).astype(int)]
        conf = np.zeros((len(classes), len(classes)), np.int64)
        for a in range(0, len(idx), batch_size):
            batch = ds[idx[a : a + batch_size].tolist()]
            keep = batch["labels_mask"][:, 0] > 0
            if not keep.any():
                continue
            frames = torch.from_numpy(batch["frames"][keep, 0]).to(device)
            # SegNet sees the image alone; the flow only feeds the backbone, so none is computed.
            flow = frames.new_zeros((*frames.shape[:3], 2), dtype=torch.float32)
            logits = model.encode(frames, flow if cfg.uses_dis_flow else None)["seg_logits"]
            target = preprocess.labels(
                torch.from_numpy(batch["labels"][keep, 0]), cfg, logits.shape[-2:]
            )
            pred = logits.argmax(1).cpu()
            conf += np.bincount(
                target.flatten().numpy() * len(classes) + pred.flatten().numpy(),
                minlength=len(classes) ** 2,
            ).reshape(len(classes), len(classes))
        if conf.sum() == 0:
            continue
        out[name] = _seg_summary(conf, classes, sorted(set(splits[idx].tolist())), len(idx))
    return out


def _seg_summary(conf: np.ndarray, classes: list[str], splits: list[str], frames: int) -> dict:
    inter = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - inter
    present = conf.sum(1) > 0
    iou = {c: float(inter[k] / union[k]) for k, c in enumerate(classes) if present[k]}
    return {
        "splits": splits,
        "frames": frames,
        "pixel_accuracy": float(inter.sum() / conf.sum()),
        "miou": float(np.mean(list(iou.values()))),
        "iou": iou,
    }


def log_predictions(
    run: Path, split: str, preds: Predictions, steering_frame: str, model_id: str, shards: Path
) -> list[Path]:
    """`/model/steering` of every scored frame into sidecar MCAPs, one per clip, under
    RUN/predictions/<split>/ (the shards are never touched); log times are the frames'."""
    by_clip: dict[str, list[metrics.Stretch]] = {}
    for s in preds.stretches:
        by_clip.setdefault(s.clip, []).append(s)
    written = []
    for clip, stretches in sorted(by_clip.items()):
        path = RunFolder(run).predictions(split, clip)
        prov = Provenance(
            source_format="atn-data-predictions",
            clip_id=clip,
            parameters={
                "run": str(run),
                "shards": str(shards),
                "split": split,
                "model_id": model_id,
            },
        )
        with RecordingWriter(path, prov) as w:
            for s in stretches:
                for t, y, h in zip(
                    s.log_time_ns.tolist(), s.pred.tolist(), s.human.tolist(), strict=True
                ):
                    w.model_steering(t, y, steering_frame, model_id, h)
        written.append(path)
    return written


def _finite(obj: Any) -> Any:
    """JSON has no NaN: non-finite numbers become null."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    return obj


def recorded_report(preds: Predictions, ecfg: EvalConfig) -> dict[str, Any]:
    overall = metrics.recorded_metrics(
        preds.stretches, ecfg.failure_run, ecfg.failure_deviation_deg
    )
    per_clip = {}
    for clip in sorted({s.clip for s in preds.stretches}):
        mine = [s for s in preds.stretches if s.clip == clip]
        per_clip[clip] = metrics.recorded_metrics(
            mine, ecfg.failure_run, ecfg.failure_deviation_deg
        ).to_dict()
    return {"overall": overall.to_dict(), "per_clip": per_clip}


BY = ("tag",)  # what `evaluate --by` groups the recorded metrics by


def by_tag_report(preds: Predictions, shards: ShardSet, split: str | None) -> dict[str, Any]:
    """RMSE and MCE over the frames of each scenario tag (manifest tag_* columns; MCE within the
    tag's runs of consecutive frames), with the frames scored; a manifest written before the
    tags has none."""
    from atn_data.curate.config import TAGS

    rows = shards.rows(split).select("clip", "log_time_ns", *[f"tag_{t}" for t in TAGS])
    out: dict[str, Any] = {}
    keys = [(s.clip, t) for s in preds.stretches for t in s.log_time_ns.tolist()]
    frame = pl.DataFrame(keys, schema={"clip": pl.String, "log_time_ns": pl.Int64}, orient="row")
    tags = frame.join(rows, on=["clip", "log_time_ns"], how="left", maintain_order="left")
    bounds = np.cumsum([0] + [len(s.pred) for s in preds.stretches])
    for tag in TAGS:
        mask = tags[f"tag_{tag}"].fill_null(False).to_numpy()
        pred, human, runs = [], [], []
        for s, a, b in zip(preds.stretches, bounds[:-1], bounds[1:], strict=True):
            m = mask[a:b]
            pred.append(s.pred[m])
            human.append(s.human[m])
            edges = np.flatnonzero(np.diff(np.r_[0, m.astype(np.int8), 0]))
            runs += [s.pred[lo:hi] for lo, hi in zip(edges[::2], edges[1::2], strict=True)]
        p, h = np.concatenate(pred), np.concatenate(human)
        out[tag] = {
            "frames": int(p.size),
            "rmse_deg": metrics.rmse(p, h),
            "mce_deg": metrics.mce(runs),
        }
    return out


def train_mean_steering_deg(shards: Path | ShardSet) -> float | None:
    """Mean human steering of the shards' train split (None without one)."""
    return ShardSet.of(shards).stats("steering_deg").mean


def constant_report(
    preds: Predictions, shards: Path | ShardSet, ecfg: EvalConfig
) -> dict[str, Any] | None:
    """The same frames scored for a constant predictor, the train split's mean steering: the
    floor every model must clear (a collapsed model scores about this)."""
    mean = train_mean_steering_deg(shards)
    if mean is None:
        return None
    flat = [replace(s, pred=np.full_like(s.pred, mean)) for s in preds.stretches]
    scored = metrics.recorded_metrics(flat, ecfg.failure_run, ecfg.failure_deviation_deg)
    return {"steering_deg": mean, **scored.to_dict()}


def recorded_stretches(shards: ShardSet, split: str, value_deg: float) -> Predictions:
    """Every frame of a split, stretch by stretch, scored for a constant `value_deg`."""
    ds = shards.windows(split, window=1)
    if len(ds) == 0:
        raise EmptyRecordingError(shards.root, f"split {split!r} has no frames")
    rows = ds.frame_rows()
    starts, ends = segment_bounds(rows["segment"].to_numpy())
    human = rows["steering_deg"].to_numpy().astype(np.float64)
    speed = rows["speed_mps"].fill_null(0.0).to_numpy().astype(np.float64)
    time = rows["log_time_ns"].to_numpy().astype(np.int64)
    clips = rows["clip"].to_list()
    out = Predictions()
    for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
        out.stretches.append(
            metrics.Stretch(clips[a], np.full(b - a, value_deg), human[a:b], speed[a:b], time[a:b])
        )
    return out


def evaluate_constant(
    shards: Path | ShardSet,
    ecfg: EvalConfig,
    control_hz: float,
    out: Path | None = None,
    mean_of: Path | ShardSet | None = None,
) -> ConstantReport:
    """The constant predictor (the train split's mean steering) scored like a model: recorded
    metrics on a split and, for road-wheel data, the closed loop. The row every model must
    beat: a model that collapsed to a constant scores about this. `mean_of`: the shards whose
    train split gives the mean (validation shards hold no train split of their own)."""
    data = ShardSet.of(shards)
    source = data if mean_of is None else ShardSet.of(mean_of)
    mean = train_mean_steering_deg(source)
    if mean is None:
        raise EmptyRecordingError(source.root, "no train split to take the mean steering from")
    frame = data.steering_frame()
    report = ConstantReport(
        model="constant",
        steering_deg=mean,
        shards=str(data.root),
        split=ecfg.split,
        steering_frame=frame,
        recorded=recorded_report(recorded_stretches(data, ecfg.split, mean), ecfg),
    )
    if ecfg.closed_loop and frame == "road_wheel":
        report.closed_loop = closed_loop(
            lambda _frame, _kin: mean, ecfg.tracks, ecfg.closed_loop_km, ecfg.seed, control_hz
        )
    report = ConstantReport.from_dict(report.to_dict())  # as JSON holds it (nulls, lists)
    if out is not None:
        write_json(out, report.to_dict())
    return report


def model_id_of(run: Path, config: dict[str, Any]) -> str:
    return f"{Path(run).name}@{RunRecord(config).weights_sha[:12]}"


def closed_loop(
    policy: Any, tracks: Iterable[str], km: float, seed: int, control_hz: float
) -> dict[str, Any]:
    """Failures per 10 km driving the built-in simulator's tracks with the policy (reset
    before each track), commanded at the rate of the data it was trained on."""
    import atn_sim

    results = {}
    for name in tracks:
        res = atn_sim.run_closed_loop(policy, name, km, seed, control_hz=control_hz)
        results[name] = _closed_loop_dict(res)
    return results


def _closed_loop_dict(res: ClosedLoopResult) -> dict[str, Any]:
    """The run's scalar fields (its per-step arrays stay out of the report)."""
    values = {f.name: getattr(res, f.name) for f in fields(res)}
    return {k: v for k, v in values.items() if isinstance(v, (int, float, str, bool, type(None)))}


# EvalConfig fields that change a report's figures (the rest only change how fast it is made).
SCORING_FIELDS = (
    "split", "failure_run", "failure_deviation_deg", "closed_loop", "closed_loop_km", "tracks",
    "seed", "reliance", "segmentation_frames",
)  # fmt: skip


def report_name(ecfg: EvalConfig) -> str:
    """The report's file name in the run folder: one per split and scoring settings, so an
    evaluation with other settings never replaces another's (`eval-test.json` for defaults)."""
    default, parts = EvalConfig(), [f"eval-{ecfg.split}"]
    if not ecfg.closed_loop:
        parts.append("no-loop")
    elif ecfg.closed_loop_km != default.closed_loop_km:
        parts.append(f"{ecfg.closed_loop_km:g}km")
    if ecfg.closed_loop and tuple(ecfg.tracks) != default.tracks:
        parts.append("+".join(ecfg.tracks))
    if ecfg.seed != default.seed:
        parts.append(f"seed{ecfg.seed}")
    if ecfg.failure_run != default.failure_run:
        parts.append(f"fail{ecfg.failure_run}")
    if ecfg.failure_deviation_deg != default.failure_deviation_deg:
        parts.append(f"dev{ecfg.failure_deviation_deg:g}")
    if ecfg.reliance:
        parts.append("reliance")
    return "-".join(parts) + ".json"


def _identity(run: Path, shards: Path, config: dict[str, Any], ecfg: EvalConfig) -> dict:
    """What a report was made from: weights, shards and the settings that change its figures."""
    settings = {k: getattr(ecfg, k) for k in SCORING_FIELDS}
    settings["tracks"] = list(settings["tracks"])
    return {"weights": config.get("weights"), "shards": str(shards.resolve()), **settings}


def _check_replaceable(path: Path, identity: dict[str, Any]) -> None:
    """An earlier report of other weights, shards or settings is kept unless overwrite."""
    try:
        previous = json.loads(path.read_text()).get("made_from")
    except FileNotFoundError:
        return
    except (OSError, ValueError, AttributeError):
        previous = None
    if previous != identity:
        raise OutputExistsError(
            path,
            "holds an evaluation of other weights, shards or settings; --overwrite replaces it "
            "(or --out names another report)",
        )


def evaluate(
    run: Path,
    shards: Path | ShardSet,
    ecfg: EvalConfig,
    out: Path | None = None,
    progress: Progress = NO_PROGRESS,
    extra: dict[str, Any] | None = None,
    overwrite: bool = True,
    vehicle: Vehicle | None = None,
) -> EvalReport:
    """Score a run on a split of `shards`; writes the JSON report (default
    RUN/`report_name(ecfg)`) with `extra`'s keys added (a caller's record of what produced it).
    A run of curvature is scored in curvature on recorded data and drives the simulator as
    `vehicle` (default its training data's one car) by that car's road-wheel angle.
    Without `overwrite`, an earlier report there of other weights, shards or settings stays
    (OutputExistsError) and nothing is computed."""
    from atn_model.policy import Policy

    run, data = Path(run), ShardSet.of(shards)
    shards = data.root
    out = Path(out) if out is not None else run / report_name(ecfg)
    model, cfg, config = load_run_model(run, ecfg.device)  # cheap beside the scoring
    frame = model.norm.steering_frame
    identity = _identity(run, shards, config, ecfg)
    if not overwrite:
        _check_replaceable(out, identity)
    preds = predict_recorded(model, cfg, data, ecfg.split, ecfg.batch_size, ecfg.workers, progress)
    report = EvalReport(
        run=str(run),
        model=cfg.describe(),
        shards=str(shards),
        split=ecfg.split,
        steering_frame=frame,
        prev_steering={
            "evaluation": "model's own previous prediction (never the human's)",
            "training": RunRecord(config).prev_steering_train,
        },
        metric_definitions={
            "rmse_deg": "sqrt(mean((pred - human)^2)) over scored frames",
            "mce_deg": "sqrt(mean((pred[i+1] - pred[i])^2)) over successive frames of a stretch",
            "failures": f"{ecfg.failure_run} consecutive predictions > "
            f"{ecfg.failure_deviation_deg} deg from the human (one per full run of that length)",
        },
        recorded=recorded_report(preds, ecfg),
        constant_predictor=constant_report(preds, data, ecfg),
        reproducibility=reproducibility.machine(),
    )
    if "tag" in ecfg.by:
        report.by_tag = by_tag_report(preds, data, ecfg.split)
    if ecfg.reliance:
        base = metrics.recorded_metrics(
            preds.stretches, ecfg.failure_run, ecfg.failure_deviation_deg
        )
        report.reliance = reliance(model, cfg, data, ecfg, base, progress)
    if ecfg.segmentation_frames > 0 and cfg.model == "atn" and cfg.seg:
        report.segmentation = segmentation_scores(model, cfg, data, ecfg.segmentation_frames)
    model_id = model_id_of(run, config)
    if ecfg.log_predictions:
        paths = log_predictions(run, ecfg.split, preds, frame, model_id, shards)
        report.predictions = [str(p) for p in paths]
    policy = Policy(model, cfg, config, vehicle=vehicle)
    if ecfg.closed_loop and policy.steering_frame == "road_wheel":
        report.closed_loop = closed_loop(
            policy,
            ecfg.tracks,
            ecfg.closed_loop_km,
            ecfg.seed,
            control_hz_of(config),
        )
    elif ecfg.closed_loop:
        angles = (
            f"{frame} angles"
            if frame != CURVATURE
            else (
                f"curvature, driven as {policy.vehicle.name} by {policy.steering_frame} angles"
                if policy.vehicle
                else "curvature of several cars (--vehicle names the target)"
            )
        )
        report.closed_loop_skipped = (
            f"the model predicts {angles}; the simulator steers road wheels"
        )
    report.made_from, report.extra = identity, dict(extra or {})
    report = EvalReport.from_dict(report.to_dict())  # as JSON holds it (nulls, lists)
    write_json(out, report.to_dict())
    return report
