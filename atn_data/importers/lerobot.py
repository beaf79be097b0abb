"""LeRobotDataset v3 folders (LeRobot 0.4 and later: L2D, robot-car sets) to MCAP, one
recording per episode.

A dataset is `meta/info.json` (`codebase_version` v3.x, `fps`, `features`, the `data_path`
and `video_path` templates), `meta/episodes/chunk-*/file-*.parquet` (per episode its length,
its rows' `dataset_from_index`/`dataset_to_index` in the data, its data file and, per camera,
its video file and `from_timestamp`), `data/...parquet` (a row per frame: the features,
`timestamp` = frame_index / fps, `index`) and `videos/<feature>/...mp4`, many episodes per
file one after the other. As LeRobot's reader does, a row's frame is the one at
`from_timestamp + timestamp` in its camera's file, within LeRobot's tolerance of 1e-4 s.

Features are named freely, so the `--topics` map says which feature (and which `index` of a
vector) is the front camera, the steering, the speed..., in which unit and sign, and which
column (`[time]`) kept the recorded clock, preferred to `timestamp` where named (`--time` is
not used). One built-in profile, for what `atn-data export lerobot` writes; none for L2D: its
`steering_angle_normalized` has no published unit or sign. Data is read a
batch of rows at a time with polars (only the mapped columns, only the episode's rows),
videos one frame at a time with PyAV, each frame encoded once as the import options say.
"""

from __future__ import annotations

import json
import math
import os
import re
import threading
import weakref
from collections.abc import Iterator
from contextlib import closing
from dataclasses import dataclass, field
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
    UnknownFormatError,
    UnsafePathError,
)
from atn_data.importers.common import (
    BackgroundHash,
    ImportJob,
    ImportOptions,
    ImportResult,
    check_source,
    computed_ahead,
    encode_bgr,
    make_provenance,
    read_source,
    source_file_entry,
)
from atn_data.importers.topic_map import (
    MAX_STEERING_DEG,
    RoleMap,
    TopicMap,
    accel_mps2,
    speed_mps,
    steering_deg,
    steering_in_range,
    time_ns,
    yaw_rate_dps,
)
from atn_data.layout import CAMERA_FRONT, CAMERA_LEFT, CAMERA_RIGHT, RecordingWriter
from atn_data.progress import Advance
from atn_data.ros2_detect import safe_text

NAME = "lerobot"
INFO = "meta/info.json"
EPISODES = "meta/episodes"
MAX_INFO_BYTES = 16 * 1024 * 1024
MAX_FPS = 1000.0
MAX_EPISODE_ROWS = 50_000_000  # a week at 100 Hz: more is a damaged length, not an episode
TOLERANCE_S = 1e-4  # LeRobot's tolerance_s: a frame further from its row's time is not its
BATCH_ROWS = 4096  # data rows read at once
MODEL_SIZE = (320, 160)  # width, height the models read
CAMERA_TOPICS = {"front": CAMERA_FRONT, "left": CAMERA_LEFT, "right": CAMERA_RIGHT}
NUMERIC = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8",
           "uint16", "uint32", "uint64", "bool")  # fmt: skip
_TEMPLATE_FIELD = re.compile(r"\{([a-z_]+)(?::(0?\d{0,2}d))?\}")


@dataclass
class EpisodeJob(ImportJob):
    """One episode of a dataset: the dataset folder is its source, `episode` its index."""

    episode: int = 0


@dataclass(frozen=True)
class Dataset:
    """What `meta/info.json` says of a dataset (LeRobot's `LeRobotDatasetMetadata`)."""

    root: Path
    version: str
    fps: float
    features: dict[str, dict]
    data_path: str
    video_path: str | None

    @property
    def info(self) -> Path:
        return self.root / INFO

    def video_keys(self) -> list[str]:
        return [k for k, ft in self.features.items() if ft.get("dtype") == "video"]

    def describe(self) -> str:
        """The features as `name (dtype[n]: axes)`, for the errors that ask for a map."""
        out = []
        for name, ft in self.features.items():
            shape = ft.get("shape") if isinstance(ft.get("shape"), list) else []
            size = f"[{shape[0]}]" if len(shape) == 1 and shape[0] != 1 else ""
            axes = [] if ft.get("dtype") == "video" else _axes(ft)
            out.append(f"{name} ({ft.get('dtype')}{size}{': ' + ', '.join(axes) if axes else ''})")
        return _printable("; ".join(out))


@dataclass(frozen=True)
class Episode:
    """One row of `meta/episodes`: where the episode's rows and frames are."""

    index: int
    length: int
    meta_file: Path
    data_file: Path
    from_index: int
    to_index: int
    videos: dict[str, tuple[Path, float, float]]  # feature -> (file, from_s, to_s)


