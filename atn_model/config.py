"""Model, training, evaluation, pretraining and ablation configurations: plain dataclasses,
stored as JSON next to the weights so a run folder says exactly what was built and how it was
trained. They import only the standard library and the `schemas` ground floor, so the CLI reads
its options' defaults from them without loading torch (`atn-data ... --help`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

from schemas.constants import (
    KINEMATICS_INPUTS,
    SEGMENTATION_SET_FRAMES,
    SEGMENTATION_SET_HELDOUT_PER_KIND,
)
from schemas.measures import FAILURE_DEVIATION_DEG, FAILURE_RUN

Backbone = Literal["base", "vgg", "resnet"]
Flow = Literal["dis", "learned", "none"]
PrevSteering = Literal["teacher", "model"]

# The fixed scale that maps each of the window reader's kinematics columns (KINEMATICS_INPUTS,
# in its order) to about [-1, 1] (the paper's Table 2 ranges).
KINEMATICS_SCALE = (5.0, 27.0, 45.0, 2.0)
PREV_STEERING_SCALE_DEG = 45.0
# Per frame: 4 values + 4 presence masks + previous steering + its mask.
KINEMATICS_DIM = 2 * len(KINEMATICS_INPUTS) + 2


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(allowed)}, not {value!r}")


@dataclass
class ModelConfig:
    """What network to build. `model="nvidia"` is PilotNet; the switches apply to `atn`."""

    model: Literal["atn", "nvidia"] = "atn"
    seg: bool = True
    lstm: bool = True
    flow: Flow = "dis"
    kinematics: bool = True
    backbone: Backbone = "base"
    window: int = 3
    # Preprocessing: crop sky and hood from the 160x320 camera, resize as PilotNet does.
    crop_top: int = 60
    crop_bottom: int = 25
    input_height: int = 66
    input_width: int = 200
    seg_width: int = 8
    # SegNet and FlowNet run at this fraction of the input size (their outputs are upsampled
    # back): narrow convolutions at full size are what makes a CPU slow.
    seg_scale: float = 0.5
    flow_width: int = 16
    flow_net_scale: float = 0.5
    # Fraction of the input size the backbone sees; None: 0.5 for vgg (no early stride), else 1.
    backbone_scale: float | None = None
    lstm_hidden: int = 128
    head: tuple[int, ...] = (256, 128, 64)
    dropout: float = 0.1
    max_steer_deg: float = 90.0
    # Output resolution: the head's pre-activation is in units of this many degrees (PilotNet's
    # linear output; inside the ATN's tanh, so small angles are as fine as the baseline's).
    steer_scale_deg: float = 10.0
    # How kinematics and previous steering are scaled is fitted to the data, not chosen:
    # `atn_model.normalisation.Normalisation`, saved beside this config in the run record.
    flow_scale_px: float = 4.0
    # Subtract each flow map's median (u, v) before the CNN sees it: the car's own turning shows
    # as a near-uniform sideways shift, and a network that reads it copies the turn it is in
    # (in closed loop, any drift grows into a spin-out). False is the paper's raw flow and what
    # runs written before this option hold (`atn_data.compat`).
    flow_stabilise: bool = True
    # The previous steering angle as an input beside the kinematics (the paper's). False hides
    # it: at evaluation it is the model's own earlier output, so an early error is fed back.
    prev_steering_input: bool = True

    def __post_init__(self) -> None:
        self.head = tuple(self.head)
        _choice("model", self.model, ("atn", "nvidia"))
        _choice("backbone", self.backbone, ("base", "vgg", "resnet"))
        _choice("flow", self.flow, ("dis", "learned", "none"))
        if self.model == "nvidia":
            # PilotNet is the baseline: one image in, one angle out, nothing auxiliary.
            self.seg, self.lstm, self.flow, self.kinematics = False, False, "none", False
            self.backbone, self.window = "base", 1
        if self.window < 1:
            raise ValueError("window must be >= 1")

    @property
    def backbone_input_scale(self) -> float:
        if self.backbone_scale is not None:
            return self.backbone_scale
        return 0.5 if self.backbone == "vgg" else 1.0

    @property
    def uses_dis_flow(self) -> bool:
        return self.model == "atn" and self.flow == "dis"

    @property
    def data_window(self) -> int:
        """Frames the window reader must deliver: learned flow needs the frame before the first."""
        return self.window + (1 if self.flow == "learned" else 0)

    def describe(self) -> str:
        """Short human name of the configuration, as the ablation table rows name it."""
        if self.model == "nvidia":
            return "nvidia"
        off = [
            n
            for n, on in (("seg", self.seg), ("lstm", self.lstm), ("kin", self.kinematics))
            if not on
        ]
        if self.flow == "none":
            off.append("flow")
        if self.kinematics and not self.prev_steering_input:
            off.append("prev")
        name = f"atn-{self.backbone}"
        if self.flow == "learned":
            name += "-flownet"
        return name + "".join(f"-no-{o}" for o in off)


# Side-camera correction used when training asks for the default: road-wheel degrees for a
# camera 0.8 m beside the centre one (docs/interfaces.md, "Training run", says why this value).
DEFAULT_SIDE_CAMERAS_DEG = 2.0


@dataclass
class TrainConfig:
    """How to train: the paper's optimiser and schedule, our batch and epoch sizes."""

    epochs: int = 5
    batch_size: int = 16
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    plateau_factor: float = 0.5
    plateau_patience: int = 1
    seg_weight: float = 0.5
    flow_weight: float = 0.1
    steer_norm_deg: float = 10.0
    prev_steering: PrevSteering = "model"
    kinematics_dropout: float = 0.05
    samples_per_epoch: int | None = None
    # Windows per run: a batch is batch_size / run_length runs of consecutive windows of one
    # segment, so the frames windows share are read, flowed and encoded once (w = 3, batch 16:
    # 20 frames instead of 48). 1: every window on its own (runs written before this option).
    # Models of one-frame windows (PilotNet) share no frames and always take single windows.
    run_length: int = 8
    val_fraction: float = 0.1
    val_max_windows: int = 256  # evenly spaced subset of the hold-out scored each epoch
    augment: bool = True
    workers: int = 0
    seed: int = 0
    device: str = "auto"
    pretrained: str | None = None
    init_from: str | None = None
    # SegNet's weights (and batch-norm statistics) held as loaded: a SegNet pretrained on varied
    # scenery (`atn-data pretrain`) keeps the classes the training track lacks (buildings),
    # which fine-tuning on that track's labels alone erases.
    freeze_segnet: bool = False
    # A segmentation set (`atn-data pretrain`'s, or a run folder holding one) whose training
    # frames are mixed into every step, so a fine-tuned SegNet keeps the classes the shards lack
    # while it learns their scenery: `seg_mix_batch` frames a step, their cross-entropy weighted
    # `seg_mix_weight` in the loss (0: none drawn). None: off.
    seg_mix: str | None = None
    seg_mix_weight: float = 0.5
    seg_mix_batch: int = 8
    rrd_frames: int = 4
    # Side cameras (NVIDIA's recovery data): each training window is read from the front, left
    # or right camera, the side ones labelled steering +/- this correction (degrees, in the
    # shards' steering frame). None: the default for shards that carry side cameras
    # (`atn_model.train.side_cameras`), else 0; 0 disables. Training resolves it and
    # config.json records the value used.
    side_cameras_deg: float | None = None
    # Lateral mount of the side cameras (m), to shift the curb-distance input of side views;
    # None: known from the shards (the built-in simulator's) or else that input is masked.
    side_offset_m: float | None = None

    def __post_init__(self) -> None:
        self.betas = tuple(self.betas)
        _choice("prev-steering", self.prev_steering, ("model", "teacher"))
        if self.epochs < 0 or self.batch_size < 1:
            raise ValueError("epochs must be >= 0 and batch size >= 1")
        if self.run_length < 1:
            raise ValueError("run length must be >= 1 (1: windows on their own)")
        if self.side_cameras_deg is not None and not self.side_cameras_deg >= 0:
            raise ValueError("side-cameras must be >= 0 degrees (0 disables)")
        if self.side_offset_m is not None and not self.side_offset_m > 0:
            raise ValueError("side-offset-m must be > 0")
        if not self.seg_mix_weight >= 0 or self.seg_mix_batch < 1:
            raise ValueError("seg-mix-weight must be >= 0 and seg-mix-batch >= 1")


