"""A client that behaves on the wire as the Udacity simulator's Unity client does, driving a
car of the built-in simulator instead of the Unity one.

What it copies from SocketIOComponent.cs and CommandServer.cs, quirks included:
- a bare WebSocket to `/socket.io/?EIO=4&transport=websocket`, no Origin, no polling;
- "open" fires twice, on the WebSocket open and on the Engine.IO OPEN packet, and each sends
  one telemetry event, so two exchanges are in flight from then on;
- no Socket.IO CONNECT; an engine PING (`2`) as soon as it is connected and every 25 s after
  each PONG, closing when none comes within 60 s; a server PING is answered with PONG;
- one telemetry per `steer` or `manual` received; `steer` fields are read with
  `float.Parse(field.str)` in the client's culture, so a number instead of a string (no `.str`)
  throws and no telemetry follows: the car stalls, as the real one does;
- telemetry values written with `ToString("N4")` in the client's culture; `null` while the
  user drives by hand; the image a base64 JPEG (Unity's EncodeToJPG quality 75);
- on leaving, `41` then `1`.
"""

from __future__ import annotations

import base64
import json
import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import cv2
import numpy as np

from atn_sim.udacity.protocol import (
    DEFAULT_URL,
    ENGINE_CLOSE,
    ENGINE_MESSAGE,
    ENGINE_OPEN,
    ENGINE_PING,
    ENGINE_PONG,
    MAX_STEER_DEG,
    SOCKET_DISCONNECT,
    SOCKET_EVENT,
    decode_packet,
    dotnet_float_parse,
    encode_event,
    format_n4,
    unity_object,
)
from schemas.constants import MPH_PER_MPS

log = logging.getLogger("atn_sim.udacity.client")

UNITY_JPEG_QUALITY = 75


class Car(Protocol):
    """What the client needs of a simulated car; world time advances only in `advance()`."""

    def observe(self) -> tuple[np.ndarray, float, float, float]:
        """(front camera RGB (160, 320, 3), road-wheel angle deg, throttle input, speed mph)."""
        ...

    def command(self, steering_norm: float, throttle: float) -> None:
        """Set the inputs CarRemoteControl would: steering [-1, 1], throttle (negative brakes)."""
        ...

    def advance(self) -> None:
        """Step the world by one telemetry period."""
        ...


class SimCar:
    """The built-in `atn_sim.Simulation` as the client's car: front ("center") camera, commands
    held for one telemetry period `dt_s` (the world steps once per telemetry sent)."""

    def __init__(self, sim, dt_s: float = 1 / 15) -> None:
        self.sim = sim
        self.dt_s = dt_s
        self.steering_norm = 0.0
        self.throttle = 0.0

    def observe(self) -> tuple[np.ndarray, float, float, float]:
        st = self.sim.state
        # CarController.AccelInput: the throttle pedal only, [0, 1]
        return self.sim.render("center"), st.steering_deg, st.throttle, st.speed_mps * MPH_PER_MPS

    def command(self, steering_norm: float, throttle: float) -> None:
        # CarController.Move clamps both to [-1, 1]
        self.steering_norm = min(max(steering_norm, -1.0), 1.0)
        self.throttle = min(max(throttle, -1.0), 1.0)

    def advance(self) -> None:
        self.sim.step(self.steering_norm * MAX_STEER_DEG, self.throttle, self.dt_s)


def telemetry_frame(
    rgb: np.ndarray,
    steering_deg: float,
    throttle: float,
    speed_mph: float,
    culture: str = "en-US",
    quality: int = UNITY_JPEG_QUALITY,
) -> str:
    """One telemetry text frame exactly as CommandServer.EmitTelemetry writes it."""
    ok, jpg = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    fields = {
        "steering_angle": format_n4(steering_deg, culture),
        "throttle": format_n4(throttle, culture),
        "speed": format_n4(speed_mph, culture),
        "image": base64.b64encode(jpg.tobytes()).decode("ascii"),
    }
    return encode_event("telemetry", unity_object(fields))


MANUAL_TELEMETRY = encode_event("telemetry", unity_object(None))


@dataclass
class ClientReport:
    """What one session did, counted on the client side."""

    telemetry_sent: int = 0
    manual_sent: int = 0
    steers: list[tuple[float, float]] = field(default_factory=list)
    manual_received: int = 0
    pings_sent: int = 0
    pongs_received: int = 0
    server_pings: int = 0
    stalled: str | None = None
    closed_by_server: bool = False
    sid: str | None = None


