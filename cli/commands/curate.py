"""`atn-data curate`: recordings to filtered, split, balanced training shards."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from atn_data.curate.config import CurateConfig, TagConfig
from atn_data.errors import NoUsableInputError

if TYPE_CHECKING:
    from atn_data.curate.pipeline import Executor
from cli.common import (
    BAD_INPUT,
    State,
    bars,
    console,
    err_console,
    report_error,
    warn,
)
from cli.options import ExecutorOption, RayAddressOption, check_executor


def _patterns(values: list[str] | None) -> tuple[str, ...]:
    return tuple(p.strip() for v in values or [] for p in v.split(",") if p.strip())


# Each option's default is CurateConfig's own (--test-clips: None, as its empty tuple).
def curate_cmd(
    inputs: Annotated[list[Path], typer.Argument(help="MCAP recordings or folders of them.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder for the shards.")],
    min_speed: Annotated[
        float, typer.Option("--min-speed", help="Jam: slower than this (mph) ...")
    ] = CurateConfig.min_speed_mph,
    min_segment_s: Annotated[
        float, typer.Option("--min-segment-s", help="... for at least this long (s); also night.")
    ] = CurateConfig.min_segment_s,
    night_threshold: Annotated[
        float, typer.Option("--night-threshold", help="Night: mean luma (0-255) below this.")
    ] = CurateConfig.night_threshold,
    max_steer_deg: Annotated[
        float, typer.Option("--max-steer-deg", help="Invalid: |steering| above this (deg).")
    ] = CurateConfig.max_steer_deg,
    balance: Annotated[
        str,
        typer.Option(
            "--balance",
            help="paper (x10 >10 deg, x5 >5 deg) | bins (each occupied steering bin of 21 the "
            "same total weight) | none.",
        ),
    ] = CurateConfig.balance,
    test_fraction: Annotated[
        float, typer.Option("--test-fraction", help="Share of kept frames for test.")
    ] = CurateConfig.test_fraction,
    split_by: Annotated[
        str, typer.Option("--split-by", help="clip (whole clips) | time (30 s blocks).")
    ] = CurateConfig.split_by,
    test_clips: Annotated[
        list[str] | None,
        typer.Option(
            "--test-clips",
            help="Clips matching this glob go to test, the rest to train (repeat or comma-"
            "separate; overrides --test-fraction).",
        ),
    ] = None,
    shard_frames: Annotated[
        int, typer.Option("--shard-frames", help="Frames per shard.")
    ] = CurateConfig.shard_frames,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the split.")] = CurateConfig.seed,
    side_cameras: Annotated[
        bool,
        typer.Option(
            "--side-cameras/--no-side-cameras",
            help="Carry the left and right cameras where recordings have them (train "
            "--side-cameras uses them; about 3x the shard bytes).",
        ),
    ] = CurateConfig.side_cameras,
    tag_curve_kappa: Annotated[
        float,
        typer.Option(
            "--tag-curve-kappa",
            help="Tags: a curve where |path curvature| (1/m; yaw rate / speed, else steering) "
            "exceeds this, straight below.",
        ),
    ] = TagConfig.curve_kappa,
    tag_smooth_s: Annotated[
        float, typer.Option("--tag-smooth-s", help="Tags: curvature smoothed over this (s).")
    ] = TagConfig.smooth_s,
    tag_lane_shift_m: Annotated[
        float,
        typer.Option(
            "--tag-lane-shift-m",
            help="Tags: a lane change (a yaw-rate S whose turns cancel) moves the car at least "
            "this far sideways (m).",
        ),
    ] = TagConfig.lane_min_shift_m,
    tag_stop_speed: Annotated[
        float, typer.Option("--tag-stop-speed", help="Tags: stopped below this speed (m/s).")
    ] = TagConfig.stop_speed_mps,
    tag_start_speed: Annotated[
        float,
        typer.Option("--tag-start-speed", help="Tags: a start ends at this speed (m/s)."),
    ] = TagConfig.start_speed_mps,
    tag_hard_brake: Annotated[
        float,
        typer.Option("--tag-hard-brake", help="Tags: hard braking at this deceleration (m/s^2)."),
    ] = TagConfig.hard_brake_mps2,
    steering_frame: Annotated[
        str,
        typer.Option(
            "--steering-frame",
            help="source (each recording's own angles; inputs must share one frame) | "
            "curvature (every car's angle as path curvature, 1/m, by its wheelbase and steer "
            "ratio from atn_data.vehicles: different cars curate together).",
        ),
    ] = CurateConfig.steering_frame,
    wheelbase_m: Annotated[
        float | None,
        typer.Option(
            "--wheelbase-m",
            help="Curvature: the wheelbase (m) of recordings whose car the vehicle table does "
            "not know (DonkeyCar, ROS 2, LeRobot).",
        ),
    ] = None,
    steer_ratio: Annotated[
        float | None,
        typer.Option(
            "--steer-ratio",
            help="Curvature: their steer ratio, for steering-wheel angles the recording does "
            "not give one for.",
        ),
    ] = None,
    # -- quality faults and near-duplicates (docs/curation.md)
    faults: Annotated[
        bool,
        typer.Option(
            "--faults/--no-faults",
            help="Drop frames with a quality fault (frozen camera, blur, exposure, blocked lens, "
            "steering stuck or spiking, signal gap); every fault is in report.json.",
        ),
    ] = CurateConfig.faults,
    frozen_change: Annotated[
        float,
        typer.Option(
            "--frozen-change",
            help="Frozen camera: mean |grey change| (0-255, 1/8 resolution) to the frame before "
            "at most this while the car moves.",
        ),
    ] = CurateConfig.frozen_change,
    blur_sharpness: Annotated[
        float,
        typer.Option(
            "--blur-sharpness", help="Blur: variance of the Laplacian (1/8 grey frame) below this."
        ),
    ] = CurateConfig.blur_sharpness,
    drop_blur: Annotated[
        bool,
        typer.Option(
            "--drop-blur",
            help="Drop blurred frames too (without it blur is only reported: the Laplacian's "
            "variance depends on the scene).",
        ),
    ] = CurateConfig.drop_blur,
    exposure_share: Annotated[
        float,
        typer.Option(
            "--exposure-share", help="Exposure: share of pixels at <= 5 or >= 250 above this."
        ),
    ] = CurateConfig.exposure_share,
    blocked_contrast: Annotated[
        float,
        typer.Option("--blocked-contrast", help="Blocked lens: std of grey levels below this."),
    ] = CurateConfig.blocked_contrast,
    stuck_turning_s: Annotated[
        float,
        typer.Option(
            "--stuck-turning-s",
            help="Steering stuck: unchanged this long (s) while |yaw rate| >= 5 deg/s ...",
        ),
    ] = CurateConfig.stuck_turning_s,
    stuck_moving_s: Annotated[
        float,
        typer.Option("--stuck-moving-s", help="... or this long (s) while the car moves."),
    ] = CurateConfig.stuck_moving_s,
    spike_dps: Annotated[
        float | None,
        typer.Option(
            "--spike-dps",
            help="Steering spike: rate above this (deg/s of the source's frame); default 2000 "
            "for steering_wheel, 150 for road_wheel.",
        ),
    ] = CurateConfig.spike_dps,
    signal_gap_s: Annotated[
        float,
        typer.Option(
            "--signal-gap-s", help="Signal gap: steering or kinematics pause longer than this (s)."
        ),
    ] = CurateConfig.signal_gap_s,
    twin_distance: Annotated[
        int,
        typer.Option(
            "--twin-distance",
            help="Near twins: perceptual hashes (64 bit) within this Hamming distance (0-12).",
        ),
    ] = CurateConfig.twin_distance,
    drop_test_twins: Annotated[
        bool,
        typer.Option(
            "--drop-test-twins", help="Drop test frames with a near twin in train (test_twin)."
        ),
    ] = CurateConfig.drop_test_twins,
    route_distance_m: Annotated[
        float,
        typer.Option(
            "--route-distance-m",
            help="Route overlap: a test frame within this many metres of train's positions "
            "(where recordings have /vehicle/position) ...",
        ),
    ] = CurateConfig.route_distance_m,
    route_share: Annotated[
        float,
        typer.Option(
            "--route-share", help="... flags a test clip with more than this share of such frames."
        ),
    ] = CurateConfig.route_share,
    overwrite: Annotated[
        bool,
        typer.Option(
            "--overwrite",
            help="Replace an earlier result in --out made from other inputs or options "
            "(without it, curate refuses: exit 2).",
        ),
    ] = False,
    executor: ExecutorOption = "local",
    ray_address: RayAddressOption = None,
) -> None:
    """Curate recordings into filtered, split, balanced training shards.

    Drops jam, night and invalid stretches and frames with quality faults (each reported),
    lists test frames with a near-duplicate in train (--drop-test-twins drops them), splits
    train/test by clip or time block, balances steering with repeat weights, and writes
    sharded MCAP, manifest.parquet, report.json, report.html and summary.txt. Side cameras
    (Udacity's left and right) are carried along for `atn-data train --side-cameras` unless
    --no-side-cameras.

    Every kept frame is tagged (manifest columns tag_*, hours in report.json): curve_left,
    curve_right, straight, lane_change, stop, start, hard_brake; `atn-data query` selects by
    them. The other tag thresholds are in report.json's tags.thresholds.

    A recording with no speed at all (most DonkeyCar tubs) is curated with the speed filters
    (jam, no kinematics) off, said in one warning and in report.json.

    Bad inputs are reported one line each (exit code 2) and the others are still curated.
    An --out folder holding a result of other inputs or options is kept unless --overwrite;
    the same inputs and options again are curated again (the recordings may have changed).

    Example: atn-data curate rec/ --out shards --min-speed 10 --test-clips '*-test-*'

    Recordings of different cars (Comma's wheel angles, the simulator's road-wheel angles)
    curate together with --steering-frame curvature; a recording of an unknown car is one
    error line unless --wheelbase-m names its wheelbase.

    On a Ray cluster (--executor ray), one task per recording scan and one per shard; --out
    must be a folder every node sees.
    """
    from atn_data.curate import curate  # polars, OpenCV: only when curating
    from atn_data.curate.report import speed_warning

    try:
        cfg = CurateConfig(
            min_speed_mph=min_speed,
            night_threshold=night_threshold,
            min_segment_s=min_segment_s,
            max_steer_deg=max_steer_deg,
            balance=balance,
            test_fraction=test_fraction,
            split_by=split_by,
            test_clips=_patterns(test_clips),
            shard_frames=shard_frames,
            seed=seed,
            side_cameras=side_cameras,
            tags=TagConfig(
                curve_kappa=tag_curve_kappa,
                smooth_s=tag_smooth_s,
                lane_min_shift_m=tag_lane_shift_m,
                stop_speed_mps=tag_stop_speed,
                start_speed_mps=tag_start_speed,
                hard_brake_mps2=tag_hard_brake,
            ),
            steering_frame=steering_frame,
            wheelbase_m=wheelbase_m,
            steer_ratio=steer_ratio,
            faults=faults,
            frozen_change=frozen_change,
            blur_sharpness=blur_sharpness,
            drop_blur=drop_blur,
            exposure_share=exposure_share,
            blocked_contrast=blocked_contrast,
            stuck_turning_s=stuck_turning_s,
            stuck_moving_s=stuck_moving_s,
            spike_dps=spike_dps,
            signal_gap_s=signal_gap_s,
            twin_distance=twin_distance,
            drop_test_twins=drop_test_twins,
            route_distance_m=route_distance_m,
            route_share=route_share,
        )
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    check_executor(executor, ray_address)
    try:
        with _executor(executor, ray_address) as run, bars() as shown:
            result = curate(inputs, out, cfg, shown, overwrite=overwrite, executor=run)
    except NoUsableInputError as exc:
        for err in exc.errors:
            report_error(err)
        raise
    for err in result.errors:
        report_error(err)
    console.print(result.summary.rstrip(), highlight=False, markup=False, soft_wrap=True)
    console.print(
        f"wrote {out}/manifest.parquet, report.json, report.html, summary.txt", highlight=False
    )
    for line in [speed_warning(result.report), *dropped_whole(result.report)]:
        if line:
            warn(line)
    if result.errors:
        raise typer.Exit(BAD_INPUT)


@contextmanager
def _executor(name: str, address: str | None) -> Iterator[Executor | None]:
    """None (curate's own, local) or a RayExecutor inside a Ray session."""
    if name != "ray":
        yield None
        return
    from atn_data.ray_exec import RayExecutor, ray_session

    with ray_session(address) as session:
        if not State.quiet:
            err_console.print(session.describe(), highlight=False, soft_wrap=True)
        yield RayExecutor()


def dropped_whole(report: dict) -> list[str]:
    """One line per input none of whose frames was kept, with the reasons, so a clip lost to
    unreadable frames is said on the terminal and not only in report.json."""
    lines = []
    for inp in report["inputs"]:
        if inp["frames"] and not inp["kept_frames"]:
            why: dict[str, int] = {}
            for st in report["dropped"]:
                if st["clip"] == inp["clip"]:
                    why[st["reason"]] = why.get(st["reason"], 0) + st["frames"]
            reasons = ", ".join(f"{r} {n}" for r, n in sorted(why.items()) if n) or "filters"
            lines.append(f"{inp['path']}: all {inp['frames']} frames dropped ({reasons})")
    return lines


def register(app: typer.Typer) -> None:
    app.command("curate")(curate_cmd)
