"""`atn-data train`: train the ATN or the NVIDIA baseline on curated shards."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from atn_data.errors import BadInputError, OutputError
from atn_data.run_folder import RunFolder
from atn_data.safe_write import prepare_output_folder
from atn_model.config import DEFAULT_SIDE_CAMERAS_DEG, ModelConfig, TrainConfig
from cli.common import bars, console
from cli.options import (
    DeviceOption,
    LearningRateOption,
    LoaderWorkersOption,
    RunOutOption,
    SamplesPerEpochOption,
    TrainSeedOption,
    WindowsPerBatchOption,
)


def _log(line: str) -> None:
    console.print(line, highlight=False, markup=False, soft_wrap=True)


# Each option's default is ModelConfig's or TrainConfig's own. The --no-* switches are off (each
# part on, as ModelConfig builds it); --pretrained and --init-from: None, no file.
def train_cmd(
    shards: Annotated[Path, typer.Argument(help="Curated shards folder (atn-data curate --out).")],
    out: RunOutOption,
    model: Annotated[
        str, typer.Option("--model", help="atn | nvidia (PilotNet).")
    ] = ModelConfig.model,
    epochs: Annotated[
        int, typer.Option("--epochs", "-e", help="Epochs to train.")
    ] = TrainConfig.epochs,
    backbone: Annotated[
        str, typer.Option("--backbone", help="ATN's CNN: base (PilotNet's) | vgg | resnet.")
    ] = ModelConfig.backbone,
    flow: Annotated[
        str, typer.Option("--flow", help="dis (OpenCV, from the reader) | learned (FlowNetS).")
    ] = ModelConfig.flow,
    flow_stabilise: Annotated[
        bool,
        typer.Option(
            "--flow-stabilise/--flow-raw",
            help="Subtract each flow map's median (the car's own turning) before the CNN, so "
            "the model cannot copy the turn it is in; --flow-raw is the paper's flow.",
        ),
    ] = ModelConfig.flow_stabilise,
    no_seg: Annotated[bool, typer.Option("--no-seg", help="ATN without segmentation.")] = False,
    no_lstm: Annotated[bool, typer.Option("--no-lstm", help="ATN without the LSTM.")] = False,
    no_flow: Annotated[bool, typer.Option("--no-flow", help="ATN without optical flow.")] = False,
    no_kinematics: Annotated[
        bool, typer.Option("--no-kinematics", help="ATN without kinematics and prev steering.")
    ] = False,
    no_prev_steering: Annotated[
        bool,
        typer.Option(
            "--no-prev-steering",
            help="ATN without the previous steering input (kept: the other kinematics).",
        ),
    ] = False,
    window: Annotated[
        int, typer.Option("--window", help="LSTM window w (frames).")
    ] = ModelConfig.window,
    batch_size: WindowsPerBatchOption = TrainConfig.batch_size,
    run_length: Annotated[
        int,
        typer.Option(
            "--run-length",
            help="Consecutive windows per run: a batch is batch-size / run-length runs, the "
            "frames windows share read and encoded once; 1: every window on its own.",
        ),
    ] = TrainConfig.run_length,
    lr: LearningRateOption = TrainConfig.lr,
    seg_weight: Annotated[
        float, typer.Option("--seg-weight", help="Weight of segmentation cross-entropy.")
    ] = TrainConfig.seg_weight,
    flow_weight: Annotated[
        float, typer.Option("--flow-weight", help="Weight of learned flow's error vs DIS.")
    ] = TrainConfig.flow_weight,
    prev_steering: Annotated[
        str,
        typer.Option(
            "--prev-steering",
            help="Previous-steering input in training: model (own predictions) | teacher "
            "(the human's). Evaluation always uses the model's own.",
        ),
    ] = TrainConfig.prev_steering,
    samples_per_epoch: SamplesPerEpochOption = TrainConfig.samples_per_epoch,
    augment: Annotated[
        bool, typer.Option("--augment/--no-augment", help="Flip and brightness at load time.")
    ] = TrainConfig.augment,
    workers: LoaderWorkersOption = TrainConfig.workers,
    device: DeviceOption = TrainConfig.device,
    pretrained: Annotated[
        Path | None,
        typer.Option("--pretrained", help="ImageNet weights (safetensors, torchvision names)."),
    ] = None,
    init_from: Annotated[
        Path | None, typer.Option("--init-from", help="Start from a run's weights where they fit.")
    ] = None,
    freeze_segnet: Annotated[
        bool,
        typer.Option(
            "--freeze-segnet",
            help="Keep SegNet as --init-from loaded it (e.g. atn-data pretrain's), so "
            "fine-tuning on one track's labels does not erase the classes that track lacks.",
        ),
    ] = TrainConfig.freeze_segnet,
    seg_mix: Annotated[
        Path | None,
        typer.Option(
            "--seg-mix",
            metavar="SET",
            help="Mix a segmentation set's frames into every step (segmentation-set.zip, or "
            "an atn-data pretrain run holding one), so SegNet keeps the classes the shards "
            "lack while it fine-tunes. Not with --freeze-segnet.",
        ),
    ] = None,
    seg_mix_weight: Annotated[
        float,
        typer.Option(
            "--seg-mix-weight",
            help="Weight of the mixed frames' cross-entropy in the loss (beside --seg-weight "
            "on the shards' labels); 0 draws none.",
        ),
    ] = TrainConfig.seg_mix_weight,
    seg_mix_batch: Annotated[
        int, typer.Option("--seg-mix-batch", help="Mixed segmentation frames per step.")
    ] = TrainConfig.seg_mix_batch,
    side_cameras: Annotated[
        float | None,
        typer.Option(
            "--side-cameras",
            metavar="DEG",
            help="Train on the left/right cameras too, labelled steering +DEG / -DEG so the "
            "model learns to recover from drifting. Default: "
            f"{DEFAULT_SIDE_CAMERAS_DEG:g} road-wheel deg (times the steer ratio for "
            "steering-wheel angles) for shards with side cameras, else off; 0 disables.",
        ),
    ] = TrainConfig.side_cameras_deg,
    side_offset_m: Annotated[
        float | None,
        typer.Option(
            "--side-offset-m",
            help="Side cameras' lateral mount (m), to shift the curb-distance input of side "
            "views. Default: known for the built-in simulator (0.8), else that input is masked.",
        ),
    ] = TrainConfig.side_offset_m,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the run in --out.")] = False,
    seed: TrainSeedOption = TrainConfig.seed,
) -> None:
    """Train the Auxiliary Task Network or NVIDIA's PilotNet on curated shards.

    Adam (lr 1e-3, betas 0.9/0.999), learning rate halved on a validation plateau; MSE on
    steering plus cross-entropy on segmentation where labels exist; flip and HSV brightness
    at load time; windows drawn by the manifest's repeat weights; on shards with side
    cameras, those too with a steering correction (--side-cameras). Writes RUN/config.json,
    model.safetensors, last.safetensors (for --resume), metrics.json and train.rrd.
    Under torchrun it trains with DistributedDataParallel (gloo on CPU, nccl on GPU).

    Example: atn-data train shards --model atn --backbone resnet --no-flow --epochs 10 --out run
    Example: atn-data train shards --init-from pre --seg-mix pre --out run
    """
    from atn_model import cpu_memory
    from atn_model.train import train  # torch: only when training

    try:
        mcfg = ModelConfig(
            model=model,
            seg=not no_seg,
            lstm=not no_lstm,
            flow="none" if no_flow else flow,
            flow_stabilise=flow_stabilise,
            kinematics=not no_kinematics,
            prev_steering_input=not no_prev_steering,
            backbone=backbone,
            window=window,
        )
        tcfg = TrainConfig(
            epochs=epochs,
            batch_size=batch_size,
            run_length=run_length,
            lr=lr,
            seg_weight=seg_weight,
            flow_weight=flow_weight,
            prev_steering=prev_steering,
            samples_per_epoch=samples_per_epoch,
            augment=augment,
            workers=workers,
            seed=seed,
            device=device,
            pretrained=str(pretrained) if pretrained else None,
            init_from=str(init_from) if init_from else None,
            freeze_segnet=freeze_segnet,
            seg_mix=str(seg_mix) if seg_mix else None,
            seg_mix_weight=seg_mix_weight,
            seg_mix_batch=seg_mix_batch,
            side_cameras_deg=side_cameras,
            side_offset_m=side_offset_m,
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    created = not out.exists()
    prepare_output_folder(out)
    cpu_memory.keep_freed_memory()  # for the process, which only trains from here on
    try:
        with bars() as shown:
            result = train(shards, out, mcfg, tcfg, resume=resume, progress=shown, log=_log)
    except OutputError:
        _drop_unstarted(out, created)
        raise
    except BadInputError:
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # refused before training wrote anything: no folder left behind
        raise
    if result.main and result.history:
        console.print(f"wrote {result.run}/model.safetensors ({result.params:,} parameters)")


def _drop_unstarted(run: Path, created: bool) -> None:
    """A run that could not write its first checkpoint leaves no config.json behind (and no
    folder, when this command made it)."""
    folder = RunFolder(run)
    if folder.started():
        return
    folder.config.unlink(missing_ok=True)
    if created and run.is_dir() and not any(run.iterdir()):
        run.rmdir()


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
