"""`--record`: what the drive server drove, as an MCAP recording of the standard layout."""

from __future__ import annotations

import base64
import json
import threading

import cv2
import numpy as np
import pytest
import websocket

from atn_data.drive_record import DriveRecorder
from atn_data.layout import CAMERA_FRONT, CONTROLS, KINEMATICS, MODEL_STEERING, STEERING
from atn_data.reader import RecordingReader
from atn_sim.udacity.protocol import URL_PATH, encode_event, format_n4, unity_object
from atn_sim.udacity.server import DriveConfig, DriveServer, Pilot


def column_policy(rgb: np.ndarray, kinematics: dict) -> float:
    """Steer towards the brightest column: a real function of the pixels."""
    col = int(rgb.astype(np.float32).mean(axis=(0, 2)).argmax())
    return (col - 160) / 160 * 30.0


def frames(n: int) -> list[tuple[bytes, float, float, float]]:
    out = []
    for i in range(n):
        img = np.full((160, 320, 3), 40, np.uint8)
        img[:, 20 + 14 * i : 40 + 14 * i] = 250
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 75])
        assert ok
        out.append((buf.tobytes(), -2.5 + i, 0.25 * (i % 3), 3.0 * i))
    return out


def test_recorded_drive_has_the_standard_layout(tmp_path):
    sent = frames(12)
    srv = DriveServer(
        lambda: Pilot(column_policy, DriveConfig(9.0), DriveRecorder(tmp_path, "test-policy")),
        port=0,
    )
    ready, stop = threading.Event(), threading.Event()
    thread = threading.Thread(target=srv.serve, args=(ready, stop), daemon=True)
    thread.start()
    assert ready.wait(10)
    answers = []
    try:
        ws = websocket.create_connection(
            f"ws://127.0.0.1:{srv.port}{URL_PATH}", suppress_origin=True, timeout=5
        )
        ws.recv(), ws.recv()
        for jpeg, steer, throttle, speed in sent:
            fields = {
                "steering_angle": format_n4(steer, "de-DE"),
                "throttle": format_n4(throttle, "de-DE"),
                "speed": format_n4(speed, "de-DE"),
                "image": base64.b64encode(jpeg).decode(),
            }
            ws.send(encode_event("telemetry", unity_object(fields)))
            data = json.loads(ws.recv()[2:])[1]
            answers.append(
                tuple(float(data[k].replace(",", ".")) for k in ("steering_angle", "throttle"))
            )
        ws.send('42["telemetry",null]')  # manual frames are not recorded
        assert ws.recv() == '42["manual",{}]'
        ws.close()
    finally:
        stop.set()
        thread.join(10)

    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 1 and files[0].name.startswith("drive-")
    assert not list(tmp_path.glob(".*partial*"))
    with RecordingReader(files[0]) as rec:
        assert rec.topics() == sorted(
            [CAMERA_FRONT, STEERING, KINEMATICS, CONTROLS, MODEL_STEERING]
        )
        got = {t: list(rec.messages([t])) for t in rec.topics()}
        assert rec.provenance().source_format == "udacity-drive"
    assert len(got[CAMERA_FRONT]) == len(sent)
    times = [m.log_time_ns for m in got[CAMERA_FRONT]]
    assert times == sorted(times)
    for i, (jpeg, steer, throttle, speed) in enumerate(sent):
        assert got[CAMERA_FRONT][i].value.data == jpeg  # passed through untouched
        assert got[CAMERA_FRONT][i].value.format == "jpeg"
        assert got[STEERING][i].value == {"angle_deg": pytest.approx(steer), "frame": "road_wheel"}
        kin = got[KINEMATICS][i].value
        assert kin["speed_mps"] == pytest.approx(speed * 0.44704, abs=1e-6)
        assert kin["heading_deg"] is None
        ctl = got[CONTROLS][i].value
        assert ctl["throttle"] == pytest.approx(throttle)
        prev_cmd = answers[i - 1][1] if i else None
        assert ctl["brake"] == (None if i == 0 else pytest.approx(max(0.0, -prev_cmd), abs=1e-5))
        model = got[MODEL_STEERING][i].value
        assert model["model_id"] == "test-policy" and model["frame"] == "road_wheel"
        assert np.clip(model["angle_deg"] / 25, -1, 1) == pytest.approx(answers[i][0], abs=1e-5)
    # the fastest speeds are above 9 mph: the PI controller braked, and the recording shows it
    assert any(c.value["brake"] for c in got[CONTROLS][1:])


def test_recorder_that_saw_nothing_writes_nothing(tmp_path):
    rec = DriveRecorder(tmp_path, "m")
    rec.close()
    assert list(tmp_path.iterdir()) == []