def _axes(ft: dict) -> list[str]:
    names = ft.get("names")
    if isinstance(names, dict):
        names = next(iter(names.values()), None)
    if isinstance(names, list) and all(isinstance(n, str) for n in names):
        return names
    return []


def _printable(text: str) -> str:
    """A file's text fit for a one-line message: control characters escaped."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:200] if text else type(exc).__name__


def _av_why(exc: BaseException) -> str:
    """PyAV's reason without its errno number."""
    return getattr(exc, "strerror", None) or _short(exc)


def _polars_errors() -> tuple[type[BaseException], ...]:
    import polars as pl

    return (pl.exceptions.PolarsError, pl.exceptions.PanicException, OSError, ValueError)


# -- the metadata ------------------------------------------------------------------------------


def dataset_root(path: Path) -> Path:
    """The dataset folder of a path naming it or its `meta/info.json`."""
    if path.name == "info.json" and path.parent.name == "meta":
        path = path.parent.parent
    return _resolved(path)


def _resolved(path: Path) -> Path:
    """`path.resolve()`, a symlink loop (pathlib's RuntimeError) one line naming it."""
    try:
        return path.resolve()
    except RuntimeError as exc:
        raise UnsafePathError(path, "a symlink loop") from exc


def _check(path: Path, what: str, root: Path) -> None:
    """`check_source`, a symlink loop one line too."""
    try:
        check_source(path, what, root=root)
    except RuntimeError as exc:
        raise UnsafePathError(path, "a symlink loop") from exc


def load_dataset(root: Path) -> Dataset:
    """`meta/info.json` read and checked; v2.x and other versions refused in one line."""
    info = root / INFO
    try:
        raw = read_source(info, root, MAX_INFO_BYTES)
    except FileNotFoundError as exc:
        raise MissingSignalError(info, "not found: not a LeRobot dataset folder") from exc
    except PermissionError as exc:
        raise BadInputError(info, "cannot be read (permission denied)") from exc
    except RuntimeError as exc:
        raise UnsafePathError(info, "a symlink loop") from exc
    try:
        doc = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise BadFieldError(info, f"not UTF-8 (byte {exc.start})") from exc
    except json.JSONDecodeError as exc:
        raise BadFieldError(info, f"not JSON ({exc.msg}, line {exc.lineno})") from exc
    except RecursionError as exc:
        raise BadFieldError(info, "not JSON a reader can hold (nested too deeply)") from exc
    except ValueError as exc:  # an integer of more digits than Python converts
        raise BadFieldError(info, f"not JSON a reader can hold ({_short(exc)})") from exc
    if not isinstance(doc, dict):
        raise BadFieldError(info, "not a JSON object")
    version = doc.get("codebase_version")
    if not isinstance(version, str):
        raise MissingSignalError(info, "no codebase_version: not a LeRobot dataset")
    if not re.fullmatch(r"v3\.\d+", version):
        hint = (
            " (convert it with python -m lerobot.datasets.v30.convert_dataset_v21_to_v30)"
            if version.startswith("v2")
            else ""
        )
        raise UnknownFormatError(info, f"LeRobotDataset {version}: only v3.x is read{hint}")
    for key in ("fps", "features", "data_path"):
        if key not in doc:
            raise MissingSignalError(info, f"no {key!r} key")
    fps = doc["fps"]
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not 0 < fps <= MAX_FPS:
        raise BadFieldError(info, f"fps must be a number in (0, {MAX_FPS:g}], not {fps!r}")
    features = doc["features"]
    if not isinstance(features, dict) or not all(
        isinstance(ft, dict) and isinstance(ft.get("dtype"), str) for ft in features.values()
    ):
        raise BadFieldError(info, "features must map each name to an object with a dtype")
    video_path = doc.get("video_path")
    for key, value in (("data_path", doc["data_path"]), ("video_path", video_path)):
        if value is not None and not isinstance(value, str):
            raise BadFieldError(info, f"{key} must be a path template")
    ds = Dataset(root, version, float(fps), features, doc["data_path"], video_path)
    if ds.video_keys() and video_path is None:
        raise MissingSignalError(info, "video features but no video_path")
    return ds


def _fill(ds: Dataset, template: str, what: str, **values: object) -> Path:
    """A path from info.json's template: only `{name}` and `{name:03d}` of the known names
    (never str.format on a file's text), and inside the dataset."""
    pos, parts = 0, []
    for m in _TEMPLATE_FIELD.finditer(template):
        name, spec = m.group(1), m.group(2) or ""
        if name not in values:
            raise BadFieldError(ds.info, f"{what} {template!r}: unknown field {{{name}}}")
        parts.append(template[pos : m.start()])
        parts.append(format(values[name], spec) if spec else str(values[name]))
        pos = m.end()
    parts.append(template[pos:])
    text = "".join(parts)
    if "{" in text or "}" in text or text.startswith("/") or ".." in Path(text).parts:
        raise BadFieldError(ds.info, f"{what} {template!r} is not a relative path template")
    return ds.root / text


