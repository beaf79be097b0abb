"""comma2k19 segments (github.com/commaai/comma2k19) to MCAP.

A segment is one minute of driving in `<route>/<segment>/`, the route named
`<dongle_id>|<start time>` (comma's unzip helper for file systems that refuse `|` writes `_`):

- `video.hevc`: the road camera as a raw H.265 Annex-B stream, 1164x874 at 20 fps, without
  timestamps. Decoded with PyAV one frame at a time, never whole.
- `global_pose/frame_times`: each frame's time (seconds of the device's boot clock, the clock
  of every processed log), with `frame_positions`, `frame_velocities`, `frame_orientations`.
  A frame is timed by its entry; when the video and the times differ in length, the shorter
  one decides.
- `processed_log/CAN/{speed,steering_angle,...}/{t,value}` and `processed_log/IMU/
  {accelerometer,gyro,...}/{t,value}`: numpy arrays saved without the `.npy` extension (older
  layouts name them `car_speed` and `acceleration`), interpolated onto the frame times.

`steering_angle` is degrees at the steering wheel, positive left (openpilot's convention); the
IMU axes are [forward, right, down], so the gyro's third axis is positive turning right. In the
example segment comma ships, steering_angle and gyro z correlate at -0.66: opposite signs, as
those two conventions say. The layout steers positive right: steering is negated, the yaw rate
kept.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator
from contextlib import closing
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from atn_data.errors import (
    BadFieldError,
    BadInputError,
    EmptyRecordingError,
    MissingSignalError,
    TruncatedFileError,
)
from atn_data.importers.common import (
    BackgroundHash,
    ImportJob,
    ImportOptions,
    ImportResult,
    SourceWatch,
    check_source,
    computed_ahead,
    encode_bgr,
    load_npy,
    make_provenance,
    open_source,
    source_file_entry,
)
from atn_data.layout import CAMERA_FRONT, RecordingWriter
from atn_data.progress import Advance

NAME = "comma2k19"
VIDEO = "video.hevc"
FRAME_TIMES = "global_pose/frame_times"
POSE_FILES = ("frame_times", "frame_positions", "frame_velocities", "frame_orientations")
# Layout field -> the processed_log signals that hold it, newest layout first.
SIGNALS = {
    "steering": ("CAN/steering_angle",),
    "speed": ("CAN/speed", "CAN/car_speed"),
    "accel": ("IMU/accelerometer", "IMU/acceleration"),
    "gyro": ("IMU/gyro",),
}
MODEL_SIZE = (320, 160)  # width, height the models read
MAX_TIME_S = 9.2e9  # the latest frame time a recording holds (2^63 ns, less rounding)
HOLD_S = 0.1  # a signal is not extrapolated further than this past its first or last sample
BEYOND = "video frames beyond global_pose/frame_times"
NATIVE_SIZE = (1164, 874)


def is_segment(folder: Path) -> bool:
    """A folder holding a segment's video beside its logs."""
    return (folder / VIDEO).is_file() and (
        (folder / "global_pose").is_dir() or (folder / "processed_log").is_dir()
    )


def clip_id(segment: Path) -> str:
    """`<dongle>_<start>--<segment>`: the route's `|` as comma's unzip helper writes it."""
    route = segment.resolve().parent.name.replace("|", "_")
    return f"{route}--{segment.resolve().name}"


def load_array(path: Path, root: Path) -> np.ndarray:
    """One numpy array saved without extension, opened safely, its declared size checked
    against the file before anything is allocated, no pickles (`load_npy`)."""
    try:
        return load_npy(path, root)
    except FileNotFoundError as exc:
        raise MissingSignalError(path, "not found") from exc


# WGS84 ellipsoid: semi-major axis (m) and flattening.
WGS84_A, WGS84_F = 6_378_137.0, 1 / 298.257223563


def ecef_to_wgs84(xyz: np.ndarray) -> np.ndarray:
    """Latitude and longitude (degrees) of ECEF points (m, (n, 3)): Bowring's formula, good
    to millimetres near the surface."""
    a, f = WGS84_A, WGS84_F
    b = a * (1 - f)
    e2 = f * (2 - f)
    ep2 = (a * a - b * b) / (b * b)
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    p = np.hypot(x, y)
    th = np.arctan2(z * a, p * b)
    lat = np.arctan2(z + ep2 * b * np.sin(th) ** 3, p - e2 * a * np.cos(th) ** 3)
    return np.degrees(np.column_stack((lat, np.arctan2(y, x))))


