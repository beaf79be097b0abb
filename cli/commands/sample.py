"""`atn-data sample`: write the built-in simulator's sample recordings in both source formats."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from atn_data.errors import BadInputError
from cli.common import console, progress
from schemas.constants import SAMPLE_PRESET_MINUTES

# atn_sim.sample.PRESETS' names and minutes, from schemas so that `--help` need not import the
# simulator (numpy, OpenCV, h5py).
PRESET_MINUTES = SAMPLE_PRESET_MINUTES


def sample(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder to write the sample into.")],
    preset: Annotated[
        str,
        typer.Option(
            "--preset",
            help=f"demo ({PRESET_MINUTES['demo']:g} minutes of driving: the main command in "
            f"minutes) or benchmark ({PRESET_MINUTES['benchmark']:g} minutes, twice the laps per "
            "driver, ten minutes of test driving per test track, eight Comma clips: for "
            "`ablate --preset benchmark`).",
        ),
    ] = "demo",
    minutes: Annotated[
        float | None,
        typer.Option(
            "--minutes",
            "-m",
            help="Minutes of driving in all (scales every clip); default: the preset's.",
        ),
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of tracks, drivers and traffic.")] = 0,
    workers: Annotated[
        int, typer.Option("--workers", help="Clips recorded in parallel (default: CPU count).")
    ] = 0,
) -> None:
    """Record desert drives by six drivers, suburb and mountain test drives (Udacity
    simulator format with ground-truth labels) and highway clips with a night clip and a
    traffic jam (Comma format).

    Example: atn-data sample --out sample && atn-data import sample/udacity/* sample/comma --out rec
    Example: atn-data sample --preset benchmark --out bench
    """
    from atn_sim.sample import plan_sample, write_sample

    if preset not in PRESET_MINUTES:
        raise typer.BadParameter(f"one of {', '.join(PRESET_MINUTES)}", param_hint="--preset")
    if minutes is not None and not minutes > 0:
        raise typer.BadParameter("must be positive", param_hint="--minutes")
    for sub in ("udacity", "comma"):
        if (out / sub).exists():
            raise BadInputError(out / sub, "already exists; choose an empty --out folder")
    if out.exists() and not out.is_dir():
        raise BadInputError(out, "is a file, not a folder")
    plan = plan_sample(minutes, seed, preset)
    started = time.perf_counter()
    with progress() as bar:
        task = bar.add_task("recording", total=plan.frames())
        write_sample(out, minutes, seed, workers or None, lambda n: bar.advance(task, n), preset)
        bar.update(task, completed=plan.frames())
    console.print(
        f"{len(plan.udacity)} Udacity clips and {len(plan.comma)} Comma clips in {out} "
        f"({time.perf_counter() - started:.0f} s)",
        highlight=False,
    )


def register(app: typer.Typer) -> None:
    app.command("sample")(sample)
