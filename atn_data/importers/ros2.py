"""ROS 2 bags to MCAP, read with rosbags (no ROS install): a rosbag2 folder (`metadata.yaml` and
one or more `.mcap` or `.db3` storage files, split by size or duration) or a bare `.mcap`
recorded with the ROS 2 profile. Message definitions come from the bag: ackermann and Autoware
types are in no default type store. Roles come from `ros2_roles` (profiles, or `--topics`).

Every read goes through `ros2_bag`'s guard (one error naming the bag for whatever rosbags
raises). Steering keeps the layout's meaning: degrees, positive right, at the road wheels
unless the map says otherwise."""

from __future__ import annotations

import math
import struct
from collections import Counter
from contextlib import ExitStack
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from atn_data.errors import (
    AtnDataError,
    BadFieldError,
    BadInputError,
    EmptyRecordingError,
)
from atn_data.importers.common import (
    MAX_IMAGE_BYTES,
    BackgroundHash,
    ImportJob,
    ImportOptions,
    ImportResult,
    encode_bgr,
    make_provenance,
)
from atn_data.importers.decode_check import DecodeCheck
from atn_data.importers.message_fields import FieldReader
from atn_data.importers.read_ahead import Frame, ReadAhead
from atn_data.importers.ros2_bag import (
    CheckedBag,
    bag_root,
    is_bag_folder,
    is_ros2_mcap,
    mcap_profile,
    open_bag,
    printable,
    safe_text,
    source_entries,
    storage_files,
)
from atn_data.importers.ros2_roles import COMPRESSED_IMAGE, Roles, Signal, resolve_roles
from atn_data.importers.topic_map import (
    MAX_STEERING_DEG,
    TopicMap,
    accel_mps2,
    speed_mps,
    steering_deg,
    steering_in_range,
    yaw_rate_dps,
)
from atn_data.layout import CAMERA_FRONT, CAMERA_LEFT, CAMERA_RIGHT, PROFILE
from atn_data.progress import Advance

FORMAT = "ros2"
# The most pixels a camera frame may declare (an 8000x6000 sensor); bounds what decoding takes.
MAX_PIXELS = 50_000_000
KINEMATICS_HOLD_NS = 100_000_000  # a yaw rate or accel older than this is not paired
LAYOUT_CAMERAS = {"front": CAMERA_FRONT, "left": CAMERA_LEFT, "right": CAMERA_RIGHT}
_RAW_CHANNELS = {
    "rgb8": 3,
    "bgr8": 3,
    "mono8": 1,
    **dict.fromkeys(("bayer_rggb8", "bayer_bggr8", "bayer_gbrg8", "bayer_grbg8"), 1),
}
# Encodings converted here (simulators publish bgra8, USB cameras yuv422): bytes per pixel
# and OpenCV's conversion. ROS's `yuv422` is UYVY, `yuv422_yuy2` YUYV.
_MORE_ENCODINGS = {
    "rgba8": (4, "COLOR_RGBA2BGR"),
    "bgra8": (4, "COLOR_BGRA2BGR"),
    "yuv422": (2, "COLOR_YUV2BGR_UYVY"),
    "uyvy": (2, "COLOR_YUV2BGR_UYVY"),
    "yuv422_yuy2": (2, "COLOR_YUV2BGR_YUY2"),
    "yuyv": (2, "COLOR_YUV2BGR_YUY2"),
}
CLOCK_SLACK_NS = 1_000_000_000  # camera and steering times this far apart still overlap
_CONVERT = {"speed": speed_mps, "yaw_rate": yaw_rate_dps, "accel": accel_mps2}


# -- values -------------------------------------------------------------------------------------


def stamp_ns(msg: object, log_ns: int, time_source: str) -> int:
    """The message's own stamp (`header.stamp`, or a top-level `stamp` as Autoware reports
    carry), the log time where it has none, it is 0, or `time_source` is `log`; a stamp whose
    nanoseconds are a second or more is no stamp (ValueError)."""
    if time_source == "log":
        return log_ns
    stamp = getattr(getattr(msg, "header", None), "stamp", None) or getattr(msg, "stamp", None)
    if stamp is None:
        return log_ns
    try:
        sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    except (AttributeError, TypeError, ValueError):
        return log_ns
    return stamp_of(sec, nanosec, log_ns)