def _positions(segment: Path, n: int) -> np.ndarray | None:
    """Each frame's latitude, longitude from global_pose/frame_positions (ECEF), None where
    the segment has none or they do not match the frame times."""
    path = segment / "global_pose" / "frame_positions"
    if not path.is_file():
        return None
    xyz = np.asarray(load_array(path, segment), dtype=np.float64)
    if xyz.ndim != 2 or xyz.shape[1] != 3 or len(xyz) < n:
        return None
    with np.errstate(invalid="ignore"):
        return ecef_to_wgs84(xyz[:n])


def _source_paths(segment: Path) -> list[Path]:
    """The files an import reads: the video, the pose arrays, each signal's t and value."""
    paths = [segment / VIDEO]
    paths += [
        segment / "global_pose" / n for n in POSE_FILES if (segment / "global_pose" / n).is_file()
    ]
    for names in SIGNALS.values():
        name = next((n for n in names if (segment / "processed_log" / n / "t").is_file()), None)
        if name is not None:
            paths += [segment / "processed_log" / name / part for part in ("t", "value")]
    return paths


def _names(paths: list[Path], segment: Path) -> list[str]:
    return ["/".join(p.relative_to(segment).parts) for p in paths]


def source_files(job: ImportJob) -> list[dict[str, object]]:
    """Provenance entries of every file the import reads, named inside the segment."""
    segment = job.sources["segment"]
    return _entries(segment, _source_paths(segment))


def _entries(segment: Path, paths: list[Path]) -> list[dict[str, object]]:
    """Provenance entries of `paths`, each opened only inside the segment (a link out of it is
    one UnsafePathError, never hashed)."""
    return [
        {**source_file_entry(p, root=segment), "name": name}
        for p, name in zip(paths, _names(paths, segment), strict=True)
    ]


@dataclass
class _Signal:
    name: str
    t: np.ndarray
    value: np.ndarray

    def at(self, times: np.ndarray) -> np.ndarray:
        """Linear interpolation onto `times`; NaN beyond HOLD_S outside the samples."""
        ok = np.isfinite(self.t) & np.isfinite(self.value)
        t, v = self.t[ok], self.value[ok]
        if len(t) == 0:
            return np.full(len(times), np.nan)
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        out = np.interp(times, t, v)
        out[(times < t[0] - HOLD_S) | (times > t[-1] + HOLD_S)] = np.nan
        return out


def _signal(segment: Path, field: str, column: int | None) -> _Signal | None:
    for name in SIGNALS[field]:
        folder = segment / "processed_log" / name
        if not (folder / "t").is_file():
            continue
        t = load_array(folder / "t", segment)
        value = load_array(folder / "value", segment)
        if value.ndim == 2 and column is not None and value.shape[1] > column:
            value = value[:, column]
        elif value.ndim == 2 and value.shape[1] == 1:
            value = value[:, 0]
        if t.ndim != 1 or value.ndim != 1 or len(t) != len(value):
            raise BadFieldError(
                folder / "value", f"shape {value.shape} does not match `t` of shape {t.shape}"
            )
        if not (np.issubdtype(t.dtype, np.number) and np.issubdtype(value.dtype, np.number)):
            raise BadFieldError(folder / "value", f"not numbers ({value.dtype})")
        return _Signal(name, t.astype(np.float64), value.astype(np.float64))
    return None


def _frame_times(segment: Path) -> np.ndarray:
    path = segment / FRAME_TIMES
    times = load_array(path, segment)
    if times.ndim != 1 or not np.issubdtype(times.dtype, np.number):
        raise BadFieldError(path, f"must be one time per frame, got {times.dtype} {times.shape}")
    return times.astype(np.float64)


