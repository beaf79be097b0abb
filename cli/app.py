"""The Typer application and the entry point that turns errors into exit codes."""

from __future__ import annotations

import sys
from concurrent.futures.process import BrokenProcessPool
from typing import Annotated

import typer

from atn_data import __version__
from atn_data.errors import AtnDataError
from cli.common import BAD_INPUT, State, error_line, report_error
from cli.help import Group

app = typer.Typer(
    name="atn-data",
    help=(
        "Driving recordings to MCAP, curated training shards, and steering models "
        "(ATN and PilotNet).\n\n"
        "Example: atn-data sample --out sample && atn-data import sample/* --out rec"
    ),
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    rich_markup_mode=None,  # plain help: reads whole at 80 columns and in logs (cli/help.py)
    cls=Group,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"atn-data {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")] = False,
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print version.")
    ] = False,
) -> None:
    State.debug = debug
    State.quiet = quiet


def _register() -> None:
    """Attach each command module; explicit so a reader sees every command in one place."""
    from cli.commands import (
        ablate,
        curate,
        drive,
        evaluate,
        export,
        import_cmd,
        info,
        pretrain,
        query,
        sample,
        simulate,
        train,
        view,
    )

    ablate.register(app)
    curate.register(app)
    drive.register(app)
    evaluate.register(app)
    export.register(app)
    import_cmd.register(app)
    info.register(app)
    pretrain.register(app)
    query.register(app)
    sample.register(app)
    simulate.register(app)
    train.register(app)
    view.register(app)


_register()


def main() -> None:
    """Console-script entry point: bad input is one line on stderr and exit code 2."""
    try:
        app(prog_name="atn-data")
    except AtnDataError as exc:
        if State.debug:
            raise
        report_error(exc)
        sys.exit(BAD_INPUT)
    except BrokenProcessPool as exc:  # a worker or helper process killed (the OOM killer)
        if State.debug:
            raise
        error_line(f"{exc}: killed from outside (out of memory?); nothing half-written is kept")
        sys.exit(1)
    except KeyboardInterrupt:
        sys.exit(130)
