"""Curated shards as a LeRobotDataset v3.0 folder, laid out as LeRobot's own writer lays it out
(FORMATS.md, "LeRobotDataset v3"), so `LeRobotDataset(repo_id, root=OUT)` opens it.

One episode per curated segment, cut again where a frame is missing (a step of more than
MISSING_FRAME_FACTOR frame periods), since LeRobot places frame i of an episode at i / fps.
The recorded log time stays in a column of its own, as does the curation's repeat weight; the
curate report travels in `meta/atn_data.json`. Frames are streamed from the shards into the
video encoders one at a time; only an episode's scalars are held.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq

from atn_data import __version__
from atn_data.curate.report import REPORT_NAME
from atn_data.errors import BadInputError, OutputError, OutputExistsError
from atn_data.export import SPLITS
from atn_data.export.lerobot_stats import (
    ImageStats,
    Stats,
    aggregate,
    as_lists,
    sampled_frames,
    vector_stats,
)
from atn_data.export.lerobot_video import (
    CODEC,
    CODEC_OPTIONS,
    VideoFiles,
    next_file,
    video_info,
)
from atn_data.layout import KINEMATICS_FIELDS
from atn_data.progress import NO_PROGRESS, Progress
from atn_data.safe_write import atomic_path, output_error
from atn_data.shard_set import SIDE_CAMERAS, ShardSet, frame_rate_of

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # LeRobot's defaults: files per chunk folder, and file size bounds
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
EPISODES_ROW_GROUP = 10  # LeRobot flushes its episode table every 10 episodes
PROVENANCE_PATH = "meta/atn_data.json"
MISSING_FRAME_FACTOR = 1.5
TASK = "Steer the car along the road."
CAMERAS = ("front", *SIDE_CAMERAS)
STATE, ACTION, WEIGHT, LOG_TIME = "observation.state", "action", "weight", "log_time_ns"
INDEX_FEATURES = {  # the columns every LeRobot frame has, in LeRobot's order
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}


def image_key(camera: str) -> str:
    return f"observation.images.{camera}"


@dataclass(frozen=True)
class ExportResult:
    """What an export wrote, for the command's closing line; `notes` say what was left out."""

    out: Path
    episodes: int
    frames: int
    fps: int
    video_keys: tuple[str, ...]
    notes: tuple[str, ...] = ()


@dataclass
class _Plan:
    """What the export will hold, decided from the manifest before any frame is read."""

    rows: pl.DataFrame
    fps: int
    recorded_hz: float
    starts: np.ndarray  # first row of each episode
    ends: np.ndarray
    cameras: tuple[str, ...]
    size: tuple[int, int]  # (height, width) of every video
    state_names: tuple[str, ...]
    action_name: str
    notes: list[str] = field(default_factory=list)


def export_lerobot(
    shards: str | Path | ShardSet,
    out: str | Path,
    split: str = "train",
    overwrite: bool = False,
    progress: Progress = NO_PROGRESS,
) -> ExportResult:
    """Write the shards' `split` (train, test or all) as a LeRobot v3.0 dataset at `out`; the
    folder appears complete or not at all. An existing non-empty `out` takes `overwrite`, and
    is replaced only when it is a LeRobot dataset itself."""
    out = Path(out)
    if split not in SPLITS:
        raise BadInputError(Path(str(shards)), f"unknown split {split!r} (train, test or all)")
    shard_set = ShardSet.of(shards)
    if out.resolve().is_relative_to(shard_set.root.resolve()):
        raise BadInputError(out, "lies inside the shards folder, which an export never changes")
    _check_out(out, overwrite)
    plan = _plan(shard_set, split)
    with atomic_path(out, replace_folder=True) as tmp:
        try:
            tmp.mkdir()
        except OSError as exc:
            raise output_error(out, exc) from exc
        _Writer(shard_set, plan, tmp, split).write(progress)
    return ExportResult(
        out,
        len(plan.starts),
        plan.rows.height,
        plan.fps,
        tuple(image_key(c) for c in plan.cameras),
        tuple(plan.notes),
    )


def _check_out(out: Path, overwrite: bool) -> None:
    if not out.exists():
        return
    if not out.is_dir():
        raise OutputError(out, "output exists and is not a folder")
    if not any(out.iterdir()):
        return
    if not overwrite:
        raise OutputExistsError(out, "output folder is not empty; --overwrite replaces an export")
    if not (out / "meta" / "info.json").is_file():
        raise OutputExistsError(out, "output folder is not a LeRobot dataset: not replaced")


