"""`atn-data view` through the real entry point: modes, the missing-display path, bad input."""

from __future__ import annotations

import os
import signal
import socket
import threading
import urllib.request
from pathlib import Path

import pytest

from atn_data.view import SERVE, ViewSession, view
from atn_data.view.sinks import free_port
from tests.fixtures.views import Rrd, write_recording

CLIP = "suburb-test-1"


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("rec") / "clip.mcap", CLIP, frames=12)


def test_no_display_says_use_save_or_serve(run_cli, rec, monkeypatch, tmp_path):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    r = run_cli("view", rec.path)
    assert r.code == 2
    assert "no display" in r.err and "--save" in r.err and "--serve" in r.err
    assert len(r.err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_save_writes_rrd_and_says_how_to_open(run_cli, rec, tmp_path):
    out = tmp_path / "out" / "view.rrd"
    r = run_cli(
        "-q",
        "view",
        rec.path,
        "--save",
        out,
        "--max-frames",
        "5",
        "--topics",
        "/camera/front,/vehicle/steering",
    )
    assert r.code == 0, r.err
    assert f"rerun {out}" in r.out and "5 frames from 1 clip" in r.out
    rrd = Rrd(out)
    assert len(rrd.rows(f"/{CLIP}/camera/front", "EncodedImage:blob")) == 5
    assert f"/{CLIP}/steering/model/run-a" not in rrd.entities


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda d: d / "missing.mcap", "no such file"),
        (lambda d: (d / "x.mcap").write_bytes(b"not mcap at all") and d / "x.mcap", "not an MCAP"),
        (lambda d: (d / "empty").mkdir() or d / "empty", "holds no .mcap"),
    ],
)
def test_bad_input_is_one_line_and_leaves_nothing(run_cli, tmp_path, make, message):
    src = make(tmp_path)
    out = tmp_path / "o.rrd"
    r = run_cli("view", src, "--save", out)
    assert r.code == 2
    assert message in r.err and len(r.err.strip().splitlines()) == 1
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".o.rrd")]


def test_good_inputs_still_shown_beside_a_bad_one(run_cli, rec, tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(rec.path.read_bytes()[:5000])  # a copy cut short
    out = tmp_path / "mixed.rrd"
    r = run_cli("-q", "view", rec.path, bad, tmp_path / "missing", "--save", out)
    assert r.code == 2
    lines = r.err.strip().splitlines()
    assert len(lines) == 2 and "bad.mcap" in lines[0] + lines[1] and "missing" in r.err
    assert "12 frames from 1 clip" in r.out
    assert len(Rrd(out).rows(f"/{CLIP}/camera/front", "EncodedImage:blob")) == 12


def test_bad_options(run_cli, rec, tmp_path):
    r = run_cli("view", rec.path, "--save", tmp_path / "a.rrd", "--serve")
    assert r.code == 2 and "exclude" in r.err
    r = run_cli("view", rec.path, "--save", tmp_path / "a.rrd", "--topics", "/nope")
    assert r.code == 2 and "unknown topic" in r.err
    assert not (tmp_path / "a.rrd").exists()


def _listening_on_loopback_only(port: int) -> bool:
    """From /proc/net/tcp: every listening socket on `port` is bound to 127.0.0.1."""
    addrs = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        ip, p = local.split(":")
        if state == "0A" and int(p, 16) == port:
            addrs.append(ip)
    return bool(addrs) and all(ip == "0100007F" for ip in addrs)


def test_serve_hosts_web_viewer_on_loopback(rec):
    web, grpc = free_port(), free_port()
    with ViewSession(SERVE, web_port=web, grpc_port=grpc) as session:
        summary = view([rec.path], session)
    try:
        assert summary.total_frames == 12
        assert session.url.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp")
        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read(2000).lower()
        if Path("/proc/net/tcp").exists():
            assert _listening_on_loopback_only(web) and _listening_on_loopback_only(grpc)
    finally:
        session.close()
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=2)


def test_serve_cli_prints_url(run_cli, rec, monkeypatch):
    monkeypatch.setattr(ViewSession, "wait", lambda self: self.close())
    web, grpc = free_port(), free_port()
    r = run_cli("-q", "view", rec.path, "--serve", "--web-port", web, "--grpc-port", grpc)
    assert r.code == 0, r.err
    assert f"http://127.0.0.1:{web}/?url=" in r.out


def test_serve_stops_on_sigterm(rec):
    before = signal.getsignal(signal.SIGTERM)
    web, grpc = free_port(), free_port()
    with ViewSession(SERVE, web_port=web, grpc_port=grpc) as session:
        view([rec.path], session)
    server = session._server
    threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM)).start()
    session.wait()  # returns on SIGTERM, the server stopped
    assert server.poll() is not None
    assert signal.getsignal(signal.SIGTERM) is before  # handler restored


def test_serve_refuses_a_taken_port(run_cli, rec):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        r = run_cli("view", rec.path, "--serve", "--grpc-port", port, "--web-port", free_port())
    assert r.code == 2 and f"port {port} is in use" in r.err and "--grpc-port" in r.err