def stamp_of(sec: int, nanosec: int, log_ns: int) -> int:
    """A stamp's nanoseconds, the log time where it is 0 (ValueError as `stamp_ns`)."""
    if not 0 <= nanosec < 1_000_000_000:
        raise ValueError(f"stamp.nanosec {nanosec} is not below one second")
    ns = sec * 1_000_000_000 + nanosec
    return ns if ns > 0 else log_ns


def field_value(msg: object, dotted: str) -> float | None:
    """The number at `dotted` (checked against the definition before reading), None if not
    finite."""
    value = msg
    for part in dotted.split("."):
        value = getattr(value, part)
    return _finite(float(value))


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def raw_image(msg: object, bag: Path, topic: str, t: int) -> np.ndarray | None:
    """A `sensor_msgs/Image` as BGR or grey pixels, sizes checked before anything is made of
    them; None for an encoding not read (16-bit, float)."""
    from atn_data.importers.udacity_bag import raw_to_bgr

    h, w, step, enc = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding)
    more = _MORE_ENCODINGS.get(enc)
    channels = _RAW_CHANNELS.get(enc) or (more[0] if more else None)
    if channels is None:
        return None
    size = np.asarray(msg.data).size

    def bad(problem: str) -> BadFieldError:  # the message made only for a bad frame
        return BadFieldError(bag, f"{printable(topic)} image at {t} ns{problem}")

    if h <= 0 or w <= 0 or h * w > MAX_PIXELS:
        raise bad(f" declares {w}x{h} pixels")
    if step < w * channels:
        raise bad(f": step {step} is shorter than a row of {w} {enc} pixels")
    if h * step > size:
        raise bad(f": height*step is {h * step} bytes, it holds {size}")
    if more is None:
        return raw_to_bgr(msg)
    if channels == 2 and w % 2:
        raise bad(f": {enc} needs an even width, not {w}")
    import cv2

    data = np.asarray(msg.data, dtype=np.uint8)
    rows = data[: h * step].reshape(h, step)[:, : w * channels]
    return cv2.cvtColor(np.ascontiguousarray(rows.reshape(h, w, channels)), getattr(cv2, more[1]))


def decode_quietly(data: bytes) -> np.ndarray | None:
    """An encoded image as BGR, None where it does not decode; OpenCV's own log lines about a
    damaged file are kept off stderr (the import says it once, counted)."""
    import cv2

    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    finally:
        cv2.utils.logging.setLogLevel(level)


def png_pixels(data: bytes) -> int:
    """Pixels a PNG declares in its header, read before it is decoded."""
    if len(data) < 24 or data[12:16] != b"IHDR":
        return 0
    w, h = struct.unpack(">II", data[16:24])
    return w * h


# -- import -------------------------------------------------------------------------------------


def _stamp(bag: CheckedBag, conn, msg, log_ns: int, options: ImportOptions) -> int:
    try:
        return stamp_ns(msg, log_ns, options.time_source)
    except ValueError as exc:
        raise _bad_stamp(bag, conn, log_ns, exc) from exc


def _read_stamp(bag: CheckedBag, conn, got: list, log_ns: int, options: ImportOptions) -> int:
    """`_stamp` of a message read by a `FieldReader` (`got` starting with its stamp's parts)."""
    if options.time_source == "log":
        return log_ns
    try:
        return stamp_of(int(got[0]), int(got[1]), log_ns)
    except ValueError as exc:
        raise _bad_stamp(bag, conn, log_ns, exc) from exc


def _bad_stamp(bag: CheckedBag, conn, log_ns: int, exc: ValueError) -> BadFieldError:
    return BadFieldError(bag.bag, printable(f"{conn.topic} message at {log_ns} ns: {exc}"))


def _prepare(
    bag: CheckedBag, conn, log_ns: int, raw: bytes, topic: str, options: ImportOptions
) -> Frame | AtnDataError:
    """A camera message of layout camera `topic` decoded, its image made what the recording
    keeps (a JPEG passed through, anything else encoded), or the error it raises."""
    try:
        msg = bag.decode(conn, log_ns, raw)
        t = _stamp(bag, conn, msg, log_ns, options)
    except AtnDataError as exc:
        return exc
    frame_id = str(getattr(getattr(msg, "header", None), "frame_id", ""))
    try:
        image = _image(bag, topic, conn, t, msg, options)
    except AtnDataError as exc:
        return Frame(t, exc, frame_id=frame_id)
    if isinstance(image, str):
        return Frame(t, image, frame_id=frame_id)
    data, fmt, passed = image
    return Frame(t, (data, fmt), passed, frame_id)