# -- the plan -------------------------------------------------------------------------------


def ordered_rows(shard_set: ShardSet, split: str) -> pl.DataFrame:
    """The split's manifest rows; for `all`, train's before test's (each in manifest order),
    so each split is one range of episodes."""
    if split != "all":
        return shard_set.rows(split)
    m = shard_set.rows(None)
    order = (pl.col("split") == "test").alias("_test")
    return m.with_columns(order).sort("_test", maintain_order=True).drop("_test")


def episode_bounds(segment: np.ndarray, time_ns: np.ndarray, fps: int) -> tuple[np.ndarray, ...]:
    """[start, end) rows of each episode: a new one at each segment and wherever the log time
    steps more than MISSING_FRAME_FACTOR frame periods (a frame is missing there)."""
    n = len(segment)
    new = np.ones(n, dtype=bool)
    if n > 1:
        step = np.diff(time_ns)
        new[1:] = (segment[1:] != segment[:-1]) | (step > MISSING_FRAME_FACTOR * 1e9 / fps)
    starts = np.flatnonzero(new).astype(np.int64)
    return starts, np.r_[starts[1:], n].astype(np.int64)


def _plan(shard_set: ShardSet, split: str) -> _Plan:
    rows = ordered_rows(shard_set, split)
    root = shard_set.root
    if rows.is_empty():
        raise BadInputError(root, f"no frames in split {split}")
    by_time = rows.sort("segment", "log_time_ns", maintain_order=True)
    hz = frame_rate_of(by_time)
    if hz is None or round(hz) < 1:
        raise BadInputError(root, "cannot tell the frame rate: no segment has two frames")
    fps = int(round(hz))
    starts, ends = episode_bounds(rows["segment"].to_numpy(), rows["log_time_ns"].to_numpy(), fps)
    notes: list[str] = []
    cameras = ["front"]
    for name in SIDE_CAMERAS:
        has = rows[f"{name}_length"] > 0
        if has.all():
            cameras.append(name)
        elif has.any():
            notes.append(f"{name} camera left out: {int((~has).sum())} frames lack it")
    state = []
    for name in KINEMATICS_FIELDS:
        nulls = rows[name].null_count()
        if nulls == 0:
            state.append(name)
        elif nulls < rows.height:
            notes.append(f"{name} left out of {STATE}: {nulls} frames lack it")
    frame = shard_set.steering_frame(None if split == "all" else split)
    if rows["steering_deg"].null_count():
        raise BadInputError(root, "manifest has frames without steering")
    reader = _FrameReader(shard_set.shard_dir)
    try:
        h, w = reader.image(rows.row(0, named=True), "front").shape[:2]
    finally:
        reader.close()
    return _Plan(
        rows=rows,
        fps=fps,
        recorded_hz=hz,
        starts=starts,
        ends=ends,
        cameras=tuple(cameras),
        size=(h - h % 2, w - w % 2),  # yuv420p wants even sides
        state_names=tuple(state),
        action_name=f"steering_{frame}_deg",
        notes=notes,
    )


# -- reading frames -------------------------------------------------------------------------


