"""The Udacity simulator's autonomous-mode protocol, as its Unity client speaks it.

Read off udacity/self-driving-car-sim (SocketIOComponent.cs, Encoder.cs, Decoder.cs,
JSONObject.cs, CommandServer.cs); FORMATS.md, "Udacity simulator autonomous mode", sums it up.
The client opens a bare WebSocket (no polling handshake) and speaks Engine.IO v3 framing
although its URL says EIO=4; events are text frames `42["name",{...}]` whose values are
strings written with .NET `ToString("N4")` in the user's locale.

Written by hand because no library speaks this dialect: python-socketio 5 refuses it, and the
Unity JSONObject writer and .NET number formats have no Python counterpart.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
from dataclasses import dataclass
from decimal import ROUND_HALF_EVEN, ROUND_HALF_UP, Decimal
from typing import Any

import numpy as np

from schemas.constants import MPH_TO_MPS, UDACITY_MAX_STEER_DEG

DEFAULT_PORT = 4567
URL_PATH = "/socket.io/?EIO=4&transport=websocket"
DEFAULT_URL = f"ws://127.0.0.1:{DEFAULT_PORT}{URL_PATH}"

# Engine.IO v3 packet types (first character of a frame) and the Socket.IO EVENT type.
ENGINE_OPEN, ENGINE_CLOSE, ENGINE_PING, ENGINE_PONG, ENGINE_MESSAGE = "0", "1", "2", "3", "4"
SOCKET_CONNECT, SOCKET_DISCONNECT, SOCKET_EVENT = "0", "1", "2"

MAX_STEER_DEG = UDACITY_MAX_STEER_DEG  # CarController.m_MaximumSteerAngle: normalised 1.0
IMAGE_SHAPE = (160, 320, 3)
TELEMETRY_FIELDS = ("steering_angle", "throttle", "speed", "image")
# A 320x160 JPEG is 5-40 KB; anything far above is not a camera frame.
DEFAULT_MAX_IMAGE_BYTES = 1 << 20


class TelemetryError(ValueError):
    """A telemetry event that cannot be used; the message says what is wrong with it."""


# -- .NET number formats ----------------------------------------------------------------------


@dataclass(frozen=True)
class Culture:
    """The parts of a .NET NumberFormatInfo that "N4" and float.Parse use."""

    name: str
    decimal: str
    group: str
    negative: str = "-"


CULTURES = {
    "en-US": Culture("en-US", ".", ","),
    "de-DE": Culture("de-DE", ",", "."),
    # Mono (Unity 5) writes a no-break space between groups in fr-FR.
    "fr-FR": Culture("fr-FR", ",", "\u00a0"),
}


def culture(name: str) -> Culture:
    try:
        return CULTURES[name]
    except KeyError:
        raise ValueError(f"unknown culture {name!r}; known: {', '.join(CULTURES)}") from None


def format_n4(value: float, culture_name: str = "en-US") -> str:
    """`((float)value).ToString("N4")` as Mono/.NET Framework writes it.

    A Single is first cut to 7 significant digits, then rounded half away from zero to four
    decimals; thousands are grouped by three; a value that rounds to zero loses its sign.
    """
    c = culture(culture_name)
    v = float(np.float32(value))
    if math.isnan(v):
        return "NaN"
    if math.isinf(v):
        return "Infinity" if v > 0 else f"{c.negative}Infinity"
    d = Decimal(v)
    if d != 0:
        d = d.quantize(Decimal(1).scaleb(d.adjusted() - 6), rounding=ROUND_HALF_EVEN)
    d = d.quantize(Decimal("0.0001"), rounding=ROUND_HALF_UP)
    sign = c.negative if d < 0 else ""
    whole, frac = f"{abs(d):.4f}".split(".")
    groups = []
    while len(whole) > 3:
        groups.insert(0, whole[-3:])
        whole = whole[:-3]
    groups.insert(0, whole)
    return f"{sign}{c.group.join(groups)}{c.decimal}{frac}"


_PLAIN_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def dotnet_float_parse(text: str, culture_name: str = "en-US") -> float:
    """`float.Parse(text)` in a culture (NumberStyles.Float | AllowThousands).

    Group separators are skipped anywhere in the integer part, so an en-US client reads
    "0,1234" as 1234: the reason a server must answer in the client's own locale.
    """
    if text is None:
        raise TypeError("float.Parse(null)")  # ArgumentNullException in .NET
    c = culture(culture_name)
    s = text.strip(" \t\r\n")
    if c.negative != "-" and s.startswith(c.negative):
        s = "-" + s[len(c.negative) :]
    whole, sep, frac = s.partition(c.decimal)
    s = whole.replace(c.group, "") + ("." + frac if sep else "")
    if not _PLAIN_NUMBER.fullmatch(s):
        raise ValueError(f"FormatException: {text!r} in {c.name}")
    return float(np.float32(float(s)))


_SPACES = str.maketrans("", "", " \u00a0\u202f'\u2019")


def parse_number(value: Any) -> tuple[float, str]:
    """A telemetry number from any culture: (value, decimal separator seen).

    "N4" always writes four decimals, so a lone separator is the decimal one; when both '.'
    and ',' occur the last is. Returns '.' when the text has no separator at all.
    """
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise TelemetryError(f"expected a number as a string, got {type(value).__name__}")
    if not isinstance(value, str):
        v = float(value)
        if not math.isfinite(v):
            raise TelemetryError(f"number {value!r} is not finite")
        return v, "."
    s = value.strip().translate(_SPACES).replace("\u2212", "-")
    dots, commas = s.count("."), s.count(",")
    if dots and commas:
        dec = "." if s.rfind(".") > s.rfind(",") else ","
    elif dots == 1 or commas == 1:
        dec = "." if dots else ","
    else:
        dec = "."  # no separator, or several of one kind: thousands only
    group = "," if dec == "." else "."
    plain = s.replace(group, "").replace(dec, ".")
    if not _PLAIN_NUMBER.fullmatch(plain):
        raise TelemetryError(f"{value[:40]!r} is not a number")
    v = float(plain)
    if not math.isfinite(v):
        raise TelemetryError(f"{value[:40]!r} is not finite")
    return v, dec


def format_command(value: float, decimal: str = ".") -> str:
    """A command value as the client's float.Parse reads it: fixed point, no groups, no
    exponent, in the decimal separator the client's own telemetry used."""
    text = f"{float(value):.6f}"
    if text.startswith("-") and float(text) == 0.0:
        text = text[1:]
    return text.replace(".", decimal)