def _episode_files(ds: Dataset) -> list[Path]:
    folder = ds.root / EPISODES
    files = sorted(folder.glob("chunk-*/file-*.parquet"))
    if not files:
        raise MissingSignalError(folder, "no chunk-*/file-*.parquet: no episodes")
    for f in files:
        _check(f, "episodes file", ds.root)
    return files


def _scan(path: Path, root: Path):
    """A lazy polars scan of one parquet file inside the dataset, its schema read."""
    import polars as pl

    _check(path, "parquet file", root)
    try:
        lf = _scan_file(pl, _resolved(path))
        schema = lf.collect_schema()
    except _polars_errors() as exc:
        raise BadFieldError(path, f"not a readable parquet file ({_short(exc)})") from exc
    return lf, schema


def _scan_file(pl, real: Path):
    """A lazy scan of `real`; a name that is not UTF-8 (which polars cannot take) is read
    through a descriptor held open while the scan lives."""
    try:
        os.fsencode(real).decode("utf-8")
    except UnicodeDecodeError:
        fd = os.open(real, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        try:
            lf = pl.scan_parquet(f"/dev/fd/{fd}")
        except BaseException:
            os.close(fd)
            raise
        weakref.finalize(lf, os.close, fd)
        return lf
    return pl.scan_parquet(real)


def _require(path: Path, schema, columns: list[str]) -> None:
    missing = [c for c in columns if c not in schema]
    if missing:
        raise MissingSignalError(path, f"no column {missing[0]!r}")


def _collect(path: Path, lf):
    try:
        return lf.collect()
    except _polars_errors() as exc:
        raise BadFieldError(path, f"cannot be read ({_short(exc)})") from exc


def episode_lengths(ds: Dataset) -> list[tuple[int, int]]:
    """(episode index, length) of every episode, in index order."""
    out: list[tuple[int, int]] = []
    for f in _episode_files(ds):
        lf, schema = _scan(f, ds.root)
        _require(f, schema, ["episode_index", "length"])
        for col in ("episode_index", "length"):
            if not schema[col].is_numeric():
                raise BadFieldError(f, f"{col} is {schema[col]}, not integers")
        df = _collect(f, lf.select("episode_index", "length"))
        for e, n in df.iter_rows():  # whole numbers, as pandas writes them beside a NaN too
            if not all(isinstance(v, int | float) and float(v).is_integer() for v in (e, n)):
                raise BadFieldError(f, f"episode_index {e}, length {n}: not whole numbers")
            out.append((int(e), int(n)))
    indexes = [e for e, _ in out]
    if len(set(indexes)) != len(indexes):
        raise BadFieldError(ds.root / EPISODES, "an episode_index appears twice")
    return sorted(out)


def load_episode(ds: Dataset, index: int) -> Episode:
    """The episode's row of `meta/episodes`, its sizes checked against each other."""
    import polars as pl

    base = ["length", "data/chunk_index", "data/file_index"]
    base += ["dataset_from_index", "dataset_to_index"]
    cams = ds.video_keys()
    vcols = [f"videos/{k}/{p}" for k in cams for p in ("chunk_index", "file_index")]
    vcols += [f"videos/{k}/{p}" for k in cams for p in ("from_timestamp", "to_timestamp")]
    for f in _episode_files(ds):
        lf, schema = _scan(f, ds.root)
        _require(f, schema, ["episode_index", *base, *vcols])
        df = _collect(f, lf.filter(pl.col("episode_index") == index).select(base + vcols))
        if df.height == 0:
            continue
        if df.height > 1:
            raise BadFieldError(f, f"episode {index} appears {df.height} times")
        row = df.row(0, named=True)
        return _episode(ds, f, index, row, cams)
    raise MissingSignalError(ds.root / EPISODES, f"no episode {index}")


def _int(path: Path, row: dict, key: str, index: int) -> int:
    value = row[key]
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise BadFieldError(path, f"episode {index}: {key} must be a non-negative integer")
    return value


def _episode(ds: Dataset, f: Path, index: int, row: dict, cams: list[str]) -> Episode:
    length = _int(f, row, "length", index)
    start = _int(f, row, "dataset_from_index", index)
    stop = _int(f, row, "dataset_to_index", index)
    if stop - start != length or not 0 < length <= MAX_EPISODE_ROWS:
        raise BadFieldError(
            f, f"episode {index}: length {length} but rows {start}..{stop} (dataset_*_index)"
        )
    chunk = _int(f, row, "data/chunk_index", index)
    file = _int(f, row, "data/file_index", index)
    data = _fill(ds, ds.data_path, "data_path", chunk_index=chunk, file_index=file)
    videos = {}
    for key in cams:
        c = _int(f, row, f"videos/{key}/chunk_index", index)
        n = _int(f, row, f"videos/{key}/file_index", index)
        assert ds.video_path is not None
        path = _fill(ds, ds.video_path, "video_path", video_key=key, chunk_index=c, file_index=n)
        lo, hi = row[f"videos/{key}/from_timestamp"], row[f"videos/{key}/to_timestamp"]
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in (lo, hi)):
            raise BadFieldError(f, f"episode {index}: {key} from/to_timestamp must be numbers")
        if not 0 <= lo < hi:
            raise BadFieldError(f, f"episode {index}: {key} from_timestamp {lo} >= {hi}")
        videos[key] = (path, float(lo), float(hi))
    return Episode(index, length, f, data, start, stop, videos)


