"""The drive server drives as well as the same policy in-process: the same distance both ways,
at the same speed, rate and kinematics, counts the same failures; and a trained model served
answers each frame exactly as it does in-process."""

from __future__ import annotations

import numpy as np
import pytest

from atn_data.drive_record import DriveRecorder
from atn_data.layout import CAMERA_FRONT, KINEMATICS, MODEL_STEERING
from atn_data.reader import RecordingReader
from atn_model.policy import Policy
from atn_sim.closed_loop import run_closed_loop
from atn_sim.simulation import Simulation
from atn_sim.udacity.client import SimCar, UnityClient
from atn_sim.udacity.control import telemetry_kinematics
from atn_sim.udacity.server import DriveConfig, Pilot, decode_frame
from schemas.constants import MPH_TO_MPS
from tests.fixtures.policies import LaneFollower
from tests.fixtures.seeds import seed
from tests.fixtures.serving import recordings_closed, url

HZ = 15.0
SPEED_MPH = 25.0


def served(serving, make_policy, track: str, km: float, sink=None) -> Simulation:
    """Drive `km` of `track` through a drive server; the client's simulation afterwards."""
    sim = Simulation(track, seed(0), length_m=2.0 * km * 1000 + 2000.0)
    srv = serving(lambda: Pilot(make_policy(), DriveConfig(speed_mph=SPEED_MPH), sink))
    client = UnityClient(SimCar(sim, 1.0 / HZ), url(srv))
    report = client.run(None, until=lambda: sim.distance_m >= km * 1000)
    assert report.stalled is None
    return sim


@pytest.mark.slow
@pytest.mark.parametrize("track", ["suburb", "mountain"])
def test_a_policy_fails_as_often_served_as_in_process(serving, track):
    reference = Simulation(track, seed(0)).render("center")
    km = 0.6
    inproc = run_closed_loop(
        LaneFollower(reference),
        track,
        km,
        seed(0),
        control_hz=HZ,
        speed_mph=SPEED_MPH,
        kinematics="speed",
    )
    sim = served(serving, lambda: LaneFollower(reference), track, km)
    assert inproc.complete and sim.distance_m >= km * 1000
    # the PI controller held the same speed both ways
    assert sim.state.speed_mps == pytest.approx(inproc.speed_mps[-1], rel=0.1)
    assert abs(sim.state.speed_mps / MPH_TO_MPS - SPEED_MPH) < 0.2 * SPEED_MPH
    # JPEG q75 and the client's second frame in flight move the car by millimetres, not lanes
    assert abs(sim.failures - inproc.failures) <= max(1, 0.2 * inproc.failures), (
        sim.failures,
        inproc.failures,
    )


@pytest.mark.slow
def test_a_trained_model_drives_served_as_in_process(serving, atn_run, tmp_path):
    """What the server computes from a frame is what `simulate RUN` computes from it, with the
    model's own state (flow, window, previous steering); over the same road both ways it fails
    about as often."""
    km = 0.3
    recorder = DriveRecorder(tmp_path, "atn")
    load = lambda: Policy.load(atn_run.run, device="cpu")  # noqa: E731
    sim = served(serving, load, "suburb", km, recorder)
    recordings_closed([recorder])
    with RecordingReader(recorder.path) as rec:
        images = [m.value.data for m in rec.messages([CAMERA_FRONT])]
        speeds = [m.value["speed_mps"] for m in rec.messages([KINEMATICS])]
        answers = [m.value["angle_deg"] for m in rec.messages([MODEL_STEERING])]
    assert len(images) == len(speeds) == len(answers) > 200
    replay = load()
    again = [
        replay(decode_frame(j)[0], telemetry_kinematics(v))
        for j, v in zip(images, speeds, strict=True)
    ]
    assert np.allclose(again, answers, atol=1e-4)

    inproc = run_closed_loop(
        load(), "suburb", km, seed(0), control_hz=HZ, speed_mph=SPEED_MPH, kinematics="speed"
    )
    assert abs(sim.failures - inproc.failures) <= max(2, 0.3 * inproc.failures), (
        sim.failures,
        inproc.failures,
    )