# -- Unity JSONObject and the Socket.IO framing ----------------------------------------------


def unity_object(fields: dict[str, str] | None) -> str:
    """`new JSONObject(Dictionary<string,string>).ToString()`: insertion order, no spaces,
    strings written without escaping; `new JSONObject()` (no fields) is `null`."""
    if fields is None:
        return "null"
    return "{" + ",".join(f'"{k}":"{v}"' for k, v in fields.items()) + "}"


def encode_event(name: str, data_json: str) -> str:
    """`SocketIOComponent.Emit(name, data)`: an Engine.IO MESSAGE holding a Socket.IO EVENT."""
    return f'{ENGINE_MESSAGE}{SOCKET_EVENT}["{name}",{data_json}]'


@dataclass(frozen=True)
class Packet:
    """One decoded frame: engine type, and for events the name and JSON data."""

    engine: str
    socket: str | None = None
    event: str | None = None
    data: Any = None
    payload: str = ""


def decode_packet(frame: str) -> Packet:
    """Split a text frame the way the Unity Decoder does; event data parsed as JSON.

    Raises ValueError for a frame that is not Engine.IO at all.
    """
    if not frame or frame[0] not in "0123456":
        raise ValueError(f"not an Engine.IO packet: {frame[:40]!r}")
    engine = frame[0]
    if engine != ENGINE_MESSAGE:
        return Packet(engine, payload=frame[1:])
    sock = frame[1:2] or None
    rest = frame[2:]
    if sock != SOCKET_EVENT or not rest:
        return Packet(engine, sock, payload=rest)
    body = rest.lstrip("0123456789")  # an ack id, if any
    arr = json.loads(body)
    if not isinstance(arr, list) or not arr or not isinstance(arr[0], str):
        raise ValueError(f"event packet without a name: {frame[:40]!r}")
    return Packet(engine, sock, arr[0], arr[1] if len(arr) > 1 else None, rest)