# -- the map -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Column:
    """A mapped role as a polars expression on the data (a vector feature's one value)."""

    role: str
    entry: RoleMap
    alias: str


def export_profile(ds: Dataset) -> TopicMap | None:
    """The roles of a dataset `atn-data export lerobot` wrote, known by its own feature names:
    `observation.images.<camera>`, `action` = [steering_<frame>_deg] (positive right),
    `observation.state` = layout kinematics fields, `log_time_ns`; None for any other."""
    ft = ds.features
    action = ft.get("action", {})
    names = _axes(action)
    frame = names[0].removeprefix("steering_").removesuffix("_deg") if len(names) == 1 else ""
    front = ft.get("observation.images.front", {})
    if frame not in ("road_wheel", "steering_wheel") or front.get("dtype") != "video":
        return None
    if names[0] != f"steering_{frame}_deg" or action.get("shape") != [1]:
        return None
    cameras = {
        c: RoleMap(f"observation.images.{c}")
        for c in CAMERA_TOPICS
        if ft.get(f"observation.images.{c}", {}).get("dtype") == "video"
    }
    state = _axes(ft.get("observation.state", {}))

    def kin(name: str, unit: str, sign: str = "left") -> RoleMap | None:
        if name not in state:
            return None
        return RoleMap("observation.state", index=state.index(name), unit=unit, sign=sign)

    time = ft.get("log_time_ns", {})
    return TopicMap(
        cameras=cameras,
        steering=RoleMap("action", index=0, unit="deg", sign="right", frame=frame),
        speed=kin("speed_mps", "m/s"),
        yaw_rate=kin("yaw_rate_dps", "deg/s", "right"),
        accel=kin("accel_mps2", "m/s2"),
        time=RoleMap("log_time_ns", unit="ns") if time.get("dtype") == "int64" else None,
    )


def _roles(ds: Dataset, topics: TopicMap | None) -> tuple[TopicMap, str]:
    """The map given, else the built-in profile that recognises the dataset; which it was."""
    if topics is None:
        profile = export_profile(ds)
        if profile is not None:
            return profile, "atn-data export"
    return _require_map(ds, topics), "--topics map"


def _require_map(ds: Dataset, topics: TopicMap | None) -> TopicMap:
    if topics is None or "front" not in topics.cameras or topics.steering is None:
        what = "no --topics map" if topics is None else "the --topics map lacks camera.front"
        if topics is not None and topics.steering is None:
            what = "the --topics map lacks steering"
        raise MissingSignalError(
            ds.info,
            f"{what}: LeRobot features are named freely; map [camera.front] and [steering] "
            f"(feature, index, unit, sign, frame) to some of: {ds.describe()}",
        )
    return topics


def _check_feature(ds: Dataset, role: str, entry: RoleMap, video: bool) -> None:
    """The mapped feature exists, is of the kind the role needs, and has the index named."""

    def refuse(error: type[BadInputError], problem: str) -> BadInputError:
        return error(ds.info, _printable(f"{role}: {problem}"))

    ft = ds.features.get(entry.topic)
    if ft is None:
        listed = ", ".join(ds.features)
        raise refuse(MissingSignalError, f"no feature {entry.topic!r} (features: {listed})")
    if video:
        if ft["dtype"] != "video":
            raise refuse(BadFieldError, f"{entry.topic} is {ft['dtype']}, not video")
        return
    if ft["dtype"] not in NUMERIC:
        raise refuse(BadFieldError, f"{entry.topic} is {ft['dtype']}, not numbers")
    shape = ft.get("shape")
    if not isinstance(shape, list) or not shape or not all(isinstance(n, int) for n in shape):
        raise refuse(BadFieldError, f"{entry.topic} has no shape")
    if len(shape) > 1:
        raise refuse(BadFieldError, f"{entry.topic} has shape {shape}, not a vector")
    if entry.index is not None and entry.index >= shape[0]:
        axes = _axes(ft)
        names = f": {', '.join(axes)}" if axes else ""
        where = f"{entry.topic} ({shape[0]} values{names})"
        raise refuse(BadFieldError, f"index {entry.index} is outside {where}")
    if entry.index is None and shape[0] != 1:
        raise refuse(BadFieldError, f"{entry.topic} holds {shape[0]} values; map an index")