class _FrameReader:
    """Encoded images fetched from the shards by the byte spans the manifest records."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self._fds: dict[str, int] = {}

    def _fd(self, shard: str) -> int:
        if shard not in self._fds:
            if Path(shard).name != shard or shard in ("", ".", ".."):
                raise BadInputError(self.root, f"manifest names a shard outside it: {shard!r}")
            path = self.root / shard
            try:
                self._fds[shard] = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
            except OSError as exc:
                raise BadInputError(path, f"cannot open shard: {exc.strerror}") from exc
        return self._fds[shard]

    def image(self, row: dict[str, Any], camera: str) -> np.ndarray:
        """RGB uint8 of `camera` at manifest row `row`."""
        prefix = "frame" if camera == "front" else camera
        span = row["shard"], row[f"{prefix}_offset"], row[f"{prefix}_length"]
        return self.decoded(*span, row["index"], camera)

    def decoded(self, shard: str, offset: int, length: int, index: int, camera: str) -> np.ndarray:
        """RGB uint8 of `camera`'s image of frame `index`: `length` bytes at `offset` of
        `shard`, as a manifest row records it."""
        buf = os.pread(self._fd(shard), int(length), int(offset))
        if len(buf) != length:
            raise BadInputError(self.root / shard, "shard is truncated")
        img = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR_RGB)
        if img is None:
            why = f"{camera} image of frame {index} does not decode"
            raise BadInputError(self.root / shard, why)
        return img

    def close(self) -> None:
        for fd in self._fds.values():
            os.close(fd)
        self._fds = {}


def _fit(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if img.shape[:2] == (h, w):
        return img
    if img.shape[0] >= h and img.shape[1] >= w and img.shape[0] - h < 2 and img.shape[1] - w < 2:
        return img[:h, :w]
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


# -- the features and their columns ---------------------------------------------------------


def features(plan: _Plan) -> dict[str, dict[str, Any]]:
    """info.json's `features` (less the video `info` blocks, read back after encoding)."""
    h, w = plan.size
    out: dict[str, dict[str, Any]] = {
        image_key(c): {
            "dtype": "video",
            "shape": [h, w, 3],
            "names": ["height", "width", "channels"],
        }
        for c in plan.cameras
    }
    if plan.state_names:
        n = len(plan.state_names)
        out[STATE] = {"dtype": "float32", "shape": [n], "names": list(plan.state_names)}
    out[ACTION] = {"dtype": "float32", "shape": [1], "names": [plan.action_name]}
    out[WEIGHT] = {"dtype": "float32", "shape": [1], "names": None}
    out[LOG_TIME] = {"dtype": "int64", "shape": [1], "names": None}
    for key, dtype in INDEX_FEATURES.items():
        out[key] = {"dtype": dtype, "shape": [1], "names": None}
    return out


def _arrow_type(ft: dict[str, Any]) -> pa.DataType:
    value = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
    return value if ft["shape"] == [1] else pa.list_(value, ft["shape"][0])


def _hf_feature(ft: dict[str, Any]) -> dict[str, Any]:
    """The Hugging Face `datasets` description of a column, as its writer stores it."""
    value = {"dtype": ft["dtype"], "_type": "Value"}
    return (
        value
        if ft["shape"] == [1]
        else {"feature": value, "length": ft["shape"][0], "_type": "List"}
    )


def data_schema(fts: dict[str, dict[str, Any]]) -> pa.Schema:
    """Schema of the data files: every non-video feature, in order, with the `huggingface`
    metadata `datasets` writes (so the files read as LeRobot's own)."""
    cols = {k: ft for k, ft in fts.items() if ft["dtype"] != "video"}
    hf = {"info": {"features": {k: _hf_feature(ft) for k, ft in cols.items()}}}
    fields = [pa.field(k, _arrow_type(ft)) for k, ft in cols.items()]
    return pa.schema(fields, metadata={"huggingface": json.dumps(hf)})


def _column(values: np.ndarray, typ: pa.DataType) -> pa.Array:
    if pa.types.is_fixed_size_list(typ):
        flat = pa.array(values.reshape(-1), typ.value_type)
        return pa.FixedSizeListArray.from_arrays(flat, typ.list_size)
    return pa.array(values, typ)


# -- writing --------------------------------------------------------------------------------


class _DataFiles:
    """`data/chunk-XXX/file-XXX.parquet`: one row group per episode, a new file once the open
    one would reach DATA_FILES_SIZE_IN_MB with the next episode (LeRobot's rule)."""

    def __init__(self, root: Path, schema: pa.Schema) -> None:
        self.root, self.schema = root, schema
        self.chunk, self.file = 0, 0
        self._writer: pq.ParquetWriter | None = None
        self._rows = 0

    def _path(self) -> Path:
        return self.root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)

    def write(self, table: pa.Table) -> tuple[int, int]:
        if self._writer is not None and self._rows:
            size = self._path().stat().st_size
            if size + size / self._rows * table.num_rows >= DATA_FILES_SIZE_IN_MB * 1024**2:
                self.close()
                self.chunk, self.file = next_file(self.chunk, self.file, CHUNKS_SIZE)
        if self._writer is None:
            self._path().parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(
                self._path(), self.schema, compression="snappy", use_dictionary=True
            )
            self._rows = 0
        self._writer.write_table(table)
        self._rows += table.num_rows
        return self.chunk, self.file

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None


