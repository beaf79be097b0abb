"""The whole loop over a real socket: the built-in simulator, behind a client that speaks as the
Udacity simulator's Unity client does, driven by the drive server and a policy."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from atn_data.drive_record import DriveRecorder
from atn_data.layout import CAMERA_FRONT, MODEL_STEERING
from atn_data.reader import RecordingReader
from atn_sim.simulation import Simulation
from atn_sim.udacity.client import SimCar, UnityClient
from atn_sim.udacity.protocol import URL_PATH
from atn_sim.udacity.server import DriveConfig, DriveServer, Pilot
from tests.fixtures.seeds import seed

DT_S = 1 / 15


def yellow_x(rgb: np.ndarray, r0: int, r1: int) -> float | None:
    """Mean column of the centre line's yellow paint in rows r0..r1."""
    band = rgb[r0:r1].astype(np.int16)
    r, g, b = band[..., 0], band[..., 1], band[..., 2]
    xs = np.nonzero((r > 150) & (g > 120) & (b < 100) & (r - b > 80))[1]
    return float(xs.mean()) if len(xs) >= 5 else None


class LaneFollower:
    """A pure-numpy policy: keep the yellow centre line where it is seen from the lane centre,
    near rows for the offset, far rows for the heading (about 32 px per metre near)."""

    def __init__(self, reference: np.ndarray, k: float = 6.0, k_heading: float = 0.25) -> None:
        self.near, self.far = yellow_x(reference, 110, 125), yellow_x(reference, 88, 98)
        assert self.near is not None and self.far is not None
        self.k, self.k_heading = k, k_heading
        self.calls = 0
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def __call__(self, rgb: np.ndarray, kinematics: dict) -> float:
        assert rgb.shape == (160, 320, 3) and rgb.dtype == np.uint8
        assert kinematics["speed_mps"] is not None and kinematics["heading_deg"] is None
        self.calls += 1
        near, far = yellow_x(rgb, 110, 125), yellow_x(rgb, 88, 98)
        if near is None:
            return 0.0
        heading = 0.0 if far is None else (far - self.far) - (near - self.near)
        return float(-self.k * (self.near - near) / 32.0 + self.k_heading * heading)


@pytest.fixture
def serving():
    """Start a DriveServer on an ephemeral port; yields a function that starts one."""
    running = []

    def start(make_pilot) -> DriveServer:
        srv = DriveServer(make_pilot, port=0)
        ready, stop = threading.Event(), threading.Event()
        thread = threading.Thread(target=srv.serve, args=(ready, stop), daemon=True)
        thread.start()
        assert ready.wait(10)
        running.append((stop, thread))
        return srv

    yield start
    for stop, thread in running:
        stop.set()
        thread.join(10)


def url(srv: DriveServer) -> str:
    return f"ws://127.0.0.1:{srv.port}{URL_PATH}"


@pytest.mark.slow
def test_drives_the_builtin_simulator_through_the_server(serving, tmp_path):
    sim = Simulation(track="suburb", seed=seed(0), traffic=False)
    policy = LaneFollower(sim.render("center"))
    recorders = []

    def make_pilot():
        recorders.append(DriveRecorder(tmp_path, "lane-follower"))
        return Pilot(policy, DriveConfig(speed_mph=9.0), recorders[-1])

    srv = serving(make_pilot)
    client = UnityClient(
        SimCar(sim, DT_S),
        url(srv),
        culture="de-DE",  # decimal commas both ways
        ping_interval_s=0.5,
        manual=lambda i: i % 100 == 50,  # the user holds W now and then
    )
    report = client.run(frames=520)

    assert report.stalled is None
    answered = len(report.steers) + report.manual_received
    assert answered == 520 and len(report.steers) >= 500
    assert report.manual_received == report.manual_sent == 5
    # two exchanges in flight from the double "open" on, lock-step after that
    assert report.telemetry_sent + report.manual_sent == answered + 2
    # every ping answered, but the last pong may still be on its way when the client leaves
    assert report.pings_sent >= 2 and report.pings_sent - 1 <= report.pongs_received
    st = sim.state
    assert st.distance_m == pytest.approx(sim.time_s * 4.0, rel=0.25)
    assert 9.0 * 0.8 < st.speed_mps / 0.44704 < 9.0 * 1.2  # the PI controller held 9 mph
    assert st.failures == 0 and abs(st.curb_distance_m) < 0.5  # the lane follower kept the lane
    steers = np.array([s for s, _ in report.steers])
    assert steers.std() > 0.0  # steering really came from the frames
    # the two frames still in flight when the client left may or may not have been answered
    assert len(report.steers) <= policy.calls <= len(report.steers) + 2 and policy.resets == 1

    srv_stop_wait(recorders)
    with RecordingReader(recorders[0].path) as rec:
        assert rec.message_count(CAMERA_FRONT) == policy.calls
        model = [m.value["angle_deg"] for m in rec.messages([MODEL_STEERING])]
    sent = np.clip(np.array(model[: len(steers)]) / 25.0, -1, 1)
    assert np.allclose(sent, steers, atol=1e-5)  # what arrived is what the server sent