def _image(
    bag: CheckedBag, topic: str, conn, t: int, msg, options: ImportOptions
) -> tuple[bytes, str, bool] | str:
    """A camera message's image as the recording keeps it, and whether it passed through
    untouched; or why the frame is skipped."""
    if conn.msgtype == COMPRESSED_IMAGE:
        data = np.asarray(msg.data, dtype=np.uint8).tobytes()
        if data.startswith(b"\xff\xd8"):  # JPEG: passed through untouched
            return data, "jpeg", True
        if not data.startswith(b"\x89PNG"):
            return f"{topic} images that are neither JPEG nor PNG"
        if len(data) > MAX_IMAGE_BYTES or png_pixels(data) > MAX_PIXELS:
            raise BadFieldError(
                bag.bag,
                printable(f"{conn.topic} PNG at {t} ns declares more than {MAX_PIXELS} px"),
            )
        bgr = decode_quietly(data)
        if bgr is None:
            return f"{topic} PNG images that do not decode"
    else:
        bgr = raw_image(msg, bag.bag, conn.topic, t)
        if bgr is None:
            return f"raw {topic} images of an encoding not read ({printable(msg.encoding, 40)})"
    return encode_bgr(bgr, options), options.image_format, False


def _events(bag: CheckedBag, conns: list, cameras: dict[str, str], options: ImportOptions):
    """In the bag's reader: (connection index, log time, raw message, or a camera's `Frame`)
    of each message of `conns`, in log-time order."""
    index = {c.id: i for i, c in enumerate(conns)}
    for conn, log_ns, raw in bag.messages(conns):
        topic = cameras.get(conn.topic)
        item = raw if topic is None else _prepare(bag, conn, log_ns, raw, topic, options)
        yield index[conn.id], log_ns, item


