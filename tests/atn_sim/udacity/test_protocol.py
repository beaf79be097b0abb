"""The Udacity autonomous-mode protocol over a real loopback socket, spoken by a raw WebSocket
the way the simulator's Unity client speaks it (FORMATS.md): no polling, no CONNECT, client
pings, string fields in N4 format, decimal commas, `null` telemetry while driving by hand."""

from __future__ import annotations

import base64
import json
import logging
import os
import threading

import cv2
import numpy as np
import pytest
import websocket

from atn_sim.udacity.protocol import (
    URL_PATH,
    decode_packet,
    dotnet_float_parse,
    encode_event,
    format_n4,
    parse_number,
    unity_object,
)
from atn_sim.udacity.server import DriveConfig, DriveServer, Pilot, _fast_unmask

# -- the .NET side of the wire ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("value", "culture", "text"),
    [
        (0.0, "en-US", "0.0000"),
        (-0.00001, "en-US", "0.0000"),  # rounds to zero and loses its sign
        (0.12345, "en-US", "0.1235"),  # half away from zero
        (-2.5, "de-DE", "-2,5000"),
        (1234.56789, "en-US", "1,234.5680"),  # seven significant digits, then grouped
        (1234.56789, "de-DE", "1.234,5680"),
        (1234.5, "fr-FR", "1\u00a0234,5000"),
        (30.19, "en-US", "30.1900"),
    ],
)
def test_format_n4(value, culture, text):
    assert format_n4(value, culture) == text


def test_float_parse_reads_the_other_locale_as_thousands():
    """Why a server must answer in the client's locale: "0.1234" is 1234 to a German client."""
    assert dotnet_float_parse("0.1234", "de-DE") == 1234.0
    assert dotnet_float_parse("0,1234", "en-US") == 1234.0
    assert dotnet_float_parse("0,1234", "de-DE") == pytest.approx(0.1234)
    assert dotnet_float_parse("-1.5e-3", "en-US") == pytest.approx(-0.0015)
    with pytest.raises(ValueError):
        dotnet_float_parse("abc", "en-US")
    with pytest.raises(TypeError):
        dotnet_float_parse(None, "en-US")


@pytest.mark.parametrize(
    ("text", "value", "decimal"),
    [
        ("0,1234", 0.1234, ","),
        ("-3.2500", -3.25, "."),
        ("1,234.5678", 1234.5678, "."),
        ("1.234,5678", 1234.5678, ","),
        ("1\u00a0234,5000", 1234.5, ","),
        ("\u22121,5000", -1.5, ","),
    ],
)
def test_parse_number_any_culture(text, value, decimal):
    v, d = parse_number(text)
    assert v == pytest.approx(value) and d == decimal


def test_unity_encoding_is_byte_for_byte():
    fields = {"steering_angle": "-1,2500", "throttle": "0,0000", "speed": "9,0000", "image": "/9j+"}
    assert encode_event("telemetry", unity_object(fields)) == (
        '42["telemetry",{"steering_angle":"-1,2500","throttle":"0,0000",'
        '"speed":"9,0000","image":"/9j+"}]'
    )
    assert encode_event("telemetry", unity_object(None)) == '42["telemetry",null]'
    pkt = decode_packet('42["steer",{"steering_angle":"0.1","throttle":"0.2"}]')
    assert (pkt.event, pkt.data) == ("steer", {"steering_angle": "0.1", "throttle": "0.2"})


def test_fast_unmask_matches_eventlet():
    from atn_sim.udacity import server

    server._import_eventlet()
    original = server._original_unmask
    assert original is not None and original is not _fast_unmask
    data = os.urandom(1001)
    for mask in ((1, 2, 3, 250), b"\x9a\x00\xff\x10"):
        for offset in (0, 1, 3, 6):
            assert _fast_unmask(data, mask, 777, offset) == original(data, mask, 777, offset)


# -- a server on loopback ---------------------------------------------------------------------


def brightness_policy(rgb: np.ndarray, kinematics: dict) -> float:
    """Steer towards the brighter half of the frame: a real, deterministic function of pixels."""
    left = rgb[:, :160].astype(np.float32).mean()
    right = rgb[:, 160:].astype(np.float32).mean()
    return float(20.0 * (right - left) / 255.0)


