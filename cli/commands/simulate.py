"""`atn-data simulate`: drive the built-in simulator, through a drive server as the Udacity
simulator would, or in-process with a trained model (failures per 10 km)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated
from urllib.parse import urlsplit

import typer

from cli.common import console, err_console, progress

# The simulator sends telemetry as fast as answers come; the built-in one steps its world by
# this much per telemetry frame, the Udacity recordings' ~15 Hz.
DEFAULT_FPS = 15.0
EXIT_NO_SERVER = 1


def _socket_url(address: str) -> str:
    """`ws://host:port` as the Udacity client's full URL; a full URL is kept as given."""
    from atn_sim.udacity.protocol import URL_PATH

    parts = urlsplit(address if "://" in address else f"ws://{address}")
    if parts.scheme != "ws" or not parts.hostname:
        raise typer.BadParameter(
            f"{address!r} is not a ws://HOST:PORT address", param_hint="--connect"
        )
    if parts.path in ("", "/"):
        return f"ws://{parts.netloc}{URL_PATH}"
    return parts.geturl()


def _connect(url: str, track: str, frames: int, seed: int, culture: str, fps: float) -> None:
    from atn_sim.simulation import Simulation
    from atn_sim.udacity.client import SimCar, UnityClient

    sim = Simulation(track=track, seed=seed)
    client = UnityClient(SimCar(sim, 1.0 / fps), url, culture=culture)
    with progress() as bar:
        task = bar.add_task(f"{track} via {urlsplit(url).netloc}", total=frames)
        try:
            report = client.run(frames, lambda n: bar.update(task, completed=n))
        except OSError as exc:
            err_console.print(f"[red]error:[/red] cannot connect to {url}: {exc}")
            raise typer.Exit(EXIT_NO_SERVER) from None
    st = sim.state
    km = st.distance_m / 1000
    per10 = st.failures / km * 10 if km > 0 else float("nan")
    console.print(
        f"{len(report.steers)} frames steered ({report.manual_received} manual), "
        f"{km:.3f} km, {st.failures} failures ({per10:.2f} per 10 km), "
        f"{report.pings_sent} pings / {report.pongs_received} pongs",
        highlight=False,
    )
    if report.stalled:
        console.print(f"[yellow]stopped early:[/yellow] {report.stalled}")
        raise typer.Exit(1)


def _closed_loop(
    run: Path, track: str, km: float, seed: int, device: str, hz: float | None
) -> None:
    import atn_sim
    from atn_model.evaluate import control_hz_of
    from atn_model.policy import Policy

    policy = Policy.load(run, device=device)
    hz = hz or control_hz_of(policy.run_config)
    with progress() as bar:
        task = bar.add_task(f"{track}, metres", total=round(km * 1000))
        result = atn_sim.run_closed_loop(
            policy,
            track,
            km,
            seed,
            control_hz=hz,
            on_step=lambda sim, _s: bar.update(task, completed=sim.distance_m),
        )
    console.print(f"{run.name} on {track}: {result.summary()}", highlight=False)


def simulate(
    run: Annotated[
        Path | None, typer.Argument(help="Training run to drive in-process (closed loop).")
    ] = None,
    connect: Annotated[
        str | None,
        typer.Option(
            help="Drive through the drive server at ws://HOST:PORT, as the Udacity "
            "simulator's client would."
        ),
    ] = None,
    track: Annotated[str, typer.Option(help="desert, suburb or mountain.")] = "suburb",
    frames: Annotated[int, typer.Option(help="Telemetry frames to drive with --connect.")] = 1000,
    km: Annotated[float, typer.Option(help="Distance to drive in-process, km.")] = 10.0,
    seed: Annotated[int, typer.Option(help="Track and traffic seed.")] = 0,
    culture: Annotated[
        str, typer.Option(help="Number format of the client's locale: en-US, de-DE, fr-FR.")
    ] = "en-US",
    fps: Annotated[float, typer.Option(help="World steps per second of telemetry.")] = DEFAULT_FPS,
    device: Annotated[
        str, typer.Option(help="Torch device for RUN: auto (CUDA when present) | cpu | cuda.")
    ] = "auto",
    hz: Annotated[
        float | None,
        typer.Option(
            help="Commands per second in-process; default: the frame rate RUN was trained "
            "on, as evaluate drives it."
        ),
    ] = None,
) -> None:
    """Drive the built-in simulator: give RUN for an in-process closed loop that counts
    failures per 10 km, or --connect to steer it through any Udacity drive server.

    Example: atn-data simulate --connect ws://127.0.0.1:4567 --frames 2000
    Example: atn-data simulate runs/atn --track suburb --km 10
    """
    if (run is None) == (connect is None):
        raise typer.BadParameter("give either RUN or --connect, not both or neither")
    if connect is not None:
        _connect(_socket_url(connect), track, frames, seed, culture, fps)
    else:
        _closed_loop(run, track, km, seed, device, hz)


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)
