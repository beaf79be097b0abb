"""Reading recordings of the layout: summary, provenance and messages by topic and time range.

Built on mcap's SeekingReader, which uses the chunk index to seek to the chunks that overlap a
time range instead of scanning the file.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Schema

from atn_data.errors import BadFieldError, NoCameraError, NotARecordingError
from atn_data.layout import (
    CAMERA_FRONT,
    CAMERA_TOPICS,
    IMAGE_SCHEMA,
    IMAGE_TOPICS,
    JSON_TOPICS,
    PROVENANCE,
    Provenance,
)

MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class Image:
    """A decoded `foxglove.CompressedImage`: the encoded bytes and their format."""

    data: bytes
    format: str


@dataclass(frozen=True)
class Message:
    """One message of a recording, its payload decoded (dict for JSON, Image for images)."""

    topic: str
    log_time_ns: int
    value: Any


class PayloadError(ValueError):
    """A message's bytes are not what its topic carries; callers name the file."""


def decode_image(data: bytes) -> CompressedImage:
    """A `foxglove.CompressedImage` payload, or PayloadError."""
    try:
        return CompressedImage.FromString(data)
    except DecodeError as exc:
        raise PayloadError(f"not a foxglove.CompressedImage ({exc})") from exc


_FAST_JSON = msgspec.json.Decoder()


def decode_object(data: bytes) -> dict[str, Any]:
    """A JSON-object payload (steering, kinematics, controls), or PayloadError.

    msgspec decodes it first (a seventh of json.loads' time for a kinematics message, the
    same values to the bit); whatever it refuses (a NaN, a number out of range, bad bytes)
    goes through json.loads as before, which accepts it or names what is wrong."""
    try:
        obj = _FAST_JSON.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError, UnicodeDecodeError):
        obj = _json_object(data)
    if not isinstance(obj, dict):
        raise PayloadError(f"a JSON {type(obj).__name__}, not an object")
    return obj


def _json_object(data: bytes) -> Any:
    try:
        return json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise PayloadError(f"not UTF-8 (byte 0x{data[exc.start]:02x} at {exc.start})") from exc
    except json.JSONDecodeError as exc:
        raise PayloadError(f"not JSON ({exc.msg} at {exc.pos})") from exc


def payload_error(path: Path, topic: str, log_time_ns: int, exc: PayloadError) -> BadFieldError:
    """One line naming the file, the topic and the message's time."""
    return BadFieldError(path, f"{topic} message at {log_time_ns} ns is {exc}")


def decode_payload(topic: str, data: bytes) -> Any:
    """Decode a message payload of the layout by its topic (PayloadError if it is not one)."""
    if topic in IMAGE_TOPICS:
        msg = decode_image(data)
        return Image(msg.data, msg.format)
    return decode_object(data)


def check_channels(path: Path, summary: Any) -> None:
    """Every channel of the layout's topics carries the layout's schema and encoding: a ROS
    image on /camera/front, say, is refused here, before any payload is read."""
    for ch in summary.channels.values():
        schema = summary.schemas.get(ch.schema_id)
        name = schema.name if schema is not None else ""
        if ch.topic in IMAGE_TOPICS:
            ok = ch.message_encoding == "protobuf" and name == IMAGE_SCHEMA
            want = f"protobuf {IMAGE_SCHEMA}"
        elif ch.topic in JSON_TOPICS:
            ok, want = ch.message_encoding == "json", "json"
        else:
            continue
        if not ok:
            got = f"{ch.message_encoding} {name}".strip()
            raise BadFieldError(path, f"{ch.topic} carries {got}, not {want}")


class RecordingReader:
    """An open recording. Use as a context manager; raises NotARecordingError for anything that
    is not an MCAP file of this layout."""

    def __init__(self, path: str | Path, require_camera: bool = True) -> None:
        self.path = Path(path)
        self._require_camera = require_camera
        self._file = None

    def __enter__(self) -> RecordingReader:
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed in __exit__
        except OSError as exc:
            raise NotARecordingError(self.path, f"cannot open: {exc.strerror}") from exc
        try:
            self._open()
        except BaseException:
            self._file.close()
            raise
        return self

    def _open(self) -> None:
        if self._file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise NotARecordingError(self.path, "not an MCAP file (bad magic)")
        self._file.seek(0)
        self._reader = SeekingReader(self._file)
        try:
            summary = self._reader.get_summary()
        except (McapError, ValueError, EOFError, OSError) as exc:
            raise NotARecordingError(self.path, f"damaged or truncated MCAP ({exc})") from exc
        if summary is None or summary.statistics is None:
            raise NotARecordingError(self.path, "MCAP without a summary (truncated?)")
        self.summary = summary
        check_channels(self.path, summary)
        self.channels = {ch.topic: ch for ch in summary.channels.values()}
        known = set(JSON_TOPICS) | set(IMAGE_TOPICS)
        if not self.channels.keys() & known:
            raise NotARecordingError(self.path, "MCAP file has none of the atn-data topics")
        if self._require_camera and not self.channels.keys() & set(CAMERA_TOPICS):
            raise NoCameraError(self.path, "recording has no camera channel")

    def __exit__(self, *exc: object) -> None:
        self._file.close()

    # -- summary ------------------------------------------------------------------------------

    def topics(self) -> list[str]:
        return sorted(self.channels)

    def message_count(self, topic: str) -> int:
        ch = self.channels.get(topic)
        if ch is None:
            return 0
        return self.summary.statistics.channel_message_counts.get(ch.id, 0)

    def schema_of(self, topic: str) -> Schema:
        return self.summary.schemas[self.channels[topic].schema_id]

    @property
    def start_ns(self) -> int:
        return self.summary.statistics.message_start_time

    @property
    def end_ns(self) -> int:
        return self.summary.statistics.message_end_time

    def metadata(self) -> dict[str, dict[str, str]]:
        return {m.name: dict(m.metadata) for m in self._reader.iter_metadata()}

    def provenance(self) -> Provenance | None:
        meta = self.metadata().get(PROVENANCE)
        return Provenance.from_metadata(meta) if meta else None

    @property
    def camera_topic(self) -> str:
        """The front camera if present, else the first camera channel."""
        if CAMERA_FRONT in self.channels:
            return CAMERA_FRONT
        return next(t for t in CAMERA_TOPICS if t in self.channels)

    # -- messages -----------------------------------------------------------------------------

    def messages(
        self,
        topics: Iterable[str] | None = None,
        start_ns: int | None = None,
        end_ns: int | None = None,
        decode: bool = True,
    ) -> Iterator[Message]:
        """Messages in log-time order, optionally limited to topics and [start_ns, end_ns)."""
        wanted = [t for t in topics if t in self.channels] if topics is not None else None
        if wanted is not None and not wanted:
            return
        try:
            for _schema, channel, message in self._reader.iter_messages(
                topics=wanted, starting_at=start_ns, ending_before=end_ns, log_time_order=True
            ):
                value = message.data
                if decode:
                    try:
                        value = decode_payload(channel.topic, message.data)
                    except PayloadError as exc:
                        t = message.log_time
                        raise payload_error(self.path, channel.topic, t, exc) from exc
                yield Message(channel.topic, message.log_time, value)
        except (McapError, ValueError, EOFError, OSError) as exc:
            raise NotARecordingError(self.path, f"damaged MCAP data ({exc})") from exc