def jpeg_b64(left: int = 60, right: int = 200) -> str:
    img = np.zeros((160, 320, 3), np.uint8)
    img[:, :160], img[:, 160:] = left, right
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 75])
    assert ok
    return base64.b64encode(buf.tobytes()).decode()


IMAGE = jpeg_b64()


def telemetry(steer="0.0000", throttle="0.0000", speed="0.0000", image=IMAGE) -> str:
    fields = {"steering_angle": steer, "throttle": throttle, "speed": speed, "image": image}
    return encode_event("telemetry", unity_object(fields))


@pytest.fixture(scope="module")
def server():
    srv = DriveServer(lambda: Pilot(brightness_policy, DriveConfig(speed_mph=9.0)), port=0)
    ready, stop = threading.Event(), threading.Event()
    thread = threading.Thread(target=srv.serve, args=(ready, stop), daemon=True)
    thread.start()
    assert ready.wait(10)
    yield srv
    stop.set()
    thread.join(10)


def connect(srv: DriveServer) -> websocket.WebSocket:
    """Exactly the simulator's request: a bare WebSocket upgrade, EIO=4, no Origin."""
    ws = websocket.create_connection(
        f"ws://127.0.0.1:{srv.port}{URL_PATH}", suppress_origin=True, timeout=5
    )
    opening = ws.recv()
    assert opening.startswith("0")
    handshake = json.loads(opening[1:])
    assert handshake["upgrades"] == [] and handshake["sid"]
    assert ws.recv() == "40"  # the server connects the namespace itself
    return ws


def steer_of(frame: str, culture: str = "en-US") -> tuple[float, float]:
    pkt = decode_packet(frame)
    assert pkt.event == "steer", frame[:80]
    s, t = pkt.data["steering_angle"], pkt.data["throttle"]
    assert isinstance(s, str) and isinstance(t, str)  # or the simulator drops them and stalls
    return dotnet_float_parse(s, culture), dotnet_float_parse(t, culture)


def test_binds_loopback_by_default(server):
    assert server.host == "127.0.0.1" and server.bound[0] == "127.0.0.1"


def test_lock_step_without_connect_packet(server):
    ws = connect(server)
    try:
        ws.send(telemetry())  # no 40 was ever sent
        steer, throttle = steer_of(ws.recv())
        expected = brightness_policy(cv2.cvtColor(_decoded(IMAGE), cv2.COLOR_BGR2RGB), {}) / 25
        assert steer == pytest.approx(expected, abs=1e-5) and steer > 0.3
        assert throttle == pytest.approx(0.1 * 9 + 0.002 * 9, abs=1e-5)  # PI from 0 towards 9
        ws.send(telemetry(speed="12.0000"))
        _, throttle = steer_of(ws.recv())
        assert throttle < 0  # above the set speed: brake
    finally:
        ws.close()


def _decoded(b64: str) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(base64.b64decode(b64), np.uint8), cv2.IMREAD_COLOR)


def test_client_pings_are_answered_between_events(server):
    ws = connect(server)
    try:
        for _ in range(3):
            ws.send("2")
            assert ws.recv() == "3"
            ws.send(telemetry())
            steer_of(ws.recv())
        ws.send("2probe")
        assert ws.recv() == "3probe"
    finally:
        ws.close()


def test_manual_driving_is_answered_with_manual(server):
    ws = connect(server)
    try:
        for empty in ('42["telemetry",null]', '42["telemetry",{}]', '42["telemetry"]'):
            ws.send(empty)
            assert ws.recv() == '42["manual",{}]'
        ws.send(telemetry())
        steer_of(ws.recv())
    finally:
        ws.close()