# The built-in simulator's tracks evaluation drives in closed loop, in Table 1's order.
SIM_TRACKS = ("desert", "suburb", "mountain")


@dataclass
class EvalConfig:
    """How to score a run (`atn_model.evaluate`)."""

    split: str = "test"
    batch_size: int = 64
    workers: int = 0
    failure_run: int = FAILURE_RUN
    failure_deviation_deg: float = FAILURE_DEVIATION_DEG
    closed_loop: bool = True
    closed_loop_km: float = 1.0
    tracks: tuple[str, ...] = SIM_TRACKS
    seed: int = 0
    log_predictions: bool = True
    device: str = "auto"  # as train: CUDA when present, else CPU
    reliance: bool = False  # score again with each input knocked out (one pass per input)
    segmentation_frames: int = 120  # labelled frames per track for the segmentation scores
    by: tuple[str, ...] = ()  # also report the recorded metrics per group: "tag" (scenario tags)


@dataclass
class PretrainConfig:
    """How to pretrain (`atn_model.pretrain`; the set's size matters only when it is rendered
    there)."""

    epochs: int = 6
    batch_size: int = 32
    lr: float = 1e-3
    betas: tuple[float, float] = (0.9, 0.999)
    backbone: bool = True  # also the backbone, with the region head
    region_weight: float = 0.5
    region_rows: int = 3
    seg_dropout: float = 0.5
    augment: bool = True  # flip and HSV brightness, as train's TrainAugment
    brightness_range: tuple[float, float] = (0.25, 1.25)
    frames: int = SEGMENTATION_SET_FRAMES
    heldout_per_kind: int = SEGMENTATION_SET_HELDOUT_PER_KIND
    set_seed: int = 0
    workers: int = 2  # render processes
    # Batches decoded (JPEG, DIS flow, augmentation) in this many processes beside training.
    loader_workers: int = 1
    # torch's threads while pretraining (0: leave torch's choice). One: on a shared 2-core
    # machine two OpenMP threads spin-wait against each other and every other process, and a
    # busy machine makes a step cost many times the CPU and wall time of one thread. The loader
    # process keeps the second core busy.
    threads: int = 1
    seed: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        self.betas = tuple(self.betas)
        self.brightness_range = tuple(self.brightness_range)
        if self.epochs < 1 or self.batch_size < 1:
            raise ValueError("epochs and batch size must be >= 1")
        if self.region_rows < 1:
            raise ValueError("region rows must be >= 1")
        if not 0.0 <= self.seg_dropout <= 1.0:
            raise ValueError("seg-dropout must be in [0, 1]")
        if self.loader_workers < 0 or self.threads < 0:
            raise ValueError("loader workers and threads must be >= 0")
        if self.frames < 1 or self.heldout_per_kind < 1:
            raise ValueError("frames and held-out frames per kind must be >= 1")