def _columns(ds: Dataset, topics: TopicMap) -> list[_Column]:
    out = []
    for role in ("steering", "speed", "yaw_rate", "accel", "time"):
        entry = getattr(topics, role)
        if entry is not None:
            _check_feature(ds, role, entry, video=False)
            out.append(_Column(role, entry, f"__{role}"))
    for name, entry in topics.cameras.items():
        _check_feature(ds, f"camera.{name}", entry, video=True)
    return out


def _expr(col: _Column, dtype):
    """The role's values as a polars expression: an element of a list or array, or the
    column itself."""
    import polars as pl

    expr = pl.col(col.entry.topic)
    if isinstance(dtype, pl.Array):
        expr = expr.arr.get(col.entry.index or 0)
    elif isinstance(dtype, pl.List):
        expr = expr.list.get(col.entry.index or 0)
    cast = pl.Int64 if col.role == "time" and dtype.is_integer() else pl.Float64
    return expr.cast(cast).alias(col.alias)


# -- the data ----------------------------------------------------------------------------------


def _batches(ds: Dataset, ep: Episode, columns: list[_Column]) -> Iterator[dict[str, list]]:
    """The episode's rows a batch at a time (its `index` range, in order), only the columns
    the map names with `timestamp`; the counts checked against the episode's declared range
    before anything is read."""
    import polars as pl

    path = ep.data_file
    lf, schema = _scan(path, ds.root)
    _require(path, schema, ["index", "episode_index", "timestamp"])
    for name in ("index", "episode_index", "timestamp"):
        kind = schema[name]
        if not (kind.is_integer() if name != "timestamp" else kind.is_numeric()):
            raise BadFieldError(path, f"column {name} is {kind}, not numbers")
    for col in columns:
        _require(path, schema, [col.entry.topic])
        _check_width(ds, path, col.entry.topic, schema[col.entry.topic])
    total = _collect(path, lf.select(pl.len())).item()
    if ep.to_index - ep.from_index > total:
        raise TruncatedFileError(
            path,
            f"episode {ep.index} declares {ep.length} rows ({ep.from_index}..{ep.to_index}), "
            f"the file holds {total}",
        )
    exprs = [pl.col("index"), pl.col("episode_index"), pl.col("timestamp").cast(pl.Float32)]
    exprs += [_expr(c, schema[c.entry.topic]) for c in columns]
    for lo in range(ep.from_index, ep.to_index, BATCH_ROWS):
        hi = min(lo + BATCH_ROWS, ep.to_index)
        rows = lf.filter((pl.col("index") >= lo) & (pl.col("index") < hi))
        df = _collect(path, rows.select(exprs).sort("index"))
        if df.height != hi - lo or df["index"].to_list() != list(range(lo, hi)):
            raise TruncatedFileError(
                path, f"episode {ep.index}: rows {lo}..{hi} are not all in the file ({df.height})"
            )
        if (df["episode_index"] != ep.index).any():
            raise BadFieldError(path, f"rows {lo}..{hi} are not all of episode {ep.index}")
        yield {name: df[name].to_list() for name in df.columns}


def _check_width(ds: Dataset, path: Path, name: str, kind) -> None:
    """A vector column of fixed width holds as many values as info.json's shape says."""
    import polars as pl

    shape = ds.features[name].get("shape")
    if isinstance(kind, pl.Array) and isinstance(shape, list) and kind.shape != tuple(shape):
        raise BadFieldError(
            path,
            _printable(
                f"column {name} holds {list(kind.shape)} values a row, "
                f"info.json's features say {shape}"
            ),
        )


def _seconds(value: float) -> float:
    """A float32 `timestamp` as the decimal it was written from (frame_index / fps): the
    shortest text float32 gives back, so 0.1 stays 0.1 s and not 0.100000001."""
    return float(str(np.float32(value)))


# -- the videos --------------------------------------------------------------------------------