def test_decimal_commas_are_read_and_answered_in_kind(server):
    ws = connect(server)
    try:
        ws.send(telemetry("-1,2500", "0,5000", "4,5000"))
        frame = ws.recv()
        data = decode_packet(frame).data
        assert "," in data["throttle"] and "." not in data["throttle"]
        _, throttle = steer_of(frame, "de-DE")
        assert throttle == pytest.approx(0.1 * 4.5 + 0.002 * 4.5, abs=1e-5)
        # thousands separators (N4 groups them) in either locale
        ws.send(telemetry(speed="1.234,0000"))
        _, throttle = steer_of(ws.recv(), "de-DE")
        assert throttle == -1.0
        ws.send(telemetry(speed="1,234.0000"))
        _, throttle = steer_of(ws.recv(), "en-US")
        assert throttle == -1.0
    finally:
        ws.close()


def _coasting(frame: str, culture: str = "en-US") -> bool:
    _, throttle = steer_of(frame, culture)
    return throttle == 0.0


@pytest.mark.parametrize(
    ("bad", "why"),
    [
        (telemetry(image="not base64!!"), "base64"),
        (telemetry(image=base64.b64encode(b"GIF89a").decode()), "JPEG"),
        (telemetry(image=base64.b64encode(b"\xff\xd8\xff\xe0garbage").decode()), "decodable"),
        ('42["telemetry",{"steering_angle":"0.0000","speed":"1.0000"}]', "lacks"),
        ('42["telemetry","abc"]', "not an object"),
        (telemetry(speed="fast"), "not a number"),
        (telemetry(speed="NaN"), "not a number"),
        (telemetry(image="A" * (10 << 20)), "exceeds"),
    ],
    ids=["base64", "gif", "broken-jpeg", "missing", "string", "speed", "nan", "10MB"],
)
def test_malformed_telemetry_is_answered_with_a_warning(server, caplog, bad, why):
    ws = connect(server)
    try:
        with caplog.at_level(logging.WARNING, logger="atn_sim.udacity"):
            ws.send(bad)
            assert _coasting(ws.recv())
        assert any(why in r.getMessage() for r in caplog.records), caplog.text
        ws.send(telemetry())
        steer, _ = steer_of(ws.recv())
        assert steer > 0.3  # still driving
    finally:
        ws.close()


def test_numbers_instead_of_strings_are_accepted_with_a_warning(server, caplog):
    ws = connect(server)
    try:
        with caplog.at_level(logging.WARNING, logger="atn_sim.udacity"):
            ws.send(
                encode_event(
                    "telemetry",
                    json.dumps({"steering_angle": 0, "throttle": 0.1, "speed": 9, "image": IMAGE}),
                )
            )
            steer, throttle = steer_of(ws.recv())
        assert steer > 0.3 and throttle == pytest.approx(0.0)
        assert "JSON number" in caplog.text
    finally:
        ws.close()


def test_undecodable_packets_are_skipped_and_the_server_goes_on(server, caplog):
    ws = connect(server)
    try:
        with caplog.at_level(logging.WARNING, logger="atn_sim.udacity"):
            ws.send("42not json")
            ws.send('42["telemetry",{"image":')
            ws.send(telemetry())
            steer_of(ws.recv())  # the next answer is to the good telemetry
        assert caplog.text.count("undecodable packet skipped") == 2
    finally:
        ws.close()


def test_an_abrupt_disconnect_leaves_the_server_running(server):
    ws = connect(server)
    ws.send(telemetry())
    ws.sock.close()  # no CLOSE packet, no close frame
    ws = connect(server)
    try:
        ws.send(telemetry())
        steer_of(ws.recv())
    finally:
        ws.close()


def test_oversized_frame_closes_only_its_connection():
    srv = DriveServer(lambda: Pilot(brightness_policy), port=0, max_frame_bytes=1 << 16)
    ready, stop = threading.Event(), threading.Event()
    thread = threading.Thread(target=srv.serve, args=(ready, stop), daemon=True)
    thread.start()
    assert ready.wait(10)
    try:
        ws = connect(srv)
        ws.send(telemetry(image="A" * (1 << 17)))
        with pytest.raises((websocket.WebSocketConnectionClosedException, ConnectionError)):
            for _ in range(3):
                if not ws.recv():
                    raise websocket.WebSocketConnectionClosedException()
        ws = connect(srv)
        ws.send(telemetry())
        steer_of(ws.recv())
        ws.close()
    finally:
        stop.set()
        thread.join(10)
