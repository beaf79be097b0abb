"""Udacity Self-Driving Car Challenge 2 ROS1 bags to MCAP, read with rosbags (no ROS install).

Topics (udacity/self-driving-car, datasets/CH2): `/{center,left,right}_camera/image_color/
compressed` (`sensor_msgs/CompressedImage`, JPEG passed through untouched; older bags carry raw
`sensor_msgs/Image` on `/..._camera/image_color`, encoded once), `/vehicle/steering_report`
(`dbw_mkz_msgs/SteeringReport`: `steering_wheel_angle` in radians, positive left as ROS has
it; `speed` m/s), `/vehicle/imu/data_raw` (`sensor_msgs/Imu`) and `/vehicle/gps/fix`. Message
definitions come from the bag itself: the DBW types are in no default type store. Each message
is timed by its header stamp (when the sample was taken; the bag time where the stamp is 0).

The `2016-10-25*` bags have their left and centre cameras swapped: there the left camera's
topic is the front camera and the centre camera's topic the left one, said in the provenance.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from atn_data.errors import (
    AtnDataError,
    BadFieldError,
    BadInputError,
    EmptyRecordingError,
    MissingSignalError,
    UnsafePathError,
)
from atn_data.importers import rosbags_ros1
from atn_data.importers.common import (
    BackgroundHash,
    ImportJob,
    ImportOptions,
    ImportResult,
    SourceWatch,
    check_source,
    encode_bgr,
    make_provenance,
    source_file_entry,
)
from atn_data.importers.decode_check import DecodeCheck
from atn_data.importers.message_fields import FieldReader
from atn_data.importers.read_ahead import Frame, ReadAhead
from atn_data.layout import CAMERA_FRONT, CAMERA_LEFT, CAMERA_RIGHT, RecordingWriter
from atn_data.progress import Advance
from schemas.constants import LINCOLN_MKZ_STEER_RATIO

NAME = "udacity-bag"
STEERING_REPORT = "/vehicle/steering_report"
IMU = "/vehicle/imu/data_raw"
GPS = "/vehicle/gps/fix"
STEERING_TYPE = "dbw_mkz_msgs/msg/SteeringReport"
IMU_TYPE = "sensor_msgs/msg/Imu"
CAMERA_TYPES = ("sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/Image")
SWAPPED_DATE = "2016-10-25"
PACIFIC_DAYLIGHT_S = -7 * 3600  # the bags were recorded in California, October: UTC-7
IMU_HOLD_NS = 100_000_000  # an IMU sample older than this is not used for kinematics
CAMERAS = {"center": CAMERA_FRONT, "left": CAMERA_LEFT, "right": CAMERA_RIGHT}
SWAPPED = {"center": CAMERA_LEFT, "left": CAMERA_FRONT, "right": CAMERA_RIGHT}
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerRG2BGR,
    "bayer_bggr8": cv2.COLOR_BayerBG2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGB2BGR,
    "bayer_grbg8": cv2.COLOR_BayerGR2BGR,
}


def camera_topics() -> dict[str, str]:
    """Bag topic -> camera name, compressed and raw forms."""
    out = {}
    for cam in CAMERAS:
        out[f"/{cam}_camera/image_color/compressed"] = cam
        out[f"/{cam}_camera/image_color"] = cam
    return out


def is_swapped(bag: Path, start_ns: int) -> bool:
    """A 2016-10-25 bag: by its name, or by the local date it was recorded on."""
    if SWAPPED_DATE in bag.name:
        return True
    local_s = start_ns // 1_000_000_000 + PACIFIC_DAYLIGHT_S
    return bool(np.datetime64(local_s, "s").astype("datetime64[D]") == np.datetime64(SWAPPED_DATE))


# The most one chunk of a bag may hold once decompressed: `rosbag record` closes a chunk at
# 768 KB, and a message larger than that (a raw frame, a point cloud) gets a chunk of its own.
MAX_CHUNK_BYTES = 256 * 1024 * 1024
# A bag's first line, `#ROSBAG V2.0`: read no further looking for its end.
MAGIC_LINE_BYTES = 64


class _SizedFile:
    """A bag file whose reads never ask for more than it holds: a length field a damaged bag
    declares (4 GB of header or chunk) gives a short read, which rosbags reports, instead of
    an allocation of that size."""

    def __init__(self, raw) -> None:
        self._raw = raw
        self._size = os.fstat(raw.fileno()).st_size

    def read(self, n: int | None = -1) -> bytes:
        if n is None or n < 0:
            n = self._size
        return self._raw.read(max(0, min(n, self._size - self._raw.tell())))

    def readline(self, limit: int = -1) -> bytes:
        return self._raw.readline(MAGIC_LINE_BYTES)

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return self._raw.seek(offset, whence)

    def tell(self) -> int:
        return self._raw.tell()

    def close(self) -> None:
        self._raw.close()


class _SizedPath(type(Path())):
    """The bag's path as rosbags opens it: through `_SizedFile`."""

    def open(self, *args, **kwargs):
        return _SizedFile(open(self, "rb"))  # noqa: SIM115 - rosbags closes it