class _Video:
    """One camera's file from an episode's `from_timestamp` on, a frame handed out per row
    time: decoded in order, frames before the time dropped, one after it kept for later."""

    def __init__(self, path: Path, root: Path, start_s: float, end_s: float, episode: int):
        import av

        _check(path, "video", root)
        self.path = path
        self.start_s = start_s
        self._last_s: float | None = None
        self._pending = None
        try:
            self._container = av.open(str(_resolved(path)))
        except (av.error.FFmpegError, OSError, ValueError) as exc:
            raise BadFieldError(path, f"not a readable video ({_av_why(exc)})") from exc
        try:
            if not self._container.streams.video:
                raise BadFieldError(path, "no video stream")
            self._stream = stream = self._container.streams.video[0]
            stream.thread_type = "AUTO"
            self._check_duration(end_s, episode)
            if start_s > 0:
                self._container.seek(
                    max(int((start_s - TOLERANCE_S) / stream.time_base), 0), stream=stream
                )
            self._frames = self._container.decode(stream)
        except BadInputError:
            self.close()
            raise
        except (av.error.FFmpegError, OSError, ValueError, TypeError, ZeroDivisionError) as exc:
            self.close()  # TypeError, ZeroDivisionError: a stream with no or a zero time base
            why = f"cannot seek to {start_s:.3f} s ({_av_why(exc)})"
            raise TruncatedFileError(path, why) from exc

    def _check_duration(self, end_s: float, episode: int) -> None:
        import av

        stream, container = self._stream, self._container
        if stream.duration is not None and stream.time_base is not None:
            duration = float(stream.duration * stream.time_base)
        elif container.duration is not None:
            duration = container.duration / av.time_base
        else:
            return
        if end_s > duration + 1 / max(float(stream.average_rate or 1), 1) + TOLERANCE_S:
            raise TruncatedFileError(
                self.path, f"{duration:.3f} s long, episode {episode} ends at {end_s:.3f} s"
            )

    def at(self, t_s: float) -> np.ndarray | None:
        """The BGR frame shown at `t_s` (file time), None where the file has none there."""
        import av

        while True:
            frame = self._pending
            if frame is None:
                try:
                    frame = next(self._frames)
                except StopIteration:
                    last = (
                        "no frame" if self._last_s is None else f"its last at {self._last_s:.3f} s"
                    )
                    raise TruncatedFileError(
                        self.path, f"ends before the frame at {t_s:.3f} s ({last}): truncated"
                    ) from None
                except (av.error.FFmpegError, OSError, ValueError) as exc:
                    why = f"stops decoding before the frame at {t_s:.3f} s ({_av_why(exc)})"
                    raise TruncatedFileError(self.path, why) from exc
            self._pending = None
            if frame.pts is None:
                continue
            shown = float(frame.pts * frame.time_base)
            self._last_s = shown
            if shown < t_s - TOLERANCE_S:
                continue
            if shown > t_s + TOLERANCE_S:
                self._pending = frame
                return None
            try:
                return frame.to_ndarray(format="bgr24")
            except (av.error.FFmpegError, ValueError) as exc:
                why = f"frame at {shown:.3f} s does not convert to BGR ({_av_why(exc)})"
                raise BadFieldError(self.path, why) from exc

    def close(self) -> None:
        self._container.close()


# -- provenance ----------------------------------------------------------------------------------

_DIGESTS: dict[tuple, dict[str, object]] = {}
_DIGESTS_LOCK = threading.Lock()
_DIGESTS_MAX = 4096


