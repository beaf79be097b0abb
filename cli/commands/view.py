"""`atn-data view`: recordings, curated shards and training runs in Rerun."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from atn_data.errors import AtnDataError, NoUsableInputError
from cli.common import BAD_INPUT, bars, console, report_error


def _say(message: str) -> None:
    """One line, never wrapped: it holds a path or URL to copy."""
    console.print(message, highlight=False, soft_wrap=True, markup=False)


def _topics(values: list[str] | None) -> tuple[str, ...] | None:
    if not values:
        return None
    return tuple(t.strip() for v in values for t in v.split(",") if t.strip())


def view_cmd(
    paths: Annotated[
        list[Path],
        typer.Argument(
            help="MCAP recordings, folders of them, curated shards folders or training runs."
        ),
    ],
    save: Annotated[
        Path | None, typer.Option("--save", help="Write an .rrd file instead of opening a viewer.")
    ] = None,
    serve: Annotated[
        bool, typer.Option("--serve", help="Serve a web viewer on 127.0.0.1 and print its URL.")
    ] = False,
    web_port: Annotated[int, typer.Option("--web-port", help="Web viewer port (--serve).")] = 9090,
    grpc_port: Annotated[
        int, typer.Option("--grpc-port", help="Port of the data proxy behind it (--serve).")
    ] = 9877,
    max_frames: Annotated[
        int | None, typer.Option("--max-frames", help="At most this many frames per recording.")
    ] = None,
    start: Annotated[
        float | None, typer.Option("--start", help="Seconds from the start of each recording.")
    ] = None,
    end: Annotated[
        float | None, typer.Option("--end", help="Seconds from the start; stop before this.")
    ] = None,
    topics: Annotated[
        list[str] | None,
        typer.Option("--topics", help="Only these topics (comma-separated or repeated)."),
    ] = None,
    flow: Annotated[
        bool, typer.Option("--flow", help="Also show optical flow (OpenCV DIS) as colour.")
    ] = False,
    class_ids: Annotated[
        bool,
        typer.Option(
            "--class-ids",
            help="Segmentation as class ids: the viewer names the class under the pointer, "
            "for about twice the CPU. Default: the labels in the class colours.",
        ),
    ] = False,
) -> None:
    """Show camera, segmentation, human and model steering, kinematics and curation in Rerun.

    Opens the native viewer; --save writes an .rrd, --serve a web viewer on 127.0.0.1.

    Example: atn-data view rec/ --max-frames 500 --save rec.rrd
    """
    from atn_data.view import SAVE, SERVE, SPAWN, ViewOptions, ViewSession, view  # rerun

    if save is not None and serve:
        report_error(AtnDataError("--save and --serve exclude each other"))
        raise typer.Exit(BAD_INPUT)
    mode = SAVE if save is not None else SERVE if serve else SPAWN
    try:
        options = ViewOptions(
            topics=_topics(topics),
            start_s=start,
            end_s=end,
            max_frames=max_frames,
            flow=flow,
            class_ids=class_ids,
        )
        with ViewSession(mode, save_path=save, web_port=web_port, grpc_port=grpc_port) as s:
            if s.url:
                _say(f"web viewer: {s.url}")
            with bars() as shown:
                summary = view(paths, s, options, shown)
    except NoUsableInputError as exc:
        for err in exc.errors:
            report_error(err)
        report_error(exc)
        raise typer.Exit(BAD_INPUT) from None
    except AtnDataError as exc:
        report_error(exc)
        raise typer.Exit(BAD_INPUT) from None
    for err in summary.errors:
        report_error(err)
    clips = len(summary.frames)
    logged = f"{summary.total_frames} frames from {clips} clip{'s' if clips != 1 else ''}"
    if mode == SAVE:
        _say(f"saved {save}: {logged}; open it with: {_rerun_command()} {save}")
    elif mode == SPAWN:
        _say(f"sent {logged} to the Rerun viewer")
    else:
        _say(f"serving {logged} at {summary.url} (Ctrl-C to stop)")
        s.wait()
    if summary.errors:
        raise typer.Exit(BAD_INPUT)


def _rerun_command() -> str:
    """The viewer as the user can start it: the rerun-sdk's script beside this Python (a
    project venv is rarely on PATH), else plain `rerun`."""
    import shutil
    import sys

    beside = Path(sys.executable).with_name("rerun")
    if beside.exists() and shutil.which("rerun") != str(beside):
        return str(beside)
    return "rerun"


def register(app: typer.Typer) -> None:
    app.command("view")(view_cmd)
