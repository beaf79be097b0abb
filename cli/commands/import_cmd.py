"""`atn-data import`: recordings of every registered format (`atn_data.importers.formats`), or
any folder tree of them, to one MCAP per clip."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from atn_data.errors import AtnDataError, OutputError
from atn_data.import_options import ImportOptions
from atn_data.importers import registry
from atn_data.safe_write import prepare_output_folder
from cli.common import (
    BAD_INPUT,
    NAME,
    NUMBER,
    State,
    console,
    err_console,
    progress,
    report_error,
    table,
    warn,
)
from cli.options import ExecutorOption, RayAddressOption, check_executor

if TYPE_CHECKING:  # the importers pull in h5py, OpenCV and mcap: only when importing
    from atn_data.importers import Discovery, ImportJob, ImportResult

# The options' defaults are ImportOptions' own (atn_data.import_options: no OpenCV at --help).


def _found(found: Discovery) -> None:
    """What the sources held, per kind, and what tree walks skipped and why (one line each)."""
    kinds = ", ".join(f"{n} {kind}" for kind, n in sorted(found.found().items()))
    console.print(f"found: {kinds or 'nothing to import'}", highlight=False, soft_wrap=True)
    from atn_data.layout import portable_name

    for why, n in sorted(found.skipped.items()):
        example = portable_name(str(found.examples.get(why)))  # a name that is not UTF-8: %XX
        console.print(f"skipped {n} {why} (e.g. {example})", highlight=False, soft_wrap=True)


def _summary(results: list[ImportResult], out: Path) -> None:
    """One row per clip; the output folder once below (each file is CLIP.mcap in it). Where
    the format column does not fit beside the clip ids (comma2k19's are 41 characters) at the
    terminal's width, one table per format, titled by it, instead."""
    numbers = ("frames", "messages", "skipped")
    widest = max(len(r.job.clip_id) for r in results)
    kinds = sorted({r.job.format for r in results})
    need = widest + max(map(len, kinds)) + sum(map(len, numbers)) + 3 * (2 + len(numbers))
    groups = (
        [(None, results)]
        if need <= console.width
        else [(kind, [r for r in results if r.job.format == kind]) for kind in kinds]
    )
    for kind, rows in groups:
        columns = [("clip", NAME), *([("format", NAME)] if kind is None else [])]
        shown = table(*columns, *((c, NUMBER) for c in numbers), title=kind)
        for r in rows:
            skipped = sum(r.skipped.values())
            status = "up to date" if r.up_to_date else str(r.frames)
            fmt = [r.job.format] if kind is None else []
            shown.add_row(r.job.clip_id, *fmt, status, str(r.messages), str(skipped))
        console.print(shown)
    console.print(f"one MCAP per clip in {out}/ (CLIP.mcap)", highlight=False, soft_wrap=True)


def _run_sequential(jobs: list[ImportJob], out: Path, options, overwrite: bool):
    from atn_data.importers import job_size, run_job

    results, failed = [], False
    with progress() as bar:
        for job in jobs:
            task = bar.add_task(job.clip_id, total=None)
            try:  # every question asked of a source, its size too: a bad one is one line
                if size := job_size(job):
                    bar.update(task, total=size)
                results.append(run_job(job, out, options, overwrite, _Ticks(bar, task)))
            except AtnDataError as exc:
                bar.stop_task(task)
                report_error(exc)
                failed = True
            bar.update(task, completed=bar.tasks[task].total or 0)
    return results, failed


class _Ticks:
    """A job's progress (a unit per message or log row) on its bar, passed to rich `EVERY`
    units at a time: rich's advance takes a lock and a timestamp, about as long as writing a
    small message. The bar is set full when the job ends."""

    EVERY = 256

    def __init__(self, bar, task) -> None:
        self._bar, self._task, self._held = bar, task, 0

    def __call__(self, n: int) -> None:
        self._held += n
        if self._held >= self.EVERY:
            self._bar.advance(self._task, self._held)
            self._held = 0


def _run_parallel(jobs: list[ImportJob], out: Path, options, overwrite: bool, workers: int):
    from atn_data.importers import run_job

    results, failed = [], False
    with progress() as bar, ProcessPoolExecutor(max_workers=workers) as pool:
        task = bar.add_task("clips", total=len(jobs))
        futures = {pool.submit(run_job, job, out, options, overwrite): job for job in jobs}
        for future in as_completed(futures):
            try:
                results.append(future.result())
            except AtnDataError as exc:
                report_error(exc)
                failed = True
            bar.advance(task)
    results.sort(key=lambda r: r.job.clip_id)
    return results, failed


def _run_ray(jobs: list[ImportJob], out: Path, options, overwrite: bool, address: str | None):
    """One Ray task per clip; the bar advances as each finishes, whatever the order."""
    from atn_data.ray_exec import import_jobs, ray_session

    results, failed = [], False
    with ray_session(address) as session:
        if not State.quiet:
            err_console.print(session.describe(), highlight=False, soft_wrap=True)
        with progress() as bar:
            task = bar.add_task("clips", total=len(jobs))
            for value in import_jobs(jobs, out, options, overwrite):
                if isinstance(value, AtnDataError):
                    report_error(value)
                    failed = True
                else:
                    results.append(value)
                bar.advance(task)
    results.sort(key=lambda r: r.job.clip_id)
    return results, failed


def import_(
    sources: Annotated[
        list[Path],
        typer.Argument(
            help="Recordings of the kinds --format names (a dataset root, a recording folder or "
            "file, one file of a clip), or any folder tree holding them."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder for the MCAP files.")],
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            help=f"auto (detects each source) or one of: {', '.join(registry.names())}.",
        ),
    ] = "auto",
    workers: Annotated[
        int,
        typer.Option(
            "--workers", "-j", help="Clips imported at once (local; Ray uses every CPU it has)."
        ),
    ] = 1,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Re-import even when an output is current.")
    ] = False,
    image_format: Annotated[
        str,
        typer.Option(
            "--image-format",
            help="Encoding of frames that are not JPEG already (Comma, comma2k19, raw bag "
            "images): jpeg | png.",
        ),
    ] = ImportOptions.image_format,
    jpeg_quality: Annotated[
        int, typer.Option("--jpeg-quality", help="JPEG quality 1-100.")
    ] = ImportOptions.jpeg_quality,
    donkey_max_angle_deg: Annotated[
        float,
        typer.Option(
            "--donkey-max-angle-deg",
            help="Road-wheel degrees of DonkeyCar's user/angle +-1 (the angle has no unit; "
            f"default {ImportOptions.donkey_max_angle_deg:g}, a hobby car's servo throw).",
        ),
    ] = ImportOptions.donkey_max_angle_deg,
    keep_resolution: Annotated[
        bool,
        typer.Option(
            "--keep-resolution",
            help="Keep comma2k19's 1164x874 frames (default: resized to the models' 320x160).",
        ),
    ] = ImportOptions.keep_resolution,
    topics: Annotated[
        Path | None,
        typer.Option(
            "--topics",
            help="TOML map of the topics of a ROS 2 bag to roles ([camera.front], [steering], "
            "[speed], ...) with field, unit, sign and frame; default: the built-in Autoware and "
            "ackermann profiles (`atn-data info BAG` shows the roles each topic gets).",
        ),
    ] = None,
    time_source: Annotated[
        str,
        typer.Option("--time", help="ROS 2 message times: header (the message's own stamp) | log."),
    ] = ImportOptions.time_source,
    executor: ExecutorOption = "local",
    ray_address: RayAddressOption = None,
) -> None:
    """Import driving recordings into one MCAP per clip, named after the clip.

    A folder that is no recording itself is walked: every recording of a known kind inside it
    is imported, and what was skipped is said per reason. Outputs that are already complete and
    current are skipped. Bad inputs are reported one line each (exit code 2) and the others
    still import.

    Example: atn-data import comma_root/ udacity_runs/ --out recordings/ --workers 2

    Example: atn-data import my_drive/ --topics my_drive.toml --out recordings/ (a ROS 2 bag
    whose steering is a std_msgs/Float64 in degrees: the map's [steering] says topic = "/steer",
    unit = "deg", sign = "right")

    On a Ray cluster (--executor ray), one task per clip; --out must be a folder every node
    sees.
    """
    from atn_data.importers import discover_all

    formats = ["auto", *registry.names()]
    if fmt not in formats:
        raise typer.BadParameter(f"must be one of {', '.join(formats)}", param_hint="--format")
    topic_map = None
    if topics is not None:
        from atn_data.importers.topic_map import load_topic_map

        try:
            topic_map = load_topic_map(topics)
        except AtnDataError as exc:
            report_error(exc)
            raise typer.Exit(BAD_INPUT) from None
    try:
        options = ImportOptions(
            image_format, jpeg_quality, donkey_max_angle_deg, keep_resolution,
            topics=topic_map, time_source=time_source,
        )  # fmt: skip
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    check_executor(executor, ray_address)
    found = discover_all(sources, fmt)
    jobs, errors = found.jobs, found.errors
    for exc in errors:
        report_error(exc)
    _found(found)
    created = not out.exists()
    try:
        prepare_output_folder(out)
    except OutputError as exc:
        report_error(exc)
        raise typer.Exit(BAD_INPUT) from None
    if executor == "ray" and jobs:
        results, failed = _run_ray(jobs, out, options, overwrite, ray_address)
    elif workers > 1 and len(jobs) > 1:
        results, failed = _run_parallel(jobs, out, options, overwrite, workers)
    else:
        results, failed = _run_sequential(jobs, out, options, overwrite)
    for r in results:
        for line in r.warnings():
            warn(line)
    if results:
        _summary(results, out)
    if created and not any(out.iterdir()):
        out.rmdir()
    if errors or failed:
        raise typer.Exit(BAD_INPUT)


def register(app: typer.Typer) -> None:
    app.command("import")(import_)