def _entry(path: Path, root: Path) -> dict[str, object]:
    """`source_file_entry` named inside the dataset. Episodes share their files, so a digest
    is kept for the file as it is (device, inode, size, modification and change times: any
    write changes the last) and each episode of it in this process reuses it."""
    _check(path, "source file", root)  # a link out of the dataset, a loop: refused
    real = path.resolve()
    st = real.stat()
    key = (str(real), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    with _DIGESTS_LOCK:
        hit = _DIGESTS.get(key)
    if hit is None:
        hit = source_file_entry(real)
        with _DIGESTS_LOCK:
            if len(_DIGESTS) >= _DIGESTS_MAX:
                _DIGESTS.clear()
            _DIGESTS[key] = hit
    return {**hit, "name": safe_text(path.relative_to(root).as_posix())}


def _source_paths(ds: Dataset, ep: Episode) -> list[Path]:
    """What an episode's import reads: info.json, its episodes file, its data file and every
    camera's video file (all of them, so the check needs no map)."""
    videos = [ep.videos[k][0] for k in sorted(ep.videos)]
    return [ds.info, ep.meta_file, ep.data_file, *videos]


# -- the importer ------------------------------------------------------------------------------


class LeRobotImporter:
    """The `Importer` of LeRobotDataset v3 folders."""

    name = NAME
    description = "LeRobotDataset v3 folder (meta/info.json, parquet data, mp4 videos)"
    own_options: tuple[str, ...] = ("keep_resolution", "topics")

    def detect(self, path: Path, in_tree: bool = False) -> bool:
        if path.is_dir():
            return (path / INFO).is_file() and (path / "data").is_dir()
        return not in_tree and path.name == "info.json" and path.parent.name == "meta"

    def jobs(self, path: Path) -> list:
        root = dataset_root(path)
        ds = load_dataset(root)
        episodes = episode_lengths(ds)
        if not episodes:
            raise EmptyRecordingError(root / EPISODES, "no episodes")
        return [
            EpisodeJob(
                NAME, safe_text(f"{root.name}-episode_{e:06d}"), {"dataset": root}, episode=e
            )
            for e, _ in episodes
        ]

    def source_files(self, job) -> list[dict[str, object]]:
        ds = load_dataset(job.sources["dataset"])
        ep = load_episode(ds, job.episode)
        return [_entry(p, ds.root) for p in _source_paths(ds, ep)]

    def size(self, job) -> int:
        ds = load_dataset(job.sources["dataset"])
        return load_episode(ds, job.episode).length

    def run(self, job, out_path: Path, options: ImportOptions, progress: Advance | None):
        return import_lerobot(job, out_path, options, progress)

    def clip_path(self, job) -> Path:
        return job.sources["dataset"] / f"episode_{job.episode:06d}"

    def skip_reason(self, path: Path) -> str | None:
        return None


IMPORTER = LeRobotImporter()


def import_lerobot(
    job: EpisodeJob, out_path: Path, options: ImportOptions, progress: Advance | None = None
) -> ImportResult:
    """Import one episode into `out_path` (atomically), a batch of rows and a frame at a time."""
    ds = load_dataset(job.sources["dataset"])
    topics, roles_from = _roles(ds, options.topics)
    columns = _columns(ds, topics)
    ep = load_episode(ds, job.episode)
    paths = _source_paths(ds, ep)
    for path in paths:
        _check(path, "video" if path.suffix == ".mp4" else "source file", ds.root)
    cams = {name: topics.cameras[name].topic for name in ("front", "left", "right")
            if name in topics.cameras}  # fmt: skip
    videos: dict[str, _Video] = {}
    result = ImportResult(job=job, output=out_path)
    try:
        for name, key in cams.items():
            path, lo, hi = ep.videos[key]
            videos[name] = _Video(path, ds.root, lo, hi, ep.index)
        state = _Written()
        rows = _rows(_batches(ds, ep, columns), topics, videos, state, result, progress)
        encoded = computed_ahead(partial(_encoded_row, options=options), rows)
        hashes = BackgroundHash(paths, entries=lambda: [_entry(p, ds.root) for p in paths])
        with hashes, RecordingWriter(out_path) as writer, closing(encoded):
            for t, batch, i, images in encoded:
                for name, data in images.items():
                    writer.image(CAMERA_TOPICS[name], t, data, options.image_format)
                _write_signals(writer, t, batch, i, topics, result)
                state.frames += 1
                state.times_ns.append(t)
            if state.frames == 0:
                raise EmptyRecordingError(ep.data_file, f"episode {ep.index}: no front frame")
            entries = hashes.result()
            prov = _provenance(job, ds, ep, options, entries, topics, roles_from, state)
            writer.add_provenance(prov)
            result.messages = sum(writer.counts.values())
    finally:
        for video in videos.values():
            video.close()
    result.frames = state.frames
    result.skipped = +result.skipped
    return result


@dataclass
class _Written:
    """What the rows written so far add up to."""

    frames: int = 0
    last_ns: int = -1
    size: tuple[int, int] | None = None
    times_ns: list[int] = field(default_factory=list)


def _row_time(batch, i: int, timestamp_s: float, topics: TopicMap) -> int | None:
    if topics.time is not None:
        value = batch["__time"][i]
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            return None
        return time_ns(value, topics.time)
    return int(round(timestamp_s * 1e9))


def _rows(batches, topics, videos, state, result, progress) -> Iterator[tuple]:
    """(time ns, batch, row, BGR frame by camera) of each row to write, in order; the rows
    left out counted. Frames are decoded here, in the caller's thread."""
    for batch in batches:
        for i in range(len(batch["index"])):
            if progress:
                progress(1)
            raw_ts = batch["timestamp"][i]
            if raw_ts is None or not math.isfinite(raw_ts):
                result.skipped["rows with no timestamp"] += 1
                continue
            ts = _seconds(raw_ts)
            t = _row_time(batch, i, ts, topics)
            if t is None or not 0 <= t < 2**63 or t <= state.last_ns:
                result.skipped["rows whose time is missing or does not increase"] += 1
                continue
            frames = {name: v.at(v.start_s + ts) for name, v in videos.items()}
            if frames["front"] is None:
                result.skipped["rows without a front camera frame within 0.1 ms"] += 1
                continue
            state.last_ns = t
            for name, bgr in list(frames.items()):
                if bgr is None:
                    result.skipped[f"rows without a {name} camera frame within 0.1 ms"] += 1
                    del frames[name]
                elif state.size is None:
                    state.size = (bgr.shape[1], bgr.shape[0])
            yield t, batch, i, frames


def _encoded_row(row: tuple, options: ImportOptions) -> tuple:
    """A row's frames resized (unless kept at their resolution) and encoded as the recording
    keeps them: run a row ahead in a thread (`computed_ahead`), beside the next decode."""
    t, batch, i, frames = row
    images = {}
    for name, bgr in frames.items():
        if not options.keep_resolution:
            bgr = cv2.resize(bgr, MODEL_SIZE, interpolation=cv2.INTER_AREA)
        images[name] = encode_bgr(bgr, options)
    return t, batch, i, images


def _value(batch, role: str, i: int) -> float | None:
    col = batch.get(f"__{role}")
    if col is None or col[i] is None or not math.isfinite(col[i]):
        return None
    return float(col[i])


def _write_signals(writer, t: int, batch, i: int, topics: TopicMap, result) -> None:
    steer = _value(batch, "steering", i)
    deg = None if steer is None else steering_deg(steer, topics.steering) + 0.0  # no -0.0
    if deg is None:
        result.skipped["rows without a steering value"] += 1
    elif not steering_in_range(deg, topics.steering.frame):
        limit = MAX_STEERING_DEG[topics.steering.frame or "road_wheel"]
        result.skipped[f"rows whose steering is beyond {limit:g} degrees"] += 1
        deg = None
    writer.steering(t, deg, topics.steering.frame)
    if topics.speed is None and topics.yaw_rate is None and topics.accel is None:
        return
    speed, yaw, accel = (_value(batch, r, i) for r in ("speed", "yaw_rate", "accel"))
    writer.kinematics(
        t,
        speed_mps=None if speed is None else speed_mps(speed, topics.speed),
        accel_mps2=None if accel is None else accel_mps2(accel, topics.accel),
        yaw_rate_dps=None if yaw is None else yaw_rate_dps(yaw, topics.yaw_rate),
    )


def _described(entry: RoleMap | None, signed: bool = False) -> str | None:
    """A role's source as `feature[index], unit` (and its sign where turns have one)."""
    if entry is None:
        return None
    where = entry.topic if entry.index is None else f"{entry.topic}[{entry.index}]"
    sign = f", positive {entry.sign}" if signed else ""
    return f"{where}, {entry.unit}{sign}"


def _provenance(job, ds, ep: Episode, options, entries, topics: TopicMap, roles_from, state):
    dt = np.diff(np.asarray(state.times_ns, dtype=np.int64))
    cam_hz = round(1e9 / float(np.median(dt)), 3) if len(dt) and np.median(dt) > 0 else ds.fps
    size = state.size if options.keep_resolution else MODEL_SIZE
    if topics.time is not None:
        time = f"{_described(topics.time).rsplit(',', 1)[0]} (recorded), as integer ns"
    else:
        time = "timestamp (s from the episode's first frame, origin 0), as integer ns"
    return make_provenance(
        job,
        entries,
        options,
        units={
            "steering": f"degrees ({topics.steering.frame}), positive right",
            "steering_source": _described(topics.steering, signed=True) or "",
            "speed": f"m/s ({_described(topics.speed)})" if topics.speed else "not mapped",
            "yaw_rate": f"deg/s, positive right ({_described(topics.yaw_rate, signed=True)})"
            if topics.yaw_rate
            else "not mapped",
            "accel": f"m/s^2 ({_described(topics.accel)})" if topics.accel else "not mapped",
            "time": time,
        },
        rates={"camera": cam_hz, "dataset_fps": ds.fps},
        steer_ratio=None,
        extra={
            "codebase_version": ds.version,
            "roles_from": roles_from,
            "roles": topics.to_parameters(),
            "episode_index": ep.index,
            "cameras": {name: role.topic for name, role in sorted(topics.cameras.items())},
            "video_size": list(state.size) if state.size else None,
            "frame_size": list(size) if size else None,
            "resize": None if options.keep_resolution else "cv2.INTER_AREA, aspect not kept",
            "frame_match": f"from_timestamp + timestamp, within {TOLERANCE_S:g} s",
        },
    )