def srv_stop_wait(recorders, timeout_s: float = 5.0) -> None:
    """The recorder is closed by the server when the client's disconnect arrives."""
    import time

    end = time.monotonic() + timeout_s
    while time.monotonic() < end and any(r.path is None or not r.path.exists() for r in recorders):
        time.sleep(0.02)
    assert recorders and all(r.path is not None and r.path.exists() for r in recorders)


class NumericPilot(Pilot):
    """A server that sends numbers instead of strings, as some drive servers do."""

    def answer(self, data):
        event, payload = super().answer(data)
        if event == "steer":
            return event, {k: float(v) for k, v in payload.items()}
        return event, payload


class DotPilot(Pilot):
    """A server that always answers with '.' decimals, whatever the client's locale."""

    def answer(self, data):
        event, payload = super().answer(data)
        if event == "steer":
            return event, {k: v.replace(",", ".") for k, v in payload.items()}
        return event, payload


def test_numbers_instead_of_strings_stall_the_car(serving):
    sim = Simulation(track="suburb", seed=seed(0), traffic=False)
    srv = serving(lambda: NumericPilot(LaneFollower(sim.render("center"))))
    report = UnityClient(SimCar(sim, DT_S), url(srv), stall_timeout_s=1.0).run(frames=20)
    assert report.steers == [] and report.stalled and "no answer" in report.stalled
    assert report.telemetry_sent == 2  # the two "open" frames, then nothing


def test_dot_decimals_reach_a_german_client_as_thousands(serving):
    """Why the server answers in the client's locale: a de-DE client reads "0.25" as 25."""
    sim = Simulation(track="suburb", seed=seed(0), traffic=False)
    srv = serving(lambda: DotPilot(lambda rgb, kin: 6.25, DriveConfig(speed_mph=9.0)))
    report = UnityClient(SimCar(sim, DT_S), url(srv), culture="de-DE").run(frames=4)
    assert [s for s, _ in report.steers] == [250000.0] * 4  # "0.250000" read as 250000
    srv2 = serving(lambda: Pilot(lambda rgb, kin: 6.25, DriveConfig(speed_mph=9.0)))
    sim2 = Simulation(track="suburb", seed=seed(0), traffic=False)
    report = UnityClient(SimCar(sim2, DT_S), url(srv2), culture="de-DE").run(frames=4)
    assert [s for s, _ in report.steers] == [0.25] * 4


def test_simulate_connect_cli(serving, run_cli):
    sim = Simulation(track="suburb", seed=seed(0), traffic=False)
    srv = serving(lambda: Pilot(LaneFollower(sim.render("center"))))
    res = run_cli(
        "--quiet", "simulate", "--connect", f"ws://127.0.0.1:{srv.port}", "--frames", "40"
    )
    assert res.code == 0, res.err
    assert "40 frames" in res.out and "failures" in res.out
