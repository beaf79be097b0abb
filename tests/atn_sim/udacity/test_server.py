"""The whole loop over a real socket: the built-in simulator, behind a client that speaks as the
Udacity simulator's Unity client does, driven by the drive server and a policy."""

from __future__ import annotations

import numpy as np
import pytest

from atn_data.drive_record import DriveRecorder
from atn_data.layout import CAMERA_FRONT, MODEL_STEERING
from atn_data.reader import RecordingReader
from atn_sim.simulation import Simulation
from atn_sim.udacity.client import SimCar, UnityClient
from atn_sim.udacity.server import DriveConfig, Pilot
from tests.fixtures.policies import LaneFollower
from tests.fixtures.seeds import seed
from tests.fixtures.serving import recordings_closed, url

DT_S = 1 / 15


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

    recordings_closed(recorders)
    with RecordingReader(recorders[0].path) as rec:
        assert rec.message_count(CAMERA_FRONT) == policy.calls
        model = [m.value["angle_deg"] for m in rec.messages([MODEL_STEERING])]
    sent = np.clip(np.array(model[: len(steers)]) / 25.0, -1, 1)
    assert np.allclose(sent, steers, atol=1e-5)  # what arrived is what the server sent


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


def test_simulate_connect_drives_a_distance(serving, run_cli):
    sim = Simulation(track="suburb", seed=seed(0), traffic=False)
    srv = serving(lambda: Pilot(LaneFollower(sim.render("center")), DriveConfig(speed_mph=25)))
    res = run_cli("--quiet", "simulate", "--connect", f"ws://127.0.0.1:{srv.port}", "--km", "0.05")
    assert res.code == 0, res.err
    assert "0.00 failures per 10 km (0 in 0.05 km, 15 Hz" in res.out
