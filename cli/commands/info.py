"""`atn-data info`: channels, counts, rates, gaps and provenance of recordings."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.table import Table

from atn_data.errors import AtnDataError, BadInputError
from cli.common import BAD_INPUT, console, report_error

if TYPE_CHECKING:  # numpy and the mcap reader: only when reading recordings
    from atn_data.info import RecordingInfo


def _recordings(path: Path) -> list[Path]:
    if path.is_dir():
        found = sorted(p for p in path.rglob("*.mcap") if not p.name.startswith("."))
        if not found:
            raise BadInputError(path, "folder holds no .mcap files")
        return found
    if not path.exists():
        raise BadInputError(path, "no such file or folder")
    return [path]


def _show(info: RecordingInfo) -> None:
    console.print(f"[bold]{info.path}[/bold]  duration {info.duration_s:.2f} s")
    table = Table(show_header=True, header_style="bold")
    for col in ("topic", "schema", "messages", "rate Hz", "gaps > 2 periods"):
        table.add_column(col)
    for ch in info.channels:
        gaps = ", ".join(
            f"{g.duration_s:.2f}s at {(g.start_ns - info.start_ns) / 1e9:.2f}s" for g in ch.gaps[:3]
        )
        if len(ch.gaps) > 3:
            gaps += f" (+{len(ch.gaps) - 3} more)"
        rate = f"{ch.rate_hz:.2f}" if ch.rate_hz else "-"
        table.add_row(ch.topic, ch.schema, str(ch.count), rate, gaps or "none")
    console.print(table)
    prov = info.provenance
    if prov:
        console.print(
            f"source: {prov['source_format']}  clip: {prov['clip_id']}  "
            f"tool: atn-data {prov['tool_version']}  steer ratio: {prov['steer_ratio']}"
        )
        for f in prov["source_files"]:
            console.print(f"  {f.get('name')}  sha256 {f.get('sha256', '')[:16]}…", highlight=False)
        if prov["parameters"]:
            console.print(f"  parameters: {json.dumps(prov['parameters'], sort_keys=True)}")


def info(
    paths: Annotated[list[Path], typer.Argument(help="MCAP recordings or folders of them.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON document.")] = False,
) -> None:
    """Show channels, message counts, duration, rates, gaps and provenance.

    Example: atn-data info rec/ --json
    """
    from atn_data.info import recording_info

    infos: list[RecordingInfo] = []
    failed = False
    for path in paths:
        try:
            for rec in _recordings(path):
                try:
                    infos.append(recording_info(rec))
                except AtnDataError as exc:
                    report_error(exc)
                    failed = True
        except AtnDataError as exc:
            report_error(exc)
            failed = True
    if as_json:
        typer.echo(json.dumps([i.to_dict() for i in infos], indent=2))
    else:
        for i in infos:
            _show(i)
    if failed:
        raise typer.Exit(BAD_INPUT)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