class _Writer:
    """One export into the staging folder `root`."""

    def __init__(self, shard_set: ShardSet, plan: _Plan, root: Path, split: str) -> None:
        self.shard_set, self.plan, self.root, self.split = shard_set, plan, root, split
        self.features = features(plan)
        self.schema = data_schema(self.features)
        self.keys = [image_key(c) for c in plan.cameras]

    def write(self, progress: Progress) -> None:
        plan = self.plan
        reader = _FrameReader(self.shard_set.shard_dir)
        videos = {
            key: VideoFiles(
                self.root, key, plan.fps, plan.size, VIDEO_FILES_SIZE_IN_MB, CHUNKS_SIZE
            )
            for key in self.keys
        }
        data = _DataFiles(self.root, self.schema)
        episodes: list[dict[str, Any]] = []
        progress.start("export to LeRobot", plan.rows.height * len(plan.cameras))
        try:
            for ep, (start, end) in enumerate(zip(plan.starts, plan.ends, strict=True)):
                record = self._episode(ep, int(start), int(end), reader, videos, data, progress)
                episodes.append(record)
            for v in videos.values():
                v.close()
            data.close()
        except BaseException:
            for v in videos.values():
                v.abort()
            data.close()
            raise
        finally:
            reader.close()
        for key, v in videos.items():
            self.features[key]["info"] = video_info(v.first_file)
        self._write_meta(episodes)

    def _episode(
        self,
        ep: int,
        start: int,
        end: int,
        reader: _FrameReader,
        videos: dict[str, VideoFiles],
        data: _DataFiles,
        progress: Progress,
    ) -> dict[str, Any]:
        plan, n = self.plan, end - start
        rows = plan.rows.slice(start, n)
        sampled = sampled_frames(n)
        image_stats = {key: ImageStats() for key in self.keys}
        for v in videos.values():
            v.begin_episode(n)
        # a camera's frames one after another, as LeRobot encodes an episode's videos: one
        # encoder works at a time (interleaved frame by frame cost more: benchmarks/README.md)
        for camera, key in zip(plan.cameras, self.keys, strict=True):
            prefix = "frame" if camera == "front" else camera
            spans = rows.select("shard", f"{prefix}_offset", f"{prefix}_length", "index")
            for i, (shard, offset, length, index) in enumerate(spans.iter_rows()):
                rgb = _fit(reader.decoded(shard, offset, length, index, camera), plan.size)
                videos[key].add(rgb)
                if i in sampled:
                    image_stats[key].add(rgb)
                progress.advance(1)
        columns = self._columns(rows, ep, start)
        table = pa.table(
            [_column(columns[f.name], f.type) for f in self.schema], schema=self.schema
        )
        chunk, file = data.write(table)
        record: dict[str, Any] = {
            "episode_index": ep,
            "tasks": [TASK],
            "length": n,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": start,
            "dataset_to_index": end,
        }
        for key, v in videos.items():
            span = v.end_episode()
            record[f"videos/{key}/chunk_index"] = span.chunk
            record[f"videos/{key}/file_index"] = span.file
            record[f"videos/{key}/from_timestamp"] = span.from_timestamp
            record[f"videos/{key}/to_timestamp"] = span.to_timestamp
        stats: dict[str, Stats] = {key: image_stats[key].stats() for key in self.keys}
        stats.update({k: vector_stats(v) for k, v in columns.items()})
        record["_stats"] = stats
        first = rows.row(0, named=True)
        record["atn_data/clip"] = first["clip"]
        record["atn_data/segment"] = int(first["segment"])
        record["atn_data/split"] = first["split"]
        return record

    def _columns(self, rows: pl.DataFrame, ep: int, start: int) -> dict[str, np.ndarray]:
        """The episode's data columns, by feature, as numpy arrays of the feature's dtype."""
        n, plan = rows.height, self.plan
        cols: dict[str, np.ndarray] = {}
        if plan.state_names:
            cols[STATE] = rows.select(plan.state_names).to_numpy().astype(np.float32)
        cols[ACTION] = rows["steering_deg"].to_numpy().astype(np.float32)
        cols[WEIGHT] = rows["weight"].fill_null(1.0).to_numpy().astype(np.float32)
        cols[LOG_TIME] = rows["log_time_ns"].to_numpy().astype(np.int64)
        frame_index = np.arange(n, dtype=np.int64)
        cols["timestamp"] = (frame_index / plan.fps).astype(np.float32)
        cols["frame_index"] = frame_index
        cols["episode_index"] = np.full(n, ep, np.int64)
        cols["index"] = np.arange(start, start + n, dtype=np.int64)
        cols["task_index"] = np.zeros(n, np.int64)
        return cols

    # -- metadata ---------------------------------------------------------------------------

    def _write_meta(self, episodes: list[dict[str, Any]]) -> None:
        meta = self.root / "meta"
        meta.mkdir(exist_ok=True)
        order = list(self.features)
        per_episode = [e.pop("_stats") for e in episodes]
        stats = {k: as_lists(aggregate([s[k] for s in per_episode])) for k in order}
        _write_json(meta / "stats.json", stats)
        self._write_episodes(episodes, per_episode, order)
        _write_tasks(meta / "tasks.parquet")
        _write_json(meta / "info.json", self._info(len(episodes)))
        _write_json(self.root / PROVENANCE_PATH, self._provenance())

    def _write_episodes(
        self, episodes: list[dict[str, Any]], stats: list[dict[str, Stats]], order: list[str]
    ) -> None:
        columns: dict[str, list[Any]] = {}
        for record, ep_stats in zip(episodes, stats, strict=True):
            extra = {k: record.pop(k) for k in list(record) if k.startswith("atn_data/")}
            flat = dict(record)
            for key in order:
                for stat, value in as_lists(ep_stats[key]).items():
                    flat[f"stats/{key}/{stat}"] = value
            flat["meta/episodes/chunk_index"] = 0
            flat["meta/episodes/file_index"] = 0
            flat.update(extra)
            for k, v in flat.items():
                columns.setdefault(k, []).append(v)
        path = self.root / EPISODES_PATH
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(
            pa.Table.from_pydict(columns),
            path,
            compression="snappy",
            use_dictionary=True,
            row_group_size=EPISODES_ROW_GROUP,
        )

    def _info(self, total_episodes: int) -> dict[str, Any]:
        plan = self.plan
        if self.split == "all":
            trains = int((plan.rows["split"].to_numpy()[plan.starts] == "train").sum())
            splits = {"train": f"0:{trains}", "test": f"{trains}:{total_episodes}"}
            splits = {k: v for k, v in splits.items() if v.split(":")[0] != v.split(":")[1]}
        else:
            splits = {self.split: f"0:{total_episodes}"}
        formats = sorted(set(plan.rows["source_format"].to_list()))
        return {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": "+".join(formats),
            "total_episodes": total_episodes,
            "total_frames": plan.rows.height,
            "total_tasks": 1,
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": plan.fps,
            "splits": splits,
            "data_path": DATA_PATH,
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            "features": self.features,
        }

    def _provenance(self) -> dict[str, Any]:
        plan = self.plan
        report_path = self.shard_set.root / REPORT_NAME
        try:
            report = json.loads(report_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            report = None
        return {
            "tool": f"atn-data {__version__}",
            "shards": self.shard_set.root.name,
            "split": self.split,
            "fps": plan.fps,
            "recorded_rate_hz": round(plan.recorded_hz, 6),
            "timestamps": "frame_index / fps; the recorded time is the log_time_ns column",
            "episodes": "one per curated segment, cut where the log time steps more than "
            f"{MISSING_FRAME_FACTOR} frame periods",
            "action": f"{plan.action_name}: human steering, degrees, positive steers right",
            "weight": "curation's repeat weight for sampling (1 on test)",
            "video": {"codec": CODEC, "options": CODEC_OPTIONS, "pix_fmt": "yuv420p"},
            "notes": plan.notes,
            "curate_report": report,
        }


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=4, ensure_ascii=False), encoding="utf-8")


def _write_tasks(path: Path) -> None:
    """`meta/tasks.parquet` as pandas writes LeRobot's task table: the task text is the
    (unnamed) index, `task_index` the column."""
    index = "__index_level_0__"
    pandas_meta = {
        "index_columns": [index],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": index,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }
    schema = pa.schema(
        [pa.field("task_index", pa.int64()), pa.field(index, pa.large_string())],
        metadata={"pandas": json.dumps(pandas_meta)},
    )
    table = pa.table(
        [pa.array([0], pa.int64()), pa.array([TASK], pa.large_string())], schema=schema
    )
    pq.write_table(table, path, compression="snappy")