# -- the ablation (`atn_model.ablate`): Table 1's rows and how they are trained ----------------


@dataclass(frozen=True)
class Row:
    key: str
    name: str
    model: ModelConfig


ROWS = (
    Row("nvidia", "NVIDIA", ModelConfig(model="nvidia")),
    Row("no-seg", "ATN w/o Image Segmentation", ModelConfig(seg=False)),
    Row("no-lstm", "ATN w/o LSTM", ModelConfig(lstm=False)),
    Row("no-flow", "ATN w/o Optical Flow", ModelConfig(flow="none")),
    Row("no-kinematics", "ATN w/o Vehicle Kinematic", ModelConfig(kinematics=False)),
    Row("base", "ATN w/ base", ModelConfig(backbone="base")),
    Row("vgg", "ATN w/ VGG", ModelConfig(backbone="vgg")),
    Row("resnet", "ATN w/ Res", ModelConfig(backbone="resnet")),
)
ROW_KEYS = tuple(r.key for r in ROWS)


@dataclass
class AblateConfig:
    sim: Path | None = None
    comma: Path | None = None
    out: Path = Path("ablation")
    rows: tuple[str, ...] = ROW_KEYS
    train: TrainConfig = field(default_factory=TrainConfig)
    pretrained: dict[str, str | None] | None = None  # backbone -> ImageNet safetensors
    closed_loop_km: float = 1.0
    eval_workers: int = 0
    flow_stabilise: bool = True  # ATN rows with flow: median-subtracted (False: the paper's raw)
    # A run whose weights every ATN row starts from (`atn-data pretrain`'s SegNet and backbone,
    # as the paper pretrains SegNet before fine-tuning); None: from scratch.
    init_from: str | None = None
    freeze_segnet: bool = False  # ATN rows with SegNet keep init_from's SegNet as loaded
    # ATN rows with SegNet mix this segmentation set's frames into training (`TrainConfig`'s
    # seg_mix; its weight and batch are `train`'s).
    seg_mix: str | None = None
    # Validation shards (the sample's `*-val-*` drives): the simulator rows are also scored on
    # them, closed loop on validation roads; the table's Validation section.
    val: Path | None = None
    # Closed loop on the validation roads, km per track: None, as closed_loop_km; 0, none.
    val_closed_loop_km: float | None = None

    def __post_init__(self) -> None:
        unknown = set(self.rows) - set(ROW_KEYS)
        if unknown:
            raise ValueError(f"unknown rows {sorted(unknown)}; choose from {', '.join(ROW_KEYS)}")
        if self.freeze_segnet and not self.init_from:
            raise ValueError("--freeze-segnet needs --init-from (a SegNet to keep)")
        if self.val_closed_loop_km is not None and self.val_closed_loop_km < 0:
            raise ValueError("--val-closed-loop-km must be 0 (offline only) or more")