def _bounded(decompress, data: bytes) -> bytes:
    """A compressed chunk decompressed to at most `MAX_CHUNK_BYTES` (no decompression bomb)."""
    import bz2

    import lz4.frame
    from rosbags.rosbag1.reader import decompressors

    if decompress is decompressors["bz2"]:
        stream = bz2.BZ2Decompressor()
    elif decompress is decompressors["lz4"]:
        stream = lz4.frame.LZ4FrameDecompressor()
    else:
        return decompress(data)
    out = stream.decompress(data, max_length=MAX_CHUNK_BYTES)
    if not stream.eof and len(out) >= MAX_CHUNK_BYTES:
        raise ValueError(f"a chunk decompresses to more than {MAX_CHUNK_BYTES >> 20} MB")
    if not stream.eof:
        raise ValueError("a compressed chunk ends early")
    return out


def _checked_reader(path: Path):
    """rosbags' ROS1 reader with its file reads and chunk decompression bounded."""
    from rosbags.rosbag1 import Reader

    class CheckedReader(Reader):
        def __init__(self, bag: Path) -> None:
            super().__init__(bag)
            self.path = _SizedPath(bag)

        def read_chunk(self):
            chunk = super().read_chunk()
            return chunk._replace(decompressor=partial(_bounded, chunk.decompressor))

        def messages(self, connections=(), start=None, stop=None):
            if rosbags_ros1.checked():  # the same messages, by offset in the chunks' bytes
                return rosbags_ros1.messages(self, connections, start, stop)
            return super().messages(connections, start, stop)

    return CheckedReader(path)


class CheckedBag:
    """The one way a ROS1 bag is read: rosbags underneath, every failure of it while parsing
    (its own errors, and the `AssertionError`, `KeyError` or `struct.error` a damaged index
    gives) one `BadFieldError` naming the bag."""

    def __init__(self, path: Path) -> None:
        from rosbags.highlevel import AnyReader

        self.path = path
        self._reader = AnyReader([path])
        self._reader.readers = [_checked_reader(path)]

    def open(self) -> None:
        try:
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - whatever rosbags raises on a damaged bag
            raise BadFieldError(self.path, f"not a readable ROS1 bag ({_short(exc)})") from exc

    def close(self) -> None:
        with suppress(Exception):
            self._reader.close()

    @property
    def connections(self) -> list:
        return self._reader.connections

    @property
    def start_time(self) -> int:
        return self._damaged(lambda: self._reader.start_time)

    @property
    def fielddefs(self) -> dict:
        """The message definitions, the bag's own among them (rosbags' field lists)."""
        return self._reader.typestore.fielddefs

    def messages(self, connections) -> Iterator[tuple]:
        """The messages of `connections` in bag order."""
        readers = self._reader.readers  # one, `_checked_reader`'s: read past AnyReader's merge
        it = readers[0].messages(connections=connections)
        while True:
            item = self._damaged(lambda: next(it, None))
            if item is None:
                return
            yield item

    def deserialize(self, raw: bytes, conn, bag_ns: int) -> object:
        try:
            return self._reader.deserialize(raw, conn.msgtype)
        except Exception as exc:  # noqa: BLE001 - a message its own definition does not describe
            why = f"{conn.topic} message at {bag_ns} ns does not decode ({_short(exc)})"
            raise BadFieldError(self.path, why) from exc

    def _damaged(self, ask):
        try:
            return ask()
        except Exception as exc:  # noqa: BLE001 - a chunk or index record that does not parse
            raise BadFieldError(self.path, f"damaged ROS1 bag ({_short(exc)})") from exc


