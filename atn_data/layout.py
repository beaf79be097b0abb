"""The MCAP recording layout (docs/recording-layout.md): topics, payloads and the writer.

One file per clip; integer-nanosecond log times taken from the source; camera frames as
protobuf `foxglove.CompressedImage` (encoded in `atn_data.protobuf`) so Foxglove and Rerun open
them natively; everything else as JSON with a `jsonschema` schema from `schemas/`. The batched
path of `RecordingWriter.write_many` is `atn_data.chunk_writer`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import build_file_descriptor_set

import schemas
from atn_data.chunk_writer import ChunkWriter, Payload
from atn_data.direct_file import DirectFile
from atn_data.protobuf import encode_image, image_parts
from atn_data.safe_write import (
    GuardedFile,
    clear_stale,
    commit,
    ensure_folder,
    output_error,
    temp_path_for,
)

CAMERA_FRONT = "/camera/front"
CAMERA_LEFT = "/camera/left"
CAMERA_RIGHT = "/camera/right"
CAMERA_TOPICS = (CAMERA_FRONT, CAMERA_LEFT, CAMERA_RIGHT)
STEERING = "/vehicle/steering"
KINEMATICS = "/vehicle/kinematics"
CONTROLS = "/vehicle/controls"
POSITION = "/vehicle/position"  # only where the source has positions
LABELS = "/labels/segmentation"
MODEL_STEERING = "/model/steering"

IMAGE_SCHEMA = "foxglove.CompressedImage"
JSON_TOPICS = {
    STEERING: "atn_data.VehicleSteering",
    KINEMATICS: "atn_data.VehicleKinematics",
    CONTROLS: "atn_data.VehicleControls",
    MODEL_STEERING: "atn_data.ModelSteering",
    POSITION: "atn_data.VehiclePosition",
}
IMAGE_TOPICS = (*CAMERA_TOPICS, LABELS)
KINEMATICS_FIELDS = ("speed_mps", "accel_mps2", "heading_deg", "curb_distance_m", "yaw_rate_dps")
PROVENANCE = "atn_data.provenance"
PROFILE = "atn-data"

# A source file's digest in the provenance: entries made now carry it under this key;
# recordings made before carry "sha256" (both read: `source_digest`).
HASH_ALGORITHM = "blake3"
HASH_KEYS = (HASH_ALGORITHM, "sha256")

# JPEG does not compress further: chunks stay uncompressed so every message sits at a fixed byte
# offset (see atn_data.offsets) and a frame is fetched with one read.
DEFAULT_CHUNK_SIZE = 4 * 1024 * 1024
# Messages `write_raw` holds before handing them to `ChunkWriter.write_many` in one batch: a
# few frames' worth, so a pass-through import pays write_many's cost per message, not mcap's.
PENDING_MESSAGES = 256


def portable_name(text: str) -> str:
    """`text` as UTF-8 can hold it: each byte of a file name that is not UTF-8 (which Python
    reads as a lone surrogate, `surrogateescape`) written as `\\xNN` in four ASCII characters,
    as Python's `backslashreplace` writes it (byte 0xFF: `drive\\xff.bag`); any other text is
    returned as it is."""
    if text.isascii():
        return text
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return "".join(_portable_char(c) for c in text)
    return text


def _portable_char(c: str) -> str:
    code = ord(c)
    if 0xDC80 <= code <= 0xDCFF:  # surrogateescape: the byte code - 0xDC00
        return f"\\x{code - 0xDC00:02x}"
    if 0xD800 <= code <= 0xDFFF:  # another lone surrogate: its UTF-8-like bytes
        return "".join(f"\\x{b:02x}" for b in c.encode("utf-8", "surrogatepass"))
    return c


def portable(value: Any) -> Any:
    """`value` (JSON-like: dicts, lists, strings, numbers) with every string and key made a
    `portable_name`: what a recording's metadata can hold, compared as it was written."""
    if isinstance(value, str):
        return portable_name(value)
    if isinstance(value, dict):
        return {portable(k): portable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [portable(v) for v in value]
    return value


@dataclass
class Provenance:
    """Where a recording came from and how it was made; stored as MCAP metadata."""

    source_format: str
    clip_id: str
    source_files: list[dict[str, Any]] = field(default_factory=list)
    units: dict[str, str] = field(default_factory=dict)
    sample_rates_hz: dict[str, float] = field(default_factory=dict)
    steer_ratio: float | None = None
    tool_version: str = ""
    parameters: dict[str, Any] = field(default_factory=dict)

    def to_metadata(self) -> dict[str, str]:
        """Flatten to MCAP's string-to-string metadata, nested values as JSON; every string
        a `portable_name`, as MCAP's UTF-8 holds it (a source named with bytes that are not
        UTF-8 is written with them as `\\xNN`)."""
        out = {}
        for key, value in portable(asdict(self)).items():
            out[key] = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
        return out

    @classmethod
    def from_metadata(cls, data: dict[str, str]) -> Provenance:
        """Inverse of `to_metadata`."""
        kwargs: dict[str, Any] = {}
        for key in cls.__dataclass_fields__:
            if key not in data:
                continue
            raw = data[key]
            plain = key in ("source_format", "clip_id", "tool_version")
            kwargs[key] = raw if plain else json.loads(raw)
        return cls(**kwargs)


def source_digest(entry: dict[str, Any]) -> tuple[str, str] | None:
    """(algorithm, hex digest) of a provenance `source_files` entry, old (sha256) or new."""
    for key in HASH_KEYS:
        if isinstance(entry.get(key), str):
            return key, entry[key]
    return None


def _clean(value: float | None) -> float | None:
    """JSON has no NaN: missing or non-finite numbers become null."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _num(value: float | None) -> str:
    """A number as json.dumps writes it (float repr); null for missing or non-finite."""
    if value is None:
        return "null"
    value = float(value)
    return repr(value) if math.isfinite(value) else "null"


def _num_bytes(value: float | None) -> bytes:
    """`_num` as ASCII bytes (a float's repr is ASCII)."""
    if value is None:
        return b"null"
    value = float(value)
    return b"%r" % value if math.isfinite(value) else b"null"


def _num_texts(values: Sequence[float | None] | np.ndarray | None, n: int) -> list[str]:
    """`_num` of each of `n` values at once (None: all null)."""
    if values is None:
        return ["null"] * n
    arr = np.asarray(values, dtype=np.float64)  # None -> NaN -> null, as `_num`
    if arr.shape != (n,):
        raise ValueError(f"expected {n} values, got shape {arr.shape}")
    texts = list(map(float.__repr__, arr.tolist()))
    for i in np.flatnonzero(~np.isfinite(arr)).tolist():
        texts[i] = "null"
    return texts


# The JSON payloads as templates of `_num` texts: the bytes json.dumps writes, for less than
# json.dumps of a dict costs; one row (`RecordingWriter.steering` & co.) or a column at a time.
_STEERING_JSON = '{{"angle_deg":{},"frame":"{}"}}'
_KINEMATICS_JSON = (
    '{{"speed_mps":{},"accel_mps2":{},"heading_deg":{},"curb_distance_m":{},"yaw_rate_dps":{}}}'
)
_CONTROLS_JSON = '{{"throttle":{},"brake":{}}}'
_POSITION_JSON = '{{"frame":{},"latitude_deg":{},"longitude_deg":{},"x_m":{},"y_m":{}}}'


def _check_frame(frame: str) -> None:
    if frame not in ("steering_wheel", "road_wheel"):
        raise ValueError(f"unknown steering frame {frame!r}")


def steering_payloads(angles_deg, frame: str) -> list[bytes]:
    """`RecordingWriter.steering` payloads of many rows at once (the same bytes)."""
    _check_frame(frame)
    texts = _num_texts(angles_deg, len(angles_deg))
    return [_STEERING_JSON.format(a, frame).encode() for a in texts]


def kinematics_payloads(
    n: int,
    speed_mps=None,
    accel_mps2=None,
    heading_deg=None,
    curb_distance_m=None,
    yaw_rate_dps=None,
) -> list[bytes]:
    """`RecordingWriter.kinematics` payloads of `n` rows at once (the same bytes); each field
    is a column of n values or None (all null)."""
    cols = zip(
        _num_texts(speed_mps, n),
        _num_texts(accel_mps2, n),
        _num_texts(heading_deg, n),
        _num_texts(curb_distance_m, n),
        _num_texts(yaw_rate_dps, n),
        strict=True,
    )
    return [_KINEMATICS_JSON.format(*row).encode() for row in cols]


def controls_payloads(n: int, throttle=None, brake=None) -> list[bytes]:
    """`RecordingWriter.controls` payloads of `n` rows at once (the same bytes)."""
    cols = zip(_num_texts(throttle, n), _num_texts(brake, n), strict=True)
    return [_CONTROLS_JSON.format(g, b).encode() for g, b in cols]


def number_bytes(values, n: int) -> tuple[np.ndarray, np.ndarray]:
    """`_num` of each of `n` values (None: all null) as ASCII bytes, and their lengths, as two
    arrays; each distinct value (bit for bit: -0.0 is not 0.0) is formatted once."""
    if values is None:
        return np.full(n, b"null", dtype=object), np.full(n, 4, dtype=np.int64)
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (n,):
        raise ValueError(f"expected {n} values, got shape {arr.shape}")
    bits, inverse = np.unique(arr.view(np.int64), return_inverse=True)
    distinct = bits.view(np.float64)
    texts = [b"%r" % v for v in distinct.tolist()]
    for i in np.flatnonzero(~np.isfinite(distinct)).tolist():
        texts[i] = b"null"
    table = np.empty(len(texts), dtype=object)
    table[:] = texts
    lengths = np.fromiter(map(len, texts), dtype=np.int64, count=len(texts))
    return table[inverse.reshape(n)], lengths[inverse.reshape(n)]


def _bytes_template(template: str, fields: int, *fixed: str) -> tuple[bytes, int]:
    """A payload template as bytes with `%b` for each of its number fields, and the length of
    its fixed text."""
    text = template.format(*(["%b"] * fields), *fixed).encode()
    return text, len(text) - 2 * fields


def steering_template(frame: str) -> tuple[bytes, int]:
    """`RecordingWriter.steering`'s payload as a `%b` template of its angle, and the length of
    its fixed text."""
    _check_frame(frame)
    return _bytes_template(_STEERING_JSON, 1, frame)


# `kinematics_payloads` and `controls_payloads` as `%b` templates of their fields, in order.
KINEMATICS_TEMPLATE = _bytes_template(_KINEMATICS_JSON, 5)
CONTROLS_TEMPLATE = _bytes_template(_CONTROLS_JSON, 2)
_STEERING_TEMPLATES = {f: steering_template(f)[0] for f in ("steering_wheel", "road_wheel")}


def encode_json(obj: dict[str, Any]) -> bytes:
    """Compact, deterministic JSON for one message."""
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class RecordingWriter:
    """Writes one recording of the layout to `path`, atomically.

    Use as a context manager: the file appears under its final name only when the block ends
    without an exception; otherwise the partial file is removed.
    """

    def __init__(
        self,
        path: str | Path,
        provenance: Provenance | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        direct: bool = False,
    ) -> None:
        self.path = Path(path)
        self._direct = direct  # written past the page cache (`DirectFile`): large outputs
        self._tmp = temp_path_for(self.path)
        self._provenance = provenance
        self._chunk_size = chunk_size
        self._file = None
        self._writer: Writer | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[str, int] = {}
        self.counts: dict[str, int] = {}
        self._chunks: ChunkWriter | None = None  # write_many's batched path, where it works
        self._pending: list[tuple[str, int, Payload]] = []  # write_raw's, for the next batch
        # The last look at the sources, once the file is on disk and before it is renamed into
        # place: an import's watch run elsewhere meanwhile (its error abandons the file).
        self.before_commit: Callable[[], None] | None = None

    def __enter__(self) -> RecordingWriter:
        ensure_folder(self.path.parent)
        clear_stale(self.path)
        try:
            if self._direct:
                raw = DirectFile(self._tmp)
            else:
                raw = open(self._tmp, "wb")  # noqa: SIM115 - closed in __exit__
        except OSError as exc:
            raise output_error(self.path, exc) from exc
        self._file = GuardedFile(raw, self.path)
        try:
            self._writer = Writer(
                self._file, chunk_size=self._chunk_size, compression=CompressionType.NONE
            )
            self._writer.start(profile=PROFILE, library="atn-data")
            self._chunks = ChunkWriter.of(self._writer)
            if self._provenance is not None:
                self._writer.add_metadata(PROVENANCE, self._provenance.to_metadata())
        except BaseException:
            self._abandon()
            raise
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._abandon()
            return
        try:
            assert self._writer is not None
            if self._chunks is not None:
                self._flush()
                self._chunks.close()
            self._writer.finish()
            self._file.sync()
            self._file.close()
            if self.before_commit is not None:
                self.before_commit()
        except BaseException:
            self._abandon()
            raise
        commit(self._tmp, self.path)

    def _abandon(self) -> None:
        """Close and remove the partial file: nothing under the final name, nothing left."""
        try:
            self._file.close()
        except Exception:  # noqa: BLE001 - the error that brought us here is the one to show
            pass
        self._tmp.unlink(missing_ok=True)

    # -- registration -------------------------------------------------------------------------

    def _schema_id(self, name: str) -> int:
        if name not in self._schemas:
            assert self._writer is not None
            if name == IMAGE_SCHEMA:
                data = build_file_descriptor_set(CompressedImage).SerializeToString()
                self._schemas[name] = self._writer.register_schema(name, "protobuf", data)
            else:
                self._schemas[name] = self._writer.register_schema(
                    name, "jsonschema", schemas.schema_bytes(name)
                )
        return self._schemas[name]

    def _channel_id(self, topic: str) -> int:
        if topic not in self._channels:
            assert self._writer is not None
            if topic in IMAGE_TOPICS:
                schema_id, encoding = self._schema_id(IMAGE_SCHEMA), "protobuf"
            else:
                schema_id, encoding = self._schema_id(JSON_TOPICS[topic]), "json"
            self._channels[topic] = self._writer.register_channel(topic, encoding, schema_id)
            self._sequence[topic] = 0
            self.counts.setdefault(topic, 0)  # write_raw counts a held message before this
        return self._channels[topic]

    def write_raw(self, topic: str, log_time_ns: int, payload: bytes) -> None:
        """Write an already-serialised message: the path shards use to pass bytes through.
        Where a ChunkWriter works the message is held and written with the next batch (the
        same bytes as one `add_message` each; an unknown topic is refused here, not then)."""
        assert self._writer is not None
        if self._chunks is not None:
            known = topic in self._channels or topic in IMAGE_TOPICS or topic in JSON_TOPICS
            if not known:
                raise KeyError(topic)  # a topic the layout has not, as registering it raises
            self._hold(topic, log_time_ns, payload)
            return
        channel = self._channel_id(topic)
        t = int(log_time_ns)
        self._writer.add_message(
            channel, log_time=t, data=payload, publish_time=t, sequence=self._sequence[topic]
        )
        self._sequence[topic] += 1
        self.counts[topic] += 1

    def write_many(self, messages: Iterable[tuple[str, int, Payload]]) -> None:
        """Write already-serialised (topic, integer log time ns, payload) messages in order:
        the same bytes as `write_raw` of each, for a fraction of its cost (the 100 Hz logs).
        A payload is bytes, or a tuple of bytes-like parts (`atn_data.protobuf.image_parts`),
        as `ChunkWriter.write_many` takes them; with an mcap it was not checked against,
        messages are written one by one instead."""
        assert self._writer is not None
        if self._chunks is None:
            for topic, t, payload in messages:
                data = b"".join(payload) if type(payload) is tuple else payload
                self.write_raw(topic, t, data)
            return
        self._flush()
        written = self._chunks.write_many(
            messages, self._channels, self._sequence, self._channel_id
        )
        for topic, n in written.items():
            self.counts[topic] += n

    def write_batch(
        self,
        topics: Sequence[str],
        topic_of: np.ndarray,
        times: np.ndarray,
        lengths: np.ndarray,
        assemble: Callable[[np.ndarray], list[bytes | memoryview]],
    ) -> bool:
        """`ChunkWriter.write_batch` (messages as columns; the same bytes as `write_many`),
        where it can: False, and nothing written, where this mcap has no ChunkWriter or a topic
        with messages in the batch is not registered yet (`write_many` registers it where
        mcap would); the caller then writes the batch with `write_many`."""
        assert self._writer is not None
        if self._chunks is None:
            return False
        self._flush()
        used = np.bincount(np.asarray(topic_of, dtype=np.intp), minlength=len(topics))
        if any(n and t not in self._channels for t, n in zip(topics, used.tolist(), strict=True)):
            return False
        written = self._chunks.write_batch(
            topics, topic_of, times, lengths, assemble, self._channels, self._sequence
        )
        for topic, n in written.items():
            self.counts[topic] += n
        return True

    def _flush(self) -> None:
        """Write the messages `write_raw` holds (counted already), before anything else is
        written: the file's order is the calls' order."""
        if not self._pending:
            return
        pending, self._pending = self._pending, []
        assert self._chunks is not None
        self._chunks.write_many(pending, self._channels, self._sequence, self._channel_id)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        assert self._writer is not None
        self._flush()
        self._writer.add_metadata(name, data)

    def add_provenance(self, provenance: Provenance) -> None:
        """Provenance known only at the end (hashes, measured rates) is written last."""
        self.add_metadata(PROVENANCE, provenance.to_metadata())

    # -- typed messages -----------------------------------------------------------------------

    def image(self, topic: str, log_time_ns: int, data: bytes, fmt: str) -> None:
        """A camera frame or label image, bytes untouched; `fmt` is `jpeg` or `png`. Held as
        its parts where a ChunkWriter works and `data` is bytes (which cannot change before
        the batch is written): the frame is then copied once, into the chunk."""
        frame_id = topic.rsplit("/", 1)[-1]
        if self._chunks is None or type(data) is not bytes or topic not in IMAGE_TOPICS:
            self.write_raw(topic, log_time_ns, encode_image(log_time_ns, data, fmt, frame_id))
            return
        self._typed(topic, log_time_ns, image_parts(log_time_ns, data, fmt, frame_id))

    # The three methods below write one row with the payload templates above; at the Comma
    # log's 100 Hz (15 messages a frame) `steering_payloads` & co. format a column at a time
    # and `write_many` writes the batch.

    def steering(self, log_time_ns: int, angle_deg: float | None, frame: str) -> None:
        template = _STEERING_TEMPLATES.get(frame)
        if template is None:
            _check_frame(frame)
        self._typed(STEERING, log_time_ns, template % _num_bytes(angle_deg))

    def kinematics(
        self,
        log_time_ns: int,
        speed_mps: float | None = None,
        accel_mps2: float | None = None,
        heading_deg: float | None = None,
        curb_distance_m: float | None = None,
        yaw_rate_dps: float | None = None,
    ) -> None:
        """Kinematics fields of the schema; any not given is null."""
        values = (speed_mps, accel_mps2, heading_deg, curb_distance_m, yaw_rate_dps)
        payload = KINEMATICS_TEMPLATE[0] % tuple(map(_num_bytes, values))
        self._typed(KINEMATICS, log_time_ns, payload)

    def position(
        self,
        log_time_ns: int,
        frame: str,
        x_m: float | None = None,
        y_m: float | None = None,
        latitude_deg: float | None = None,
        longitude_deg: float | None = None,
    ) -> None:
        """Where the car is: latitude and longitude in frame `wgs84`, else x and y in metres of
        the plane frame named."""
        nums = map(_num, (latitude_deg, longitude_deg, x_m, y_m))
        payload = _POSITION_JSON.format(json.dumps(frame), *nums)
        self.write_raw(POSITION, log_time_ns, payload.encode())

    def controls(self, log_time_ns: int, throttle: float | None, brake: float | None) -> None:
        payload = CONTROLS_TEMPLATE[0] % (_num_bytes(throttle), _num_bytes(brake))
        self._typed(CONTROLS, log_time_ns, payload)

    def _typed(self, topic: str, log_time_ns: int, payload: Payload) -> None:
        """`write_raw` of a topic of the layout's own (no check of its name): held for the
        next batch where a ChunkWriter works."""
        if self._chunks is None:
            self.write_raw(topic, log_time_ns, payload)
            return
        self._hold(topic, log_time_ns, payload)

    def _hold(self, topic: str, log_time_ns: int, payload: Payload) -> None:
        """Hold a message for the next batch (counted now), writing the batch once it is full."""
        self._pending.append((topic, int(log_time_ns), payload))
        self.counts[topic] = self.counts.get(topic, 0) + 1
        if len(self._pending) >= PENDING_MESSAGES:
            self._flush()

    def model_steering(
        self,
        log_time_ns: int,
        angle_deg: float,
        frame: str,
        model_id: str,
        human_deg: float | None = None,
    ) -> None:
        obj = {
            "angle_deg": float(angle_deg),
            "frame": frame,
            "model_id": model_id,
            "human_deg": _clean(human_deg),
        }
        self.write_raw(MODEL_STEERING, log_time_ns, encode_json(obj))
