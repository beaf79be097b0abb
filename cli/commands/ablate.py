"""`atn-data ablate`: the paper's Table 1, trained and evaluated in one command."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from atn_model.config import PRESETS, ROW_KEYS, AblateConfig, AblatePreset, TrainConfig
from cli.common import bars, console
from cli.options import (
    LoaderWorkersOption,
    SamplesPerEpochOption,
    TrainSeedOption,
    WindowsPerBatchOption,
)

# Epochs without a preset (PRESETS holds the presets' own): fewer than train's
# (TrainConfig.epochs), as ablate trains every row.
DEFAULT_EPOCHS = 3


def _preset_words(pre: AblatePreset) -> str:
    """A preset's settings in words, for --help."""
    return (
        f"rows {','.join(pre.rows)}, {pre.epochs} epochs of {pre.samples_per_epoch or 'all'} "
        f"windows, {pre.closed_loop_km:g} km closed loop per track, seeds "
        f"{','.join(str(s) for s in pre.seeds)}"
    )


def _log(line: str) -> None:
    console.print(line, highlight=False, markup=False, soft_wrap=True)


def _rows(value: str, every: tuple[str, ...]) -> tuple[str, ...]:
    """--rows as row keys: "all" is every row, in the table's order."""
    if value.strip() == "all":
        return every
    return tuple(r.strip() for r in value.split(",") if r.strip())


def _seeds(value: str) -> tuple[int, ...]:
    """--seeds as distinct integers."""
    try:
        seeds = tuple(int(x) for x in value.split(",") if x.strip())
    except ValueError:
        raise typer.BadParameter(
            f"{value!r} is not a list of integers", param_hint="--seeds"
        ) from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise typer.BadParameter(f"{value!r}: give distinct seeds", param_hint="--seeds")
    return seeds