@contextmanager
def open_bag(path: Path) -> Iterator[CheckedBag]:
    """A `CheckedBag` on one ROS1 bag, open; its errors one line naming the bag."""
    try:
        check_source(path, "bag")
    except UnsafePathError as exc:
        raise BadFieldError(path, f"not a ROS1 bag ({exc.problem})") from exc
    try:
        reader = CheckedBag(path)
    except Exception as exc:  # noqa: BLE001 - rosbags' own check of the path
        raise BadFieldError(path, f"not a readable ROS1 bag ({_short(exc)})") from exc
    reader.open()
    try:
        yield reader
    finally:
        reader.close()


def _short(exc: BaseException) -> str:
    """An error of the library underneath in a few words: its first line, named by its type
    where that alone says little (`KeyError: 7`)."""
    lines = str(exc).strip().splitlines()
    text = _printable(lines[0][:200]) if lines else ""
    if not text or isinstance(exc, (KeyError, IndexError, AssertionError, MemoryError)):
        return f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text


def _stamp_ns(msg: object, bag_ns: int) -> int:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return bag_ns
    return _stamp_or(stamp.sec, stamp.nanosec, bag_ns)


def _stamp_or(sec: int, nanosec: int, bag_ns: int) -> int:
    """A header stamp as ns, or the bag's time where the stamp is unset (zero)."""
    ns = int(sec) * 1_000_000_000 + int(nanosec)
    return ns if ns > 0 else bag_ns


def raw_to_bgr(msg: object) -> np.ndarray | None:
    """A `sensor_msgs/Image` as BGR (or grey) pixels, None for an encoding not handled."""
    h, w, step, enc = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding)
    data = np.asarray(msg.data, dtype=np.uint8)
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1, **dict.fromkeys(_BAYER, 1)}.get(enc)
    if channels is None or h <= 0 or step < w * channels or data.size < h * step:
        return None
    rows = data[: h * step].reshape(h, step)[:, : w * channels]
    img = rows.reshape(h, w, channels) if channels == 3 else rows.reshape(h, w)
    if enc == "rgb8":
        return cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if enc in _BAYER:
        return cv2.cvtColor(np.ascontiguousarray(img), _BAYER[enc])
    return np.ascontiguousarray(img)


@dataclass
class _Imu:
    t_ns: int = -(2**62)
    accel_mps2: float | None = None
    yaw_rate_dps: float | None = None


def import_udacity_bag(
    job: ImportJob, out_path: Path, options: ImportOptions, progress: Advance | None = None
) -> ImportResult:
    """Import one bag into `out_path` (atomically), one message at a time in bag order; a bag
    cut short or rewritten meanwhile is named as such, not as a damaged bag."""
    try:
        watch = SourceWatch([job.sources["bag"]])
    except OSError:  # gone or no file: open_bag says which
        return _import_bag(job, out_path, options, progress)
    with watch.blamed(BadFieldError):
        return _import_bag(job, out_path, options, progress)