class _Run:
    """One import's state: the writes, in the bag's order; the roles by topic; what was kept
    or skipped."""

    def __init__(self, bag: CheckedBag, roles: Roles, writer, options, result, check) -> None:
        self.bag, self.roles, self.writer, self.check = bag, roles, writer, check
        self.options, self.result = options, result
        self.camera_of = {topic: slot for slot, topic in roles.cameras.items()}
        self.signals_of: dict[str, list[tuple[str, Signal]]] = {}
        for name, sig in roles.signals.items():
            self.signals_of.setdefault(sig.topic, []).append((name, sig))
        # each signal topic's numbers read out of its messages' bytes, where its layout allows
        self.readers = {
            topic: FieldReader.build(
                bag.types[topic], [sig.field for _, sig in sigs], bag.fielddefs
            )
            for topic, sigs in self.signals_of.items()
        }
        sigs = roles.signals
        self.driver = next(
            (sigs[n].topic for n in ("speed", "yaw_rate", "accel") if n in sigs), None
        )
        # the latest (time, value) of each; a time no message has, before the first
        self.latest = {n: (-(2**62), None) for n in ("speed", "yaw_rate", "accel")}
        self.front_times: list[int] = []
        self.counts: Counter = Counter()
        self.last_t: dict[str, int] = {}  # topic -> its last time kept
        self.backwards: Counter = Counter()  # topic -> messages whose time did not increase
        self.frame_ids: dict[str, str] = {}  # camera topic -> the frame_id of its first frame
        self.steer_span: tuple[int, int] | None = None  # earliest and latest steering times

    def topics(self) -> set[str]:
        return {*self.camera_of, *self.signals_of}

    def cameras(self) -> dict[str, str]:
        """Camera topic -> the layout camera it is written as."""
        return {topic: LAYOUT_CAMERAS[slot] for topic, slot in self.camera_of.items()}

    def message(self, conn, log_ns: int, item: bytes | Frame | AtnDataError) -> None:
        """One message: a camera's as `_prepare` made it, any other raw."""
        if conn.topic in self.camera_of:
            self._frame(conn, item)
        else:
            self._signal(conn, log_ns, item)

    def _kept(self, topic: str, t: int) -> bool:
        """Counts a message of `topic` at `t`; False (counted as skipped) when its time does
        not increase."""
        self.counts[topic] += 1
        last = self.last_t.get(topic)
        if last is not None and t <= last:
            self.backwards[topic] += 1
            self.result.skipped[
                f"{printable(topic)} messages whose {self.options.time_source} time "
                "does not increase"
            ] += 1
            return False
        self.last_t[topic] = t
        return True

    def _frame(self, conn, frame: Frame | AtnDataError) -> None:
        if isinstance(frame, AtnDataError):
            raise frame
        if not self._kept(conn.topic, frame.t):
            return
        self._one_camera(conn, frame.frame_id)
        image = frame.image
        if isinstance(image, AtnDataError):
            raise image
        if isinstance(image, str):
            self.result.skipped[image] += 1
            return
        slot = self.camera_of[conn.topic]
        if slot == "front" and frame.passed:
            self.check.submit(image[0])
        self.writer.image(LAYOUT_CAMERAS[slot], frame.t, *image)
        if slot == "front":
            self.front_times.append(frame.t)

    def _signal(self, conn, log_ns: int, raw: bytes) -> None:
        topic = conn.topic
        sigs = self.signals_of[topic]
        fast = self.readers[topic]
        got = fast.read(raw) if fast else None
        if got is None:  # rosbags decodes it, and says what is wrong where it does not
            msg = self.bag.decode(conn, log_ns, raw)
            t = _stamp(self.bag, conn, msg, log_ns, self.options)
        elif fast.stamp:
            t = _read_stamp(self.bag, conn, got, log_ns, self.options)
        else:
            t = log_ns
        if not self._kept(topic, t):
            return
        if got is None:
            values = [self._field(conn, msg, sig) for _, sig in sigs]
        else:
            values = got[len(got) - len(sigs) :]
        for (name, sig), value in zip(sigs, values, strict=True):
            if value is not None:
                value = _finite(float(value))
            if name == "steering":
                self._steering(t, value, sig)
            else:
                self.latest[name] = (t, None if value is None else _CONVERT[name](value, sig.role))
        if topic == self.driver:
            self._kinematics(t)

    def _steering(self, t: int, value: float | None, sig: Signal) -> None:
        deg = None if value is None else steering_deg(value, sig.role)
        if deg is None:
            self.result.skipped["steering messages with a non-finite angle"] += 1
        elif not steering_in_range(deg, sig.role.frame):
            limit = MAX_STEERING_DEG[sig.role.frame or "road_wheel"]
            self.result.skipped[f"steering messages beyond {limit:g} degrees"] += 1
        else:
            self.writer.steering(t, deg, sig.role.frame)
            lo, hi = self.steer_span or (t, t)
            self.steer_span = (min(lo, t), max(hi, t))

    def _kinematics(self, t: int) -> None:
        """A kinematics message at the driver topic's time `t`: each of the latest values
        held at most KINEMATICS_HOLD_NS."""
        fresh = {}
        for name, (at, value) in self.latest.items():
            fresh[name] = value if abs(t - at) <= KINEMATICS_HOLD_NS else None
        self.writer.kinematics(
            t, speed_mps=fresh["speed"], accel_mps2=fresh["accel"], yaw_rate_dps=fresh["yaw_rate"]
        )

    def _field(self, conn, msg, sig: Signal) -> float | None:
        try:
            return field_value(msg, sig.field)
        except (AttributeError, TypeError, ValueError) as exc:
            raise BadFieldError(
                self.bag.bag,
                printable(f"{conn.topic} is {conn.msgtype} without a number at {sig.field}"),
            ) from exc

    def _one_camera(self, conn, fid: str) -> None:
        """A camera topic's frames all come from one camera (one `header.frame_id`)."""
        first = self.frame_ids.setdefault(conn.topic, fid)
        if fid != first:
            raise BadFieldError(
                self.bag.bag,
                f"{printable(conn.topic)} carries the frames of two cameras (frame_id "
                f"{printable(first, 40)!r}, then {printable(fid, 40)!r}): one topic per camera",
            )

    def check_times(self, front: str) -> None:
        """The front camera's times go forward and meet the steering's: else the message
        stamps come from clocks the import cannot pair."""
        hint = (
            " (--time log uses the bag's log times)" if self.options.time_source == "header" else ""
        )
        back, kept = self.backwards[front], len(self.front_times)
        if back > kept:
            raise BadFieldError(
                self.bag.bag,
                f"{printable(front)}: the {self.options.time_source} times of {back} of "
                f"{back + kept} frames do not advance (repeat or go backwards){hint}",
            )
        if self.front_times and self.steer_span:
            lo, hi = min(self.front_times), max(self.front_times)
            s_lo, s_hi = self.steer_span
            if s_hi < lo - CLOCK_SLACK_NS or s_lo > hi + CLOCK_SLACK_NS:
                steer = self.roles.signals["steering"].topic
                raise BadFieldError(
                    self.bag.bag,
                    f"the times of {printable(front)} ({lo / 1e9:.3f}..{hi / 1e9:.3f} s) "
                    f"and of {printable(steer)} ({s_lo / 1e9:.3f}..{s_hi / 1e9:.3f} s) "
                    f"do not overlap: their clocks differ{hint}",
                )