@dataclass(frozen=True)
class AblatePreset:
    """Named settings of `ablate --preset`: rows, training budget, closed loop, seeds."""

    rows: tuple[str, ...]
    epochs: int
    samples_per_epoch: int | None
    closed_loop_km: float
    seeds: tuple[int, ...]


# `sample --preset benchmark`'s data: NVIDIA and the full ATN over five seeds, 5 km of closed
# loop per track and seed (one failure is 2 per 10 km, 0.4 in the mean over the seeds).
PRESETS = {"benchmark": AblatePreset(("nvidia", "base"), 4, 2000, 5.0, (0, 1, 2, 3, 4))}


def to_dict(obj: Any) -> dict[str, Any]:
    """Dataclass to JSON-ready dict (tuples become lists)."""
    return asdict(obj)


def from_dict(cls: type, data: dict[str, Any]) -> Any:
    """Inverse of `to_dict`, ignoring keys this version does not know."""
    known = {f.name for f in fields(cls)}
    return cls(**{k: v for k, v in data.items() if k in known})


def model_config_of_run(data: dict[str, Any]) -> ModelConfig:
    """A run record's model section (`atn_data.run_folder.RunRecord.model`, older formats
    already upgraded by `atn_data.compat` to what they were trained with)."""
    return from_dict(ModelConfig, data)
