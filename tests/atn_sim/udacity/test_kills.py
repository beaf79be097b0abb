"""Stopping the drive server with a signal while simulators are connected (one driving, others
half-open): it exits 0 within its grace period, with no traceback, and the recording is
closed and holds every frame the driving client was answered for."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading

import pytest

from atn_data.layout import CAMERA_FRONT
from atn_data.reader import RecordingReader
from atn_sim.simulation import Simulation
from atn_sim.udacity.client import SimCar, UnityClient
from atn_sim.udacity.protocol import URL_PATH

SERVER = textwrap.dedent(
    """
    import logging, sys
    from pathlib import Path
    from atn_data.drive_record import DriveRecorder
    from atn_sim.udacity.server import DriveServer, Pilot
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    logging.getLogger("atn_sim.udacity").setLevel(logging.INFO)
    out = Path(sys.argv[1])
    server = DriveServer(lambda: Pilot(lambda rgb, kin: 1.0, sink=DriveRecorder(out, "const")),
                         port=0)
    import threading
    ready = threading.Event()
    threading.Thread(target=lambda: (ready.wait(), print(server.port, flush=True))).start()
    server.serve(ready=ready)
    """
)


def _half_open(port: int) -> socket.socket:
    """A client that upgrades to a websocket and then never reads nor writes again."""
    s = socket.create_connection(("127.0.0.1", port))
    s.sendall(
        (
            f"GET {URL_PATH} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\n"
            "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    return s


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_stops_the_server_with_the_recording_complete(sig, tmp_path):
    rec, log = tmp_path / "rec", tmp_path / "server.log"
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER, str(rec)],
        stdout=subprocess.PIPE,
        stderr=log.open("w"),  # a file: a full pipe would block the server, not the test
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    idle = []
    try:
        port = int(proc.stdout.readline())
        idle = [_half_open(port) for _ in range(3)]
        answered = threading.Event()
        client = UnityClient(
            SimCar(Simulation(track="suburb", seed=1, traffic=False)),
            f"ws://127.0.0.1:{port}{URL_PATH}",
            stall_timeout_s=5.0,
        )

        def progress(_n: int) -> None:
            if len(client.report.steers) >= 20:
                answered.set()

        driver = threading.Thread(target=client.run, args=(10_000, progress), daemon=True)
        driver.start()
        assert answered.wait(60), "the server did not answer 20 frames"
        proc.send_signal(sig)
        proc.wait(timeout=20)
        driver.join(20)
    finally:
        for s in idle:
            s.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = log.read_text()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    files = list(rec.glob("drive-*.mcap"))
    assert len(files) == 1 and not list(rec.glob(".*")), err
    with RecordingReader(files[0]) as rec:
        assert rec.message_count(CAMERA_FRONT) >= len(client.report.steers) >= 20


def test_bare_event_packets_are_one_line_and_a_vanished_client_does_not_break_the_stop(tmp_path):
    import websocket

    log = tmp_path / "server.log"
    proc = subprocess.Popen(
        [sys.executable, "-c", SERVER, str(tmp_path / "rec")],
        stdout=subprocess.PIPE,
        stderr=log.open("w"),
        text=True,
    )
    try:
        port = int(proc.stdout.readline())
        ws = websocket.create_connection(f"ws://127.0.0.1:{port}{URL_PATH}", timeout=5)
        for packet in ("42", "42[", "4", "42[1,2]"):
            ws.send(packet)
        ws.sock.shutdown(socket.SHUT_RDWR)  # vanish without a CLOSE
        ws.sock.close()
        probe = websocket.create_connection(f"ws://127.0.0.1:{port}{URL_PATH}", timeout=5)
        probe.close()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = log.read_text()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "RuntimeError" not in err, err
    assert "undecodable packet skipped" in err