class UnityClient:
    """Drives `car` through a server for `frames` telemetry frames (see the module doc)."""

    def __init__(
        self,
        car: Car,
        url: str = DEFAULT_URL,
        culture: str = "en-US",
        ping_interval_s: float = 25.0,
        ping_timeout_s: float = 60.0,
        stall_timeout_s: float = 10.0,
        manual: Callable[[int], bool] | None = None,
    ) -> None:
        self.car = car
        self.url = url
        self.culture = culture
        self.ping_interval_s = ping_interval_s
        self.ping_timeout_s = ping_timeout_s
        self.stall_timeout_s = stall_timeout_s
        self.manual = manual or (lambda i: False)
        self.report = ClientReport()
        self._ws = None
        self._index = 0  # telemetry events emitted so far (= world steps + 1)
        self._pong = threading.Event()
        self._done = threading.Event()

    # -- the wire ------------------------------------------------------------------------

    def _send(self, text: str) -> None:
        self._ws.send(text)

    def _emit_telemetry(self) -> None:
        """CommandServer.EmitTelemetry; the world steps between consecutive frames."""
        if self._index > 0:
            self.car.advance()
        i = self._index
        self._index += 1
        if self.manual(i):
            self._send(MANUAL_TELEMETRY)
            self.report.manual_sent += 1
            return
        rgb, steer_deg, throttle, speed = self.car.observe()
        self._send(telemetry_frame(rgb, steer_deg, throttle, speed, self.culture))
        self.report.telemetry_sent += 1

    def _ping_loop(self) -> None:
        """SocketIOComponent.RunPingThread: ping, wait for the pong, sleep, again."""
        while not self._done.is_set():
            self._pong.clear()
            try:
                self._send(ENGINE_PING)
            except Exception:
                return
            self.report.pings_sent += 1
            if not self._pong.wait(self.ping_timeout_s):
                if not self._done.is_set():
                    log.warning("no pong within %.0f s: closing", self.ping_timeout_s)
                    self.report.stalled = "no pong"
                    self._done.set()
                    self._ws.close()
                return
            self._done.wait(self.ping_interval_s)

    def _on_steer(self, data: object) -> bool:
        """CommandServer.OnSteer; False where Unity would throw and send nothing."""
        try:
            steer = data.get("steering_angle")  # type: ignore[union-attr]
            throttle = data.get("throttle")  # type: ignore[union-attr]
            if not isinstance(steer, str) or not isinstance(throttle, str):
                raise TypeError("field is not a string (JSONObject.str is null)")
            s = dotnet_float_parse(steer, self.culture)
            t = dotnet_float_parse(throttle, self.culture)
        except (AttributeError, TypeError, ValueError) as exc:
            log.warning("steer handler threw (%s): no telemetry follows", exc)
            return False
        self.car.command(s, t)
        self.report.steers.append((s, t))
        return True

    def _handle(self, text: str) -> None:
        try:
            pkt = decode_packet(text)
        except ValueError as exc:
            log.warning("undecodable frame ignored (%s)", exc)
            return
        if pkt.engine == ENGINE_OPEN:
            self.report.sid = json.loads(pkt.payload).get("sid")
            self._emit_telemetry()  # the second "open"
        elif pkt.engine == ENGINE_PING:
            self.report.server_pings += 1
            self._send(ENGINE_PONG)
        elif pkt.engine == ENGINE_PONG:
            self.report.pongs_received += 1
            self._pong.set()
        elif pkt.engine == ENGINE_CLOSE:
            self.report.closed_by_server = True
        elif pkt.engine == ENGINE_MESSAGE and pkt.socket == SOCKET_EVENT:
            if pkt.event == "steer":
                if self._on_steer(pkt.data):
                    self._emit_telemetry()
            elif pkt.event == "manual":
                self.report.manual_received += 1
                self._emit_telemetry()

    # -- a session -------------------------------------------------------------------------

    def run(
        self,
        frames: int | None,
        progress: Callable[[int], None] | None = None,
        until: Callable[[], bool] | None = None,
    ) -> ClientReport:
        """Connect, drive until `frames` telemetry events are sent and answered (None: no
        limit) or `until()` holds after an answer (e.g. a distance driven), leave.

        Ends early, with `report.stalled` saying why, when the server stops answering for
        `stall_timeout_s` or closes the connection.
        """
        import websocket

        self._ws = websocket.create_connection(
            self.url, suppress_origin=True, timeout=self.stall_timeout_s
        )
        pinger = threading.Thread(target=self._ping_loop, name="unity-ping", daemon=True)
        try:
            pinger.start()
            self._emit_telemetry()  # the first "open": the WebSocket itself opened
            answered = 0
            limit = float("inf") if frames is None else frames
            while answered < limit and not self._done.is_set():
                try:
                    text = self._ws.recv()
                except websocket.WebSocketTimeoutException:
                    self.report.stalled = f"no answer within {self.stall_timeout_s:.0f} s"
                    break
                except (websocket.WebSocketConnectionClosedException, OSError):
                    self.report.stalled = self.report.stalled or "connection closed"
                    break
                if not text:
                    self.report.stalled = "connection closed"
                    break
                before = len(self.report.steers) + self.report.manual_received
                self._handle(text)
                after = len(self.report.steers) + self.report.manual_received
                if after > before:
                    answered = after
                    if progress is not None:
                        progress(answered)
                    if until is not None and until():
                        break
        finally:
            self._done.set()
            self._leave()
            pinger.join(timeout=1.0)
        return self.report

    def _leave(self) -> None:
        """SocketIOComponent.Close: Socket.IO DISCONNECT, Engine.IO CLOSE, then the socket."""
        try:
            self._send(ENGINE_MESSAGE + SOCKET_DISCONNECT)
            self._send(ENGINE_CLOSE)
        except Exception:
            pass
        self._ws.close()