# -- telemetry, as a server reads it ----------------------------------------------------------


@dataclass(frozen=True)
class Telemetry:
    """One autonomous-mode telemetry event, decoded; numbers in the simulator's units."""

    steering_angle_deg: float  # current road-wheel angle, degrees, positive right
    throttle: float  # CarController.AccelInput, [0, 1]
    speed_mph: float
    image_jpeg: bytes  # exactly the bytes the client sent
    decimal: str  # the decimal separator of the client's locale
    warnings: tuple[str, ...] = ()

    @property
    def speed_mps(self) -> float:
        return self.speed_mph * MPH_TO_MPS


def is_manual(data: Any) -> bool:
    """While the user holds W or S the client sends `null` (CommandServer's
    `new JSONObject()`); `{}` is treated the same, as drive.py's `if data:` did."""
    return data is None or data == {}


def decode_image(b64: Any, max_bytes: int = DEFAULT_MAX_IMAGE_BYTES) -> bytes:
    """Base64 text to JPEG bytes, refusing what cannot be a camera frame before decoding it."""
    if not isinstance(b64, str):
        raise TelemetryError(f"image is {type(b64).__name__}, not base64 text")
    if len(b64) > (max_bytes * 4) // 3 + 4:
        raise TelemetryError(f"image of {len(b64)} base64 characters exceeds {max_bytes} bytes")
    try:
        jpeg = base64.b64decode(b64, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise TelemetryError(f"image is not valid base64 ({exc})") from None
    if not jpeg.startswith(b"\xff\xd8"):
        raise TelemetryError("image is not a JPEG (no SOI marker)")
    return jpeg


def parse_telemetry(data: Any, max_image_bytes: int = DEFAULT_MAX_IMAGE_BYTES) -> Telemetry:
    """Validate one non-empty telemetry payload; raise TelemetryError naming the problem.

    Numbers sent as JSON numbers instead of strings are accepted, with a warning.
    """
    if not isinstance(data, dict):
        raise TelemetryError(f"telemetry is {type(data).__name__}, not an object")
    missing = [k for k in TELEMETRY_FIELDS if k not in data]
    if missing:
        raise TelemetryError(f"telemetry lacks {', '.join(missing)}")
    warnings = []
    values = {}
    decimal = "."
    for key in ("steering_angle", "throttle", "speed"):
        raw = data[key]
        try:
            values[key], dec = parse_number(raw)
        except TelemetryError as exc:
            raise TelemetryError(f"{key}: {exc}") from None
        if isinstance(raw, str):
            decimal = dec if dec == "," else decimal
        else:
            warnings.append(f"{key} sent as a JSON number, not a string")
    jpeg = decode_image(data["image"], max_image_bytes)
    return Telemetry(
        values["steering_angle"],
        values["throttle"],
        values["speed"],
        jpeg,
        decimal,
        tuple(warnings),
    )


def steer_payload(steering_norm: float, throttle: float, decimal: str = ".") -> dict[str, str]:
    """The `steer` event's data: both fields strings, or the client drops them and stalls."""
    return {
        "steering_angle": format_command(steering_norm, decimal),
        "throttle": format_command(throttle, decimal),
    }


def normalise_steering(angle_deg: float) -> float:
    """Road-wheel degrees to the simulator's [-1, 1]."""
    return float(np.clip(angle_deg / MAX_STEER_DEG, -1.0, 1.0))