def import_ros2(
    job: ImportJob, out_path: Path, options: ImportOptions, progress: Advance | None = None
) -> ImportResult:
    """Import one bag into `out_path` (atomically), one message at a time in log-time order,
    read and its frames made ready a few batches ahead in another process (`ReadAhead`)."""
    from atn_data.layout import RecordingWriter

    bag_path = job.sources["bag"]
    result = ImportResult(job=job, output=out_path)
    with open_bag(bag_path) as bag:
        roles = resolve_roles(bag_path, bag.types, bag.fielddefs, options.topics)
        roles.check()
        bag.check_one_type({*roles.cameras.values(), *(s.topic for s in roles.signals.values())})
        total = sum(bag.counts.values())
        read = 0
        with (
            DecodeCheck() as check,
            RecordingWriter(out_path, direct=True) as writer,
            ExitStack() as hashing,  # a failed import stops its hash
        ):
            run = _Run(bag, roles, writer, options, result, check)
            conns = bag.connections(run.topics())
            events = partial(_events, bag, conns, run.cameras(), options)
            # the reader forked before the hash's thread starts; from then on only it reads
            with ReadAhead(events) as ahead:
                files = bag.files
                entries = partial(source_entries, bag_path, files)
                hashes = hashing.enter_context(BackgroundHash(files, entries=entries))
                for index, log_ns, item in ahead:
                    run.message(conns[index], log_ns, item)
                    read += 1
                    if progress:
                        progress(1)
            front = roles.cameras["front"]
            if not run.front_times:
                why = "; ".join(f"{n} {what}" for what, n in sorted(result.skipped.items()))
                raise EmptyRecordingError(
                    bag_path,
                    f"no front camera frame could be read ({run.counts[front]} messages on "
                    f"{printable(front)}{'; skipped ' + why if why else ''})",
                )
            run.check_times(front)
            result.undecodable += check.undecodable()
            prov = _provenance(job, options, hashes.result(), bag, run)
            writer.add_provenance(prov)
            result.messages = sum(writer.counts.values())
        if progress and total > read:
            progress(total - read)  # topics not imported: the bar ends full
    result.frames = len(run.front_times)
    result.skipped = +result.skipped
    return result


def _provenance(job, options, source_files, bag: CheckedBag, run: _Run):
    dt = np.diff(np.asarray(sorted(run.front_times), dtype=np.int64))
    cam_hz = round(1e9 / float(np.median(dt)), 3) if len(dt) and np.median(dt) > 0 else 0.0
    sigs = run.roles.signals
    units = {"time": "message stamps (header.stamp or stamp; the log time where 0 or absent), ns"
             if options.time_source == "header" else "bag log times, ns"}  # fmt: skip
    if "steering" in sigs:
        s = sigs["steering"]
        units["steering"] = f"degrees at the {s.role.frame.replace('_', ' ')}, positive right"
        units["steering_source"] = (
            f"{s.msgtype} {s.field} on {s.topic}, {s.role.unit}, positive {s.role.sign}"
        )
    for name, what in (("speed", "m/s"), ("yaw_rate", "deg/s, positive right"), ("accel", "m/s^2")):
        if name in sigs:
            s = sigs[name]
            units[name] = f"{what} ({s.msgtype} {s.field} on {s.topic}, {s.role.unit})"
    extra: dict[str, object] = {
        "bag_topics": {safe_text(t): bag.types[t] for t in sorted(bag.types)},
        "messages": {safe_text(t): n for t, n in sorted(run.counts.items())},
        "roles": {
            r: sorted(safe_text(t) for t in ts) for r, ts in _roles_by_name(run.roles).items()
        },
    }
    return make_provenance(job, source_files, options, units, {"camera": cam_hz}, None, extra)