def _import_bag(job, out_path, options, progress) -> ImportResult:
    bag = job.sources["bag"]
    result = ImportResult(job=job, output=out_path)
    with open_bag(bag) as reader:
        swapped = is_swapped(bag, reader.start_time)
        cameras = SWAPPED if swapped else CAMERAS
        by_topic = camera_topics()
        wanted = _typed_connections(bag, reader.connections, cameras, result)
        if not any(c.topic in by_topic for c in wanted):
            raise MissingSignalError(bag, "no camera topic (/center_camera/image_color...)")
        if not any(c.topic == STEERING_REPORT for c in wanted):
            raise MissingSignalError(bag, f"no {STEERING_REPORT} topic")
        types = {c.topic: c.msgtype for c in reader.connections}
        counts: Counter = Counter()
        front_times: list[int] = []
        imu = _Imu()
        topics = {topic: cameras[cam] for topic, cam in by_topic.items()}
        events = partial(_events, reader, wanted, topics, options)
        read_as = {c.topic: c.msgtype for c in wanted}
        fast = {topic: _field_reader(reader, read_as.get(topic), topic) for topic in _FIELDS}
        with (
            DecodeCheck() as check,
            RecordingWriter(out_path, direct=True) as writer,
            ExitStack() as hashing,  # a failed import stops its hash
        ):
            # the reader forked before the hash's thread starts; from then on only it reads
            with ReadAhead(events) as ahead:
                hashes = hashing.enter_context(BackgroundHash([bag]))
                for index, bag_ns, item in ahead:
                    if progress:
                        progress(1)
                    conn = wanted[index]
                    topic = topics.get(conn.topic)
                    if topic is not None:
                        if isinstance(item, AtnDataError):
                            raise item
                        counts[conn.topic] += 1
                        if isinstance(item.image, str):
                            result.skipped[item.image] += 1
                            continue
                        if topic == CAMERA_FRONT:
                            if item.passed:
                                check.submit(item.image[0])
                            front_times.append(item.t)
                        writer.image(topic, item.t, *item.image)
                        continue
                    t, values = _signal(reader, conn, bag_ns, item, fast[conn.topic])
                    counts[conn.topic] += 1
                    if conn.topic == IMU:
                        imu = _Imu(t, _finite(values[0]), _yaw_dps(values[1]))
                    else:
                        _write_steering(writer, t, *values, imu, result)
            if not front_times:
                raise EmptyRecordingError(bag, "no front camera frame could be read")
            result.undecodable += check.undecodable()
            prov = _provenance(job, options, hashes.result(), front_times, types, counts, swapped)
            writer.add_provenance(prov)
            result.messages = sum(writer.counts.values())
    result.frames = len(front_times)
    result.skipped = +result.skipped
    return result


# The numbers each signal topic's role reads.
_FIELDS = {
    IMU: ("linear_acceleration.x", "angular_velocity.z"),
    STEERING_REPORT: ("steering_wheel_angle", "speed"),
}


def _field_reader(reader: CheckedBag, msgtype: str | None, topic: str) -> FieldReader | None:
    """The topic's numbers read out of its messages' bytes, where its layout allows and its
    stamp is where `_stamp_ns` looks (the header's)."""
    if msgtype is None:
        return None
    fast = FieldReader.build(msgtype, list(_FIELDS[topic]), reader.fielddefs, ros1=True)
    return fast if fast is not None and fast.stamp in ("", "header.stamp") else None


def _signal(
    reader: CheckedBag, conn, bag_ns: int, raw: bytes, fast: FieldReader | None
) -> tuple[int, list[float]]:
    """A steering or IMU message's time and the numbers its role reads (`_FIELDS`): read from
    its bytes where `fast` can, else decoded by rosbags (whose error names what is wrong)."""
    got = fast.read(raw) if fast is not None else None
    if got is not None:
        if not fast.stamp:
            return bag_ns, [float(v) for v in got]
        return _stamp_or(got[0], got[1], bag_ns), [float(v) for v in got[2:]]
    msg = reader.deserialize(raw, conn, bag_ns)
    try:
        values = []
        for dotted in _FIELDS[conn.topic]:
            value = msg
            for part in dotted.split("."):
                value = getattr(value, part)
            values.append(float(value))
        return _stamp_ns(msg, bag_ns), values
    except (AttributeError, TypeError, ValueError) as exc:
        raise _not_its_fields(reader.path, conn, bag_ns, exc) from exc