# Each option's default is AblateConfig's or TrainConfig's own (atn_model.config: `--help` imports
# no torch); --epochs and --closed-loop-km are None, so that a --preset's values apply where they
# are not given.
def ablate_cmd(
    shards: Annotated[
        list[Path] | None,
        typer.Argument(
            help="Shards folders; each goes to the simulator or Comma column by its steering "
            "frame (road_wheel / steering_wheel). Or name them with --sim / --comma."
        ),
    ] = None,
    sim: Annotated[Path | None, typer.Option("--sim", help="Simulator (Udacity) shards.")] = None,
    comma: Annotated[Path | None, typer.Option("--comma", help="Comma.ai shards.")] = None,
    val: Annotated[
        Path | None,
        typer.Option(
            "--val",
            help="Validation shards (simulator drives on other roads of the test kinds, all "
            "in test: the sample's *-val-*): each simulator row is also scored on them, closed "
            "loop on validation roads (seed + 500), in the table's Validation section.",
        ),
    ] = AblateConfig.val,
    val_closed_loop_km: Annotated[
        float | None,
        typer.Option(
            "--val-closed-loop-km",
            help="Closed loop on the validation roads, km per track (0: offline only).  "
            "[default: --closed-loop-km]",
        ),
    ] = AblateConfig.val_closed_loop_km,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Folder for runs and the table.")
    ] = AblateConfig.out,
    preset: Annotated[
        str | None,
        typer.Option(
            "--preset",
            help=f"benchmark: {_preset_words(PRESETS['benchmark'])} (for `sample --preset "
            "benchmark` data). Options given explicitly win.",
        ),
    ] = None,
    epochs: Annotated[
        int | None,
        typer.Option("--epochs", "-e", help=f"Epochs per network.  [default: {DEFAULT_EPOCHS}]"),
    ] = None,
    samples_per_epoch: SamplesPerEpochOption = None,
    batch_size: WindowsPerBatchOption = TrainConfig.batch_size,
    rows: Annotated[
        str | None,
        typer.Option(
            "--rows",
            help=f"all, or a comma-separated subset of: {', '.join(ROW_KEYS)}.  [default: all]",
        ),
    ] = None,
    pretrained_vgg: Annotated[
        Path | None, typer.Option("--pretrained-vgg", help="ImageNet VGG16-BN (safetensors).")
    ] = None,
    pretrained_resnet: Annotated[
        Path | None, typer.Option("--pretrained-resnet", help="ImageNet ResNet-18 (safetensors).")
    ] = None,
    prev_steering: Annotated[
        str, typer.Option("--prev-steering", help="Training: model | teacher.")
    ] = TrainConfig.prev_steering,
    closed_loop_km: Annotated[
        float | None,
        typer.Option(
            "--closed-loop-km",
            help=f"Simulator distance per track (km).  [default: {AblateConfig.closed_loop_km:g}]",
        ),
    ] = None,
    side_cameras: Annotated[
        float | None,
        typer.Option(
            "--side-cameras",
            metavar="DEG",
            help="As train --side-cameras, for every row on shards with side cameras (default: "
            "train's default; 0 disables).",
        ),
    ] = TrainConfig.side_cameras_deg,
    flow_raw: Annotated[
        bool,
        typer.Option(
            "--flow-raw",
            help="ATN rows get the paper's raw flow, not median-subtracted (see train --help).",
        ),
    ] = False,
    init_from: Annotated[
        Path | None,
        typer.Option(
            "--init-from",
            help="Run whose weights every ATN row starts from: `atn-data pretrain`'s SegNet "
            "and backbone (as train --init-from). NVIDIA starts from scratch.",
        ),
    ] = AblateConfig.init_from,
    freeze_segnet: Annotated[
        bool,
        typer.Option(
            "--freeze-segnet",
            help="ATN rows with segmentation keep --init-from's SegNet as loaded (as train "
            "--freeze-segnet).",
        ),
    ] = AblateConfig.freeze_segnet,
    seg_mix: Annotated[
        Path | None,
        typer.Option(
            "--seg-mix",
            metavar="SET",
            help="ATN rows with segmentation mix this segmentation set's frames (or a pretrain "
            "run's) into every step (as train --seg-mix). Not with --freeze-segnet.",
        ),
    ] = AblateConfig.seg_mix,
    seg_mix_weight: Annotated[
        float,
        typer.Option("--seg-mix-weight", help="As train --seg-mix-weight."),
    ] = TrainConfig.seg_mix_weight,
    seg_mix_batch: Annotated[
        int, typer.Option("--seg-mix-batch", help="As train --seg-mix-batch.")
    ] = TrainConfig.seg_mix_batch,
    workers: LoaderWorkersOption = TrainConfig.workers,
    seed: TrainSeedOption = TrainConfig.seed,
    seeds: Annotated[
        str | None,
        typer.Option(
            "--seeds",
            help="Comma-separated seeds: one ablation per seed in OUT/seed-N, and the table "
            "of mean±sd over them in OUT (overrides --seed).",
        ),
    ] = None,
) -> None:
    """Train and evaluate the paper's rows and write Table 1 (table.md, table.json).

    Rows: NVIDIA; ATN without segmentation, LSTM, optical flow, kinematics; ATN with base, VGG
    and ResNet backbones. Simulator column: RMSE / MCE train and test, closed-loop failures per
    10 km on desert / suburb / mountain. Comma column: RMSE / MCE train and test, failures per
    10 km by the recorded-data rule. Completed rows are reused when re-run.

    Example: atn-data ablate --sim sim-shards --comma comma-shards --epochs 3 --out ablation
    Example: atn-data ablate --preset benchmark --sim bench/shards-sim --out bench/table
    Example: atn-data pretrain --out pre && atn-data ablate --sim shards --init-from pre
    Example: atn-data ablate --sim shards --init-from pre --seg-mix pre --out abl-mix
    Example: atn-data ablate --preset benchmark --sim bench/shards-sim --val bench/shards-val
    """
    from atn_model import cpu_memory, seed_table
    from atn_model.ablate import ablate_seeds, column_of, markdown
    from atn_model.table import SeedTable

    if preset is not None and preset not in PRESETS:
        raise typer.BadParameter(f"one of {', '.join(PRESETS)}", param_hint="--preset")
    pre = PRESETS.get(preset) if preset else None
    if epochs is None:
        epochs = pre.epochs if pre else DEFAULT_EPOCHS
    if samples_per_epoch is None and pre:
        samples_per_epoch = pre.samples_per_epoch
    if closed_loop_km is None:
        closed_loop_km = pre.closed_loop_km if pre else AblateConfig.closed_loop_km
    row_keys = _rows(rows, ROW_KEYS) if rows else (pre.rows if pre else ROW_KEYS)
    seed_list = _seeds(seeds) if seeds else (pre.seeds if pre else (seed,))

    for s in shards or []:
        if column_of(s) == "sim":
            sim = sim or s
        else:
            comma = comma or s
    try:
        tcfg = TrainConfig(
            epochs=epochs,
            batch_size=batch_size,
            samples_per_epoch=samples_per_epoch,
            prev_steering=prev_steering,
            workers=workers,
            seed=seed,
            side_cameras_deg=side_cameras,
            seg_mix_weight=seg_mix_weight,
            seg_mix_batch=seg_mix_batch,
        )
        acfg = AblateConfig(
            sim=sim,
            comma=comma,
            out=out,
            rows=row_keys,
            train=tcfg,
            pretrained={
                "vgg": str(pretrained_vgg) if pretrained_vgg else None,
                "resnet": str(pretrained_resnet) if pretrained_resnet else None,
            },
            closed_loop_km=closed_loop_km,
            eval_workers=workers,
            flow_stabilise=not flow_raw,
            init_from=str(init_from) if init_from else None,
            freeze_segnet=freeze_segnet,
            seg_mix=str(seg_mix) if seg_mix else None,
            val=val,
            val_closed_loop_km=val_closed_loop_km,
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    cpu_memory.keep_freed_memory()  # for the process, which only trains from here on
    with bars() as shown:
        table = ablate_seeds(acfg, seed_list, progress=shown, log=_log)
    text = seed_table.markdown(table) if isinstance(table, SeedTable) else markdown(table)
    console.print(text, highlight=False, markup=False, soft_wrap=True)
    console.print(f"wrote {out}/table.md and {out}/table.json", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("ablate")(ablate_cmd)