def _roles_by_name(roles: Roles) -> dict[str, list[str]]:
    out = {f"camera.{slot}": [t] for slot, t in sorted(roles.cameras.items())}
    for name, sig in roles.signals.items():
        out[name] = [f"{sig.topic}:{sig.field}"]
    return out


# -- info ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TopicRow:
    """One topic of a bag as `atn-data info` lists it, with the role an import would give it."""

    topic: str
    msgtype: str
    count: int
    rate_hz: float | None
    role: str

    def to_dict(self) -> dict[str, object]:
        return {"topic": self.topic, "type": self.msgtype, "count": self.count,
                "rate_hz": self.rate_hz, "role": self.role}  # fmt: skip


def describe_bag(path: Path, topic_map: TopicMap | None = None) -> tuple[list[TopicRow], Roles]:
    """Every topic with its type, count, log-time rate and role (or the roles it could take,
    marked `?`, where they are ambiguous), and the roles with their problems; reads log times
    only, decoding nothing."""
    bag_path = bag_root(path) or path
    with open_bag(bag_path) as bag:
        roles = resolve_roles(bag_path, bag.types, bag.fielddefs, topic_map)
        first: dict[str, int] = {}
        last: dict[str, int] = {}
        seen: Counter = Counter()
        for conn, log_ns, _ in bag.messages(bag.connections(set(bag.types))):
            first.setdefault(conn.topic, log_ns)
            last[conn.topic] = log_ns
            seen[conn.topic] += 1
        bag.watch.check()
    given = roles.of_topic()
    rows = []
    for topic in sorted(bag.types):
        n = seen[topic]
        span = last.get(topic, 0) - first.get(topic, 0)
        rate = round((n - 1) * 1e9 / span, 3) if n > 1 and span > 0 else None
        if topic in given:
            role = ", ".join(given[topic])
        elif topic in roles.candidates:
            role = ", ".join(f"{r}?" for r in roles.candidates[topic])
        else:
            role = ""
        rows.append(TopicRow(printable(topic), printable(bag.types[topic]), n, rate, role))
    return rows, roles


# -- the registry's face ------------------------------------------------------------------------


class Ros2Importer:
    """The `Importer` of ROS 2 bags (see `atn_data.importers.registry`)."""

    name = FORMAT
    description = "ROS 2 bag (rosbag2 folder of MCAP or SQLite files, or a ROS 2 .mcap)"
    own_options: tuple[str, ...] = ("topics", "time_source")

    def detect(self, path: Path, in_tree: bool = False) -> bool:
        if path.is_dir():
            return is_bag_folder(path)
        if in_tree:  # a bag folder's own files are taken with the folder
            return is_ros2_mcap(path) and not is_bag_folder(path.parent)
        return bag_root(path) is not None

    def jobs(self, path: Path) -> list[ImportJob]:
        bag = bag_root(path)
        if bag is None:
            if path.suffix.lower() == ".mcap" and mcap_profile(path) == PROFILE:
                raise BadInputError(path, "an atn-data recording already, not a ROS 2 bag")
            raise BadInputError(path, "not a ROS 2 bag (no rosbag2 metadata.yaml, no ROS 2 MCAP)")
        clip = bag.name if bag.is_dir() else bag.stem
        return [ImportJob(FORMAT, safe_text(clip), {"bag": bag})]

    def source_files(self, job: ImportJob) -> list[dict[str, object]]:
        bag = job.sources["bag"]
        return source_entries(bag, storage_files(bag))

    def size(self, job: ImportJob) -> int:
        with open_bag(job.sources["bag"]) as bag:
            return sum(bag.counts.values())

    def run(self, job, out_path: Path, options: ImportOptions, progress: Advance | None = None):
        return import_ros2(job, out_path, options, progress)

    def clip_path(self, job: ImportJob) -> Path:
        return job.sources["bag"]

    def skip_reason(self, path: Path) -> str | None:
        return None


ROS2 = IMPORTER = Ros2Importer()