def _not_its_fields(bag: Path, conn, bag_ns: int, exc: Exception) -> BadFieldError:
    """A message of a definition of its own, without the fields its role reads."""
    why = (
        f"{conn.topic} ({conn.msgtype}) message at {bag_ns} ns: not the fields "
        f"its role reads ({_short(exc)})"
    )
    return BadFieldError(bag, why)


def _events(reader: CheckedBag, wanted: list, topics: dict[str, str], options: ImportOptions):
    """In the bag's reader: (connection index, bag time, raw message, or a camera's `Frame`)
    of each message of `wanted`, in bag order."""
    index = {c.id: i for i, c in enumerate(wanted)}
    for conn, bag_ns, raw in reader.messages(wanted):
        topic = topics.get(conn.topic)
        item = raw if topic is None else _frame(reader, conn, bag_ns, raw, topic, options)
        yield index[conn.id], bag_ns, item


def _frame(reader, conn, bag_ns: int, raw: bytes, topic: str, options) -> Frame | AtnDataError:
    """A camera message as the recording keeps it, or its error."""
    try:
        msg = reader.deserialize(raw, conn, bag_ns)
    except AtnDataError as exc:
        return exc
    try:
        t = _stamp_ns(msg, bag_ns)
        image = _image(topic, msg, options)
    except (AttributeError, TypeError, ValueError) as exc:  # a definition of its own
        return _not_its_fields(reader.path, conn, bag_ns, exc)
    if isinstance(image, str):
        return Frame(t, image)
    data, fmt, passed = image
    return Frame(t, (data, fmt), passed)


def _role_types(topic: str) -> tuple[str, ...]:
    """The message types a topic's role is read as (rosbags' names)."""
    if topic == STEERING_REPORT:
        return (STEERING_TYPE,)
    if topic == IMU:
        return (IMU_TYPE,)
    return CAMERA_TYPES


def _typed_connections(bag: Path, connections, cameras: dict[str, str], result) -> list:
    """The connections to read, each of a type its role reads. A steering or front camera topic
    of another type is one error naming both; another camera or the IMU of another type is
    skipped, counted."""
    by_topic = camera_topics()
    out = []
    for conn in connections:
        if conn.topic not in by_topic and conn.topic not in (STEERING_REPORT, IMU):
            continue
        need = _role_types(conn.topic)
        if conn.msgtype in need:
            out.append(conn)
            continue
        have = _printable(conn.msgtype)  # the bag's own text: a newline would split the line
        why = f"{conn.topic} carries {have}, not {' or '.join(need)}"
        front = conn.topic in by_topic and cameras[by_topic[conn.topic]] == CAMERA_FRONT
        if conn.topic == STEERING_REPORT or front:
            raise BadFieldError(bag, why)
        result.skipped[f"{conn.topic} messages ({have}, not {' or '.join(need)})"] += conn.msgcount
    return out