def _usable(times_s: np.ndarray) -> np.ndarray:
    """Which frame times a recording can hold: finite, 0 to 2^63 ns."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(times_s) & (times_s >= 0) & (times_s < MAX_TIME_S)


def _check_times(segment: Path, times_s: np.ndarray) -> None:
    """One BadFieldError naming frame_times when none of its times is usable: the video is not
    to blame for frames that have no time."""
    if len(times_s) == 0:
        raise BadFieldError(segment / FRAME_TIMES, "holds no frame time")
    if not _usable(times_s).any():
        nan = int(np.isnan(times_s).sum())
        why = (
            f"all {nan} are NaN"
            if nan == len(times_s)
            else f"{nan} NaN, the rest outside 0 to {MAX_TIME_S:g} s"
        )
        raise BadFieldError(segment / FRAME_TIMES, f"no usable frame time ({why})")


def import_comma2k19(
    job: ImportJob, out_path: Path, options: ImportOptions, progress: Advance | None = None
) -> ImportResult:
    """Import one segment into `out_path` (atomically), decoding the video frame by frame."""
    segment = job.sources["segment"]
    video = segment / VIDEO
    check_source(video, "video", root=segment)
    paths = _source_paths(segment)
    for path in paths:  # a link out of the segment is refused before anything is read
        check_source(path, "segment file", root=segment)
    watch = SourceWatch(paths)  # before anything is read
    with watch.blamed(BadInputError, OSError):
        return _import(job, segment, video, out_path, options, progress, paths, watch)


def _import(job, segment, video, out_path, options, progress, paths, watch) -> ImportResult:
    result = ImportResult(job=job, output=out_path)
    times_s = _frame_times(segment)
    _check_times(segment, times_s)
    steering = _signal(segment, "steering", None)
    if steering is None:
        raise MissingSignalError(segment / "processed_log" / "CAN", "no steering_angle signal")
    found = {
        "steering": steering,
        "speed": _signal(segment, "speed", 0),
        "accel": _signal(segment, "accel", 0),  # forward
        "gyro": _signal(segment, "gyro", 2),  # about the down axis: positive right
    }
    values = {k: (s.at(times_s) if s is not None else None) for k, s in found.items()}
    values["position"] = _positions(segment, len(times_s))
    frames = 0
    shape: list[tuple[int, int]] = []  # the first frame's (width, height) as decoded
    kept = _timed_frames(_decode(video), times_s, result, shape)
    encoded = computed_ahead(partial(_encoded, options=options), kept)
    hashes = BackgroundHash([], entries=lambda: _entries(segment, paths))
    with hashes, RecordingWriter(out_path) as writer, closing(encoded):
        for i, t, data in encoded:
            writer.image(CAMERA_FRONT, t, data, options.image_format)
            _write_signals(writer, t, i, values, result)
            frames += 1
            if progress:
                progress(1)
        native = shape[0] if shape else None
        skipped = result.skipped
        decoded = frames + skipped["frames with a bad time"] + skipped[BEYOND]
        if decoded < len(times_s):
            result.skipped["frame times without a video frame"] = len(times_s) - decoded
        if frames == 0 and decoded:  # frames decode, but none has a time to be written at
            raise BadFieldError(segment / FRAME_TIMES, "no decoded frame has a usable time")
        if frames == 0:
            raise EmptyRecordingError(video, "no frame decodes")
        entries = hashes.result()
        watch.check()  # the frames and the digests are of the files as they were at the start
        prov = _provenance(job, options, entries, times_s[:frames], found, native)
        writer.add_provenance(prov)
        result.messages = sum(writer.counts.values())
    result.frames = frames
    result.skipped = +result.skipped
    return result


def _timed_frames(decoded: Iterator[np.ndarray], times_s: np.ndarray, result, shape: list):
    """(index, time ns, BGR) of each decoded frame with a usable time, the others counted;
    the first frame's size goes into `shape`."""
    for i, bgr in enumerate(decoded):
        if i >= len(times_s):
            result.skipped[BEYOND] += 1
            continue
        if not shape:
            shape.append((bgr.shape[1], bgr.shape[0]))
        t_s = times_s[i]
        if not (math.isfinite(t_s) and 0 <= t_s < MAX_TIME_S):
            result.skipped["frames with a bad time"] += 1
            continue
        yield i, int(round(t_s * 1e9)), bgr


def _encoded(frame: tuple[int, int, np.ndarray], options: ImportOptions) -> tuple[int, int, bytes]:
    """A timed frame resized (unless kept at its resolution) and encoded as the recording
    keeps it; run a frame ahead in a thread (`computed_ahead`)."""
    i, t, bgr = frame
    if not options.keep_resolution:
        bgr = cv2.resize(bgr, MODEL_SIZE, interpolation=cv2.INTER_AREA)
    return i, t, encode_bgr(bgr, options)


