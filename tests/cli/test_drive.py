"""`atn-data drive` and `atn-data simulate RUN` with a run folder written the way training writes
one (config.json naming the model, safetensors weights with their sha256)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from atn_data.layout import CAMERA_FRONT, MODEL_STEERING
from atn_data.reader import RecordingReader
from atn_model import checkpoint as ckpt
from atn_model.config import ModelConfig, TrainConfig, to_dict
from atn_model.models import build_model
from atn_model.normalisation import Normalisation
from atn_sim.simulation import Simulation
from atn_sim.udacity.client import SimCar, UnityClient
from atn_sim.udacity.protocol import URL_PATH
from tests.fixtures.seeds import seed

pytestmark = pytest.mark.slow


def write_run(run: Path, cfg: ModelConfig, norm: Normalisation | None = None) -> Path:
    """A run folder of freshly initialised weights: what `atn-data train` leaves, untrained."""
    run.mkdir(parents=True)
    torch.manual_seed(seed(0))
    norm = norm or Normalisation()
    model = build_model(cfg, norm)
    sha = ckpt.save_tensors(run / ckpt.MODEL, model.state_dict())
    ckpt.write_json(
        run / ckpt.CONFIG,
        {
            "format": ckpt.RUN_FORMAT,
            "model": to_dict(cfg),
            "normalisation": to_dict(norm),
            "train": to_dict(TrainConfig()),
            "weights": {ckpt.MODEL: sha},
        },
    )
    return run


@pytest.fixture(scope="module")
def nvidia_run(tmp_path_factory) -> Path:
    return write_run(tmp_path_factory.mktemp("runs") / "pilotnet", ModelConfig(model="nvidia"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def test_drive_serves_the_simulator_and_records(nvidia_run, tmp_path):
    port, rec_dir = free_port(), tmp_path / "drives"
    cmd = [sys.executable, "-c", "from cli.app import main; main()", "drive", str(nvidia_run)]
    cmd += ["--port", str(port), "--speed", "12", "--record", str(rec_dir)]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "COLUMNS": "200"},
    )
    try:
        end = time.monotonic() + 60
        while not listening(port):
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < end, "drive did not start listening"
            time.sleep(0.1)
        sim = Simulation(track="suburb", seed=seed(1), traffic=False)
        url = f"ws://127.0.0.1:{port}{URL_PATH}"
        report = UnityClient(SimCar(sim), url, culture="fr-FR").run(frames=30)
        assert report.stalled is None and len(report.steers) == 30
        time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGTERM)  # as a process manager stops it; Ctrl-C is SIGINT
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "waiting for the simulator" in err and "simulator connected" in err
    assert "recorded" in err
    files = list(rec_dir.glob("drive-*.mcap"))
    assert len(files) == 1, err
    with RecordingReader(files[0]) as rec:
        n = rec.message_count(CAMERA_FRONT)
        assert 30 <= n <= 32 and rec.message_count(MODEL_STEERING) == n
        model_ids = {m.value["model_id"] for m in rec.messages([MODEL_STEERING])}
        assert model_ids == {"pilotnet/nvidia"}
        assert rec.provenance().parameters["speed_mph"] == 12.0


def test_drive_refuses_a_bad_run_before_listening(run_cli, tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text("{not json")
    port = free_port()
    res = run_cli("drive", str(tmp_path / "run"), "--port", str(port))
    assert res.code == 2
    assert "config.json" in res.err and "not valid JSON" in res.err
    assert "waiting" not in res.err and len(res.err.strip().splitlines()) == 1
    res = run_cli("drive", str(tmp_path / "missing"), "--port", str(port))
    assert res.code == 2 and "no such run folder" in res.err


def test_drive_refuses_a_steering_wheel_model(run_cli, tmp_path):
    run = write_run(
        tmp_path / "comma",
        ModelConfig(model="nvidia"),
        Normalisation(steering_frame="steering_wheel"),
    )
    res = run_cli("drive", str(run), "--port", str(free_port()))
    assert res.code == 2 and "steering_wheel" in res.err


def test_drive_reports_a_port_in_use(run_cli, nvidia_run):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        res = run_cli("drive", str(nvidia_run), "--port", str(s.getsockname()[1]))
    assert res.code == 1 and "cannot listen" in res.err


def test_simulate_run_in_process_prints_failures_per_10km(run_cli, nvidia_run):
    res = run_cli("--quiet", "simulate", str(nvidia_run), "--track", "suburb", "--km", "0.02")
    assert res.code == 0, res.err
    assert "failures per 10 km" in res.out and "pilotnet" in res.out


def test_simulate_run_as_served_holds_a_set_speed(run_cli, nvidia_run):
    args = ("--quiet", "simulate", str(nvidia_run), "--km", "0.03", "--hz", "15")
    res = run_cli(*args, "--speed", "25", "--kinematics", "speed")
    assert res.code == 0, res.err
    assert "in 0.03 km, 15 Hz" in res.out


def test_simulate_needs_run_or_connect(run_cli, nvidia_run):
    assert run_cli("simulate").code == 2
    assert run_cli("simulate", str(nvidia_run), "--connect", "ws://127.0.0.1:1").code == 2


@pytest.mark.parametrize(
    "bad",
    [("--kinematics", "heading"), ("--km", "0"), ("--frames", "10"), ("--hz", "-1")],
)
def test_simulate_refuses_bad_settings_in_one_line(run_cli, nvidia_run, bad):
    res = run_cli("simulate", str(nvidia_run), *bad)
    assert res.code == 2 and bad[0] in res.err


@pytest.mark.parametrize("threads", ["0", "-1"])
def test_drive_and_simulate_refuse_bad_threads_in_one_line(run_cli, nvidia_run, threads):
    for command in (("drive", "--port", str(free_port())), ("simulate",)):
        res = run_cli(command[0], str(nvidia_run), *command[1:], "--threads", threads)
        assert res.code == 2 and "--threads" in res.err
        assert "waiting" not in res.err and len(res.err.strip().splitlines()) == 1


def test_simulate_runs_at_the_threads_given(run_cli, nvidia_run):
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        res = run_cli("--quiet", "simulate", str(nvidia_run), "--km", "0.02", "--threads", "1")
        assert res.code == 0, res.err
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


def test_simulate_connect_reports_no_server(run_cli):
    res = run_cli("--quiet", "simulate", "--connect", f"127.0.0.1:{free_port()}", "--frames", "3")
    assert res.code == 1 and "cannot connect" in res.err
    assert len(res.err.strip().splitlines()) == 1  # one line, even at 80 columns