def _printable(text: str) -> str:
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _finite(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _yaw_dps(z_rad_s: float) -> float | None:
    """ROS yaw rate is positive counter-clockwise (left); the layout's is positive right."""
    z = _finite(z_rad_s)
    return None if z is None else -math.degrees(z)


def _image(topic: str, msg, options: ImportOptions) -> tuple[bytes, str, bool] | str:
    """A camera message's image as the recording keeps it, and whether it passed through
    untouched; or why the frame is skipped."""
    if hasattr(msg, "format"):  # sensor_msgs/CompressedImage: passed through untouched
        data = np.asarray(msg.data, dtype=np.uint8).tobytes()
        if data.startswith(b"\x89PNG"):
            return data, "png", True
        if data.startswith(b"\xff\xd8"):
            return data, "jpeg", True
        return f"{topic} images that are neither JPEG nor PNG"
    bgr = raw_to_bgr(msg)
    if bgr is None:
        return f"raw {topic} images of an encoding not read ({msg.encoding})"
    return encode_bgr(bgr, options), options.image_format, False


def _write_steering(writer, t, angle_rad: float, speed: float, imu: _Imu, result) -> None:
    angle = _finite(angle_rad)
    if angle is None:
        result.skipped["steering reports with a non-finite angle"] += 1
    else:
        # steering_wheel_angle is radians, positive left (ROS); the layout steers positive right.
        writer.steering(t, -math.degrees(angle), "steering_wheel")
    fresh = abs(t - imu.t_ns) <= IMU_HOLD_NS
    writer.kinematics(
        t,
        speed_mps=_finite(speed),
        accel_mps2=imu.accel_mps2 if fresh else None,
        yaw_rate_dps=imu.yaw_rate_dps if fresh else None,
    )


def _provenance(job, options, source_files, front_times, types, counts, swapped):
    dt = np.diff(np.asarray(front_times, dtype=np.int64))
    cam_hz = round(1e9 / float(np.median(dt)), 3) if len(dt) and np.median(dt) > 0 else 0.0
    fronts = ("left" if swapped else "center") + "_camera"
    extra: dict[str, object] = {
        "topics": {t: types[t] for t in sorted(types)},
        "messages": {t: n for t, n in sorted(counts.items())},
        "front_camera": f"/{fronts}/image_color",
    }
    if GPS in types:
        extra["not_imported"] = {GPS: "the layout has no position channel"}
    if swapped:
        extra["camera_swap"] = (
            f"{SWAPPED_DATE} bag: left and centre cameras were swapped when recorded; "
            "/left_camera is imported as /camera/front, /center_camera as /camera/left"
        )
    rates = {"camera": cam_hz}
    return make_provenance(
        job,
        source_files,
        options,
        units={
            "steering": "degrees at the steering wheel (-steering_wheel_angle rad -> deg)",
            "steering_source": "dbw_mkz_msgs/SteeringReport steering_wheel_angle, rad, "
            "positive left (ROS)",
            "speed": "m/s (SteeringReport speed)",
            "accel": "m/s^2 (Imu linear_acceleration.x)",
            "yaw_rate": "deg/s, positive right (-Imu angular_velocity.z)",
            "time": "message header stamps (bag time where 0), ns",
        },
        rates=rates,
        steer_ratio=LINCOLN_MKZ_STEER_RATIO,
        extra=extra,
    )


def message_count(job: ImportJob) -> int:
    """Progress-bar units: the messages of the topics imported (0 when unreadable)."""
    try:
        with open_bag(job.sources["bag"]) as reader:
            names = {*camera_topics(), STEERING_REPORT, IMU}
            return sum(c.msgcount for c in reader.connections if c.topic in names)
    except (OSError, BadFieldError):
        return 0


# -- the format, as the registry asks it ---------------------------------------------------------


class UdacityBagImporter:
    """A Challenge 2 `.bag` file, in a tree or named; `--format udacity-bag` reads a folder's."""

    name = NAME
    description = "Udacity Challenge 2 ROS1 bag"
    own_options: tuple[str, ...] = ()

    def detect(self, path: Path, in_tree: bool = False) -> bool:
        return path.suffix.lower() == ".bag" and not path.is_dir()

    def jobs(self, path: Path) -> list[ImportJob]:
        if path.is_dir():
            bags = sorted(path.glob("*.bag"))
            if not bags:
                raise BadInputError(path, "no .bag files in this folder")
            return [ImportJob(NAME, b.stem, {"bag": b}) for b in bags]
        return [ImportJob(NAME, path.stem, {"bag": path})]

    def source_files(self, job: ImportJob) -> list[dict[str, object]]:
        return [source_file_entry(job.sources["bag"])]

    def size(self, job: ImportJob) -> int:
        return message_count(job)

    def run(self, job, out_path, options, progress) -> ImportResult:
        return import_udacity_bag(job, out_path, options, progress)

    def clip_path(self, job: ImportJob) -> Path:
        return job.sources["bag"]

    def skip_reason(self, path: Path) -> str | None:
        return None


IMPORTER = UdacityBagImporter()