def _write_signals(writer, t: int, i: int, values, result: ImportResult) -> None:
    steer = values["steering"][i]
    if math.isfinite(steer):
        writer.steering(t, -float(steer), "steering_wheel")  # positive left -> positive right
    else:
        result.skipped["frames without steering (outside the CAN samples)"] += 1

    def pick(key: str, scale: float = 1.0) -> float | None:
        col = values[key]
        return None if col is None or not math.isfinite(col[i]) else float(col[i]) * scale

    writer.kinematics(
        t,
        speed_mps=pick("speed"),
        accel_mps2=pick("accel"),
        yaw_rate_dps=pick("gyro", 180.0 / math.pi),
    )
    pos = values["position"]
    if pos is not None and np.isfinite(pos[i]).all() and np.abs(pos[i]).sum() > 0:
        writer.position(t, "wgs84", latitude_deg=float(pos[i, 0]), longitude_deg=float(pos[i, 1]))


def _decode(video: Path):
    """Frames of a raw HEVC stream as BGR arrays, one at a time; damage is one line."""
    import av

    source = os.fdopen(open_source(video, video.parent), "rb")
    try:
        container = av.open(source, format="hevc")
    except (av.error.FFmpegError, OSError) as exc:
        source.close()
        why = getattr(exc, "strerror", None) or str(exc)
        raise BadFieldError(video, f"not an H.265 stream ({why})") from exc
    with source, container:
        if not container.streams.video:
            raise BadFieldError(video, "no video stream")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        try:
            for frame in container.decode(stream):
                yield frame.to_ndarray(format="bgr24")
        except av.error.FFmpegError as exc:
            why = getattr(exc, "strerror", None) or str(exc)
            raise TruncatedFileError(video, f"video stops decoding ({why})") from exc


def _provenance(job, options, entries, times_s, found, native):
    dt = np.diff(times_s)
    cam_hz = round(1.0 / float(np.median(dt)), 3) if len(dt) and np.median(dt) > 0 else 0.0
    size = native if options.keep_resolution else MODEL_SIZE
    return make_provenance(
        job,
        entries,
        options,
        units={
            "steering": "degrees at the steering wheel (-CAN steering_angle)",
            "steering_source": "CAN steering_angle, deg at the wheel, positive left",
            "speed": "m/s (CAN speed)",
            "accel": "m/s^2 (IMU accelerometer, forward axis)",
            "yaw_rate": "deg/s, positive right (IMU gyro about the down axis)",
            "time": "global_pose/frame_times (device boot clock, s), as integer ns",
        },
        rates={"camera": cam_hz},
        steer_ratio=None,
        extra={
            "signals": {k: (s.name if s else None) for k, s in found.items()},
            "video_size": list(native) if native else None,
            "frame_size": list(size) if size else None,
            "resize": None if options.keep_resolution else "cv2.INTER_AREA, aspect not kept",
        },
    )


def frame_count(job: ImportJob) -> int:
    """Progress-bar units: the frame times (0 when they cannot be read)."""
    try:
        return len(_frame_times(job.sources["segment"]))
    except (OSError, BadInputError):
        return 0


# -- the format, as the registry asks it ---------------------------------------------------------


class Comma2k19Importer:
    """A segment folder (`video.hevc` beside its logs), or its video named on the command line."""

    name = NAME
    description = "comma2k19 segment (video.hevc, processed_log/, global_pose/)"
    own_options: tuple[str, ...] = ("keep_resolution",)

    def detect(self, path: Path, in_tree: bool = False) -> bool:
        if path.is_dir():
            return is_segment(path)
        return not in_tree and path.name == VIDEO

    def jobs(self, path: Path) -> list[ImportJob]:
        segment = path.parent if path.is_file() else path
        if not (segment / VIDEO).is_file():
            raise BadInputError(segment, f"no {VIDEO}: not a comma2k19 segment")
        return [ImportJob(NAME, clip_id(segment), {"segment": segment})]

    def source_files(self, job: ImportJob) -> list[dict[str, object]]:
        return source_files(job)

    def size(self, job: ImportJob) -> int:
        return frame_count(job)

    def run(self, job, out_path, options, progress) -> ImportResult:
        return import_comma2k19(job, out_path, options, progress)

    def clip_path(self, job: ImportJob) -> Path:
        return job.sources["segment"]

    def skip_reason(self, path: Path) -> str | None:
        return None


IMPORTER = Comma2k19Importer()
