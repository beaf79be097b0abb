"""Comma.ai research dataset (2016) clips: `camera/<clip>.h5` + `log/<clip>.h5` to MCAP.

Quirks handled (FORMATS.md): `X` is 40k-100k frames and is read a block at a time (mapped
where it is stored contiguous, else in h5py slices), never whole;
`cam1_ptr` is a float frame index and a frame's time is that of the first log row pointing at
it; steering is fixed point (raw / 10 = degrees at the steering wheel); every log signal is on
one 100 Hz time base; clips lack some keys (null fields, not failures).
"""

from __future__ import annotations

import mmap
import os
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import compress
from pathlib import Path

import h5py
import numpy as np

from atn_data.errors import (
    BadFieldError,
    BadInputError,
    ChangedSourceError,
    MissingSignalError,
    NotHDF5Error,
    TruncatedFileError,
    UnsafePathError,
)
from atn_data.importers.common import (
    ImportJob,
    ImportOptions,
    ImportResult,
    SourceWatch,
    check_source,
    encode_planes,
    hashing,
    make_provenance,
    source_file_entries,
    source_file_entry,
)
from atn_data.layout import (
    CAMERA_FRONT,
    CONTROLS,
    CONTROLS_TEMPLATE,
    KINEMATICS,
    KINEMATICS_TEMPLATE,
    STEERING,
    Payload,
    RecordingWriter,
    controls_payloads,
    kinematics_payloads,
    number_bytes,
    steering_payloads,
    steering_template,
)
from atn_data.progress import Advance
from atn_data.protobuf import image_heads, image_parts, image_tail
from schemas.constants import COMMA_STEER_RATIO

NAME = "comma"
REQUIRED_LOG_KEYS = ("times", "cam1_ptr", "steering_angle")
# Log key -> (topic field). Any may be absent from a clip.
OPTIONAL_LOG_KEYS = {
    "speed": "speed_mps",
    "car_accel": "accel_mps2",
    "app_v_yaw": "yaw_rate_dps",
    "gas": "throttle",
    "brake": "brake",
}
LOG_BLOCK_ROWS = 1_000  # 10 s of log at 100 Hz per read: ~200 frames, 30 MB raw, in memory
FRAME_SLICE = 128  # frames per read from X: ~20 MB
ENCODE_WORKERS = 2
BLOCKS_AHEAD = 2  # encoded blocks in flight: bounds memory to a few hundred frames
SLOTS = BLOCKS_AHEAD + 1  # blocks whose frames are in shared memory at once
SLOT_BYTES = 8 * 1024 * 1024  # a block's frames: ~200 of ~20 KB; any past it come pickled
MAX_TIME_S = 9.2e9  # times beyond this overflow int64 nanoseconds: bad times
MAX_FRAME_INDEX = 2.0**53  # cam1_ptr beyond this cannot be an index (and overflows the cast)


@contextmanager
def open_h5(path: Path) -> Iterator[h5py.File]:
    """`h5_file`, closed when the block ends."""
    f = h5_file(path)
    try:
        yield f
    finally:
        f.close()


def h5_file(path: Path) -> h5py.File:
    """Open an HDF5 file read-only, naming the file in the error when it is not one (or is a
    FIFO or device, which would hang or never end)."""
    try:
        check_source(path, "HDF5 file")
    except UnsafePathError as exc:
        raise NotHDF5Error(path, f"not an HDF5 file ({exc.problem})") from exc
    except BadInputError as exc:
        raise NotHDF5Error(path, "file not found") from exc
    try:
        return h5py.File(path, "r")
    except FileNotFoundError as exc:
        raise NotHDF5Error(path, "file not found") from exc
    except OSError as exc:
        text = str(exc)
        if "truncated" in text:
            raise TruncatedFileError(path, "truncated HDF5 file") from exc
        raise NotHDF5Error(path, "not an HDF5 file") from exc


def _dataset(f: h5py.File, key: str, path: Path) -> h5py.Dataset:
    obj = f.get(key)
    if not isinstance(obj, h5py.Dataset):
        raise MissingSignalError(path, f"no `{key}` dataset")
    return obj


def _signal(f: h5py.File, key: str, path: Path) -> h5py.Dataset:
    """A log signal, checked to be what every reader of it assumes: numbers, one per row."""
    ds = _dataset(f, key, path)
    numeric = np.issubdtype(ds.dtype, np.number) or np.issubdtype(ds.dtype, np.bool_)
    one_per_row = ds.ndim == 1 or (ds.ndim == 2 and ds.shape[1] == 1)
    if not (numeric and one_per_row):
        raise BadFieldError(
            path, f"`{key}` must be one number per row, got {ds.dtype} of shape {ds.shape}"
        )
    return ds


def _read(ds: h5py.Dataset, a: int, b: int, path: Path) -> np.ndarray:
    """Read ds[a:b]; a read error in a file h5py opened is a truncated or damaged file."""
    try:
        return ds[a:b]
    except OSError as exc:
        raise TruncatedFileError(path, f"cannot read `{ds.name}` rows {a}..{b}: {exc}") from exc


def _new_frame_rows(ptr: np.ndarray, valid: np.ndarray, seen_max: int) -> np.ndarray:
    """Rows whose frame index has not been pointed at before (the first row per frame)."""
    p = np.where(valid, ptr, -1)
    running = np.maximum.accumulate(np.concatenate(([seen_max], p)))[:-1]
    return np.flatnonzero(valid & (p > running))


class _Clip:
    """One open clip pair and the state carried between log blocks."""

    def __init__(self, cam: h5py.File, log: h5py.File, job: ImportJob) -> None:
        self.cam_path, self.log_path = job.sources["camera"], job.sources["log"]
        self.watch = SourceWatch([self.cam_path, self.log_path])
        self.X = _dataset(cam, "X", self.cam_path)
        if self.X.ndim != 4 or self.X.shape[1] != 3 or self.X.dtype != np.uint8:
            raise MissingSignalError(
                self.cam_path, f"`X` must be uint8 (N, 3, H, W), got {self.X.dtype} {self.X.shape}"
            )
        self.required = {k: _signal(log, k, self.log_path) for k in REQUIRED_LOG_KEYS}
        self.optional = {
            k: _signal(log, k, self.log_path)
            for k in OPTIONAL_LOG_KEYS
            if isinstance(log.get(k), h5py.Dataset)
        }
        lengths = {k: len(ds) for k, ds in {**self.required, **self.optional}.items()}
        self.rows = min(lengths.values())
        self.short_keys = sorted(k for k, n in lengths.items() if n > self.rows)

    def block(self, a: int, b: int) -> dict[str, np.ndarray]:
        """Rows a..b of every signal as float64 vectors."""
        signals = {**self.required, **self.optional}
        return {
            k: np.asarray(_read(ds, a, b, self.log_path), dtype=np.float64).reshape(b - a)
            for k, ds in signals.items()
        }


def import_comma(
    job: ImportJob, out_path: Path, options: ImportOptions, progress: Advance | None = None
) -> ImportResult:
    """Import one Comma clip pair into `out_path` (atomically).

    Frames are read and encoded in worker processes, a few log blocks ahead of this process,
    which writes the 100 Hz log rows and the encoded frames in time order. The workers hand
    the encoded frames back in memory shared with this process (`_Slots`), not through the
    pool's pipe: pickling and piping ~20 KB a frame cost more than writing its 15 log rows.
    """
    result = ImportResult(job=job, output=out_path)
    slots = _Slots()
    with (
        slots.inherited(),
        ProcessPoolExecutor(max_workers=ENCODE_WORKERS) as pool,
        slots.hash_stopped_on_error(),  # else the pool's exit waits for the whole hash
    ):
        pool.submit(int).result()  # start the workers before this process opens files or threads
        slots.forked()
        with open_h5(job.sources["camera"]) as cam, open_h5(job.sources["log"]) as log:
            clip = _Clip(cam, log, job)
            if clip.short_keys:
                why = f"log rows beyond the shortest signal ({', '.join(clip.short_keys)})"
                result.skipped[why] = 1
            # hashed mapped in a worker, where a source cut short under the map is survivable
            sources = [clip.cam_path, clip.log_path]
            hashes = pool.submit(hash_sources, sources, slots.ticket(STOP_SLOT))
            with RecordingWriter(out_path, direct=True) as writer:
                with clip.watch.blamed(BrokenProcessPool, BadInputError):
                    frame_times = _write_blocks(
                        clip, pool, slots, writer, options, result, progress
                    )
                    source_files = hashes.result()
                clip.watch.check()  # the frames and digests are of the files as they were opened
                missing = clip.X.shape[0] - len(frame_times)
                if missing > 0:
                    result.skipped["camera frames no log row points at"] = missing
                prov = _provenance(job, clip, options, source_files, frame_times)
                writer.add_provenance(prov)
                result.messages = sum(writer.counts.values())
    result.frames = len(frame_times)
    result.skipped = +result.skipped  # drop zero counts
    return result


def _write_blocks(clip, pool, slots, writer, options, result, progress) -> list[int]:
    """Plan each log block, have its frames encoded ahead, write blocks in order. Block k's
    frames go to slot k % SLOTS: the block that used it before was written before k is
    submitted (at most BLOCKS_AHEAD blocks wait)."""
    pending: deque[tuple[_Block, int, Future]] = deque()
    frame_times: list[int] = []
    fmt = options.image_format
    seen_max = -1
    for k, a in enumerate(range(0, clip.rows, LOG_BLOCK_ROWS)):
        b = min(a + LOG_BLOCK_ROWS, clip.rows)
        block, seen_max = _plan_block(clip, a, b, seen_max, result)
        slot = k % SLOTS
        job = pool.submit(
            encode_frames, str(clip.cam_path), block.frame_indices, options, slots.ticket(slot)
        )
        pending.append((block, slot, job))
        if len(pending) > BLOCKS_AHEAD:
            _write_block(*_done(pending.popleft(), slots), writer, fmt, frame_times)
        if progress:
            progress(b - a)
    while pending:
        _write_block(*_done(pending.popleft(), slots), writer, fmt, frame_times)
    if not frame_times:
        raise MissingSignalError(clip.log_path, "no log row points at a camera frame")
    return frame_times


def _done(item: tuple[_Block, int, Future], slots: _Slots) -> tuple[_Block, list]:
    block, slot, future = item
    return block, slots.frames(slot, future.result())


class _Slots:
    """Memory shared with the encode workers, SLOTS slots of SLOT_BYTES: a worker writes a
    block's encoded frames one after another into the block's slot and returns their lengths;
    a frame that does not fit comes back as bytes. The memory is anonymous and inherited when
    the pool forks its workers (module global `_inherited`, created before the fork); a
    ticket names it, so a worker that did not inherit this one (spawned, or forked for
    another import) returns bytes."""

    def __init__(self) -> None:
        self.name = os.urandom(8).hex()
        size = SLOTS * SLOT_BYTES + mmap.PAGESIZE  # and a page for the hash's stop byte
        self._memory = mmap.mmap(-1, size)  # MAP_SHARED | MAP_ANONYMOUS: forked, it is shared
        self._view = memoryview(self._memory)

    @contextmanager
    def hash_stopped_on_error(self) -> Iterator[None]:
        """Inside: an error sets the stop byte the workers' hash looks at (`hash_sources`)."""
        try:
            yield
        except BaseException:
            self._memory[STOP_SLOT * SLOT_BYTES] = 1
            raise

    @contextmanager
    def inherited(self) -> Iterator[None]:
        global _inherited
        _inherited = (self.name, self._memory)
        try:
            yield
        finally:
            self.forked()

    def forked(self) -> None:
        """The workers are forked: this process no longer offers the memory to new ones."""
        global _inherited
        if _inherited is not None and _inherited[0] == self.name:
            _inherited = None

    def ticket(self, slot: int) -> tuple[str, int]:
        return self.name, slot

    def frames(self, slot: int, sent: list[int | bytes]) -> list[memoryview | bytes]:
        """A worker's answer as the frames: views into the slot, or the bytes it returned."""
        pos = slot * SLOT_BYTES
        out: list[memoryview | bytes] = []
        for item in sent:
            if isinstance(item, int):
                out.append(self._view[pos : pos + item])
                pos += item
            else:
                out.append(item)
        return out


_inherited: tuple[str, mmap.mmap] | None = None
STOP_SLOT = SLOTS  # the ticket of the page after the slots: its first byte set stops the hash


class _SharedStop:
    """The stop byte of memory this worker inherited, as `hash_file` asks a stop event."""

    def __init__(self, memory: mmap.mmap, at: int) -> None:
        self._memory, self._at = memory, at

    def is_set(self) -> bool:
        return self._memory[self._at] != 0


def hash_sources(paths: list[Path], ticket: tuple[str, int]) -> list[dict[str, object]]:
    """In a worker: the provenance's entries of the clip's files (mapped: see `hash_file`),
    stopped within a window once the import sets the stop byte of the memory it inherited."""
    ours = _inherited is not None and _inherited[0] == ticket[0]
    hashing.stop = _SharedStop(_inherited[1], ticket[1] * SLOT_BYTES) if ours else None
    try:
        return source_file_entries(paths, 2, True)
    finally:
        hashing.stop = None


@dataclass
class _Block:
    """One block of log rows, ready to write: times, values and the frames first seen."""

    rows: list[int]  # row offsets within the block with a sound time
    t_ns: list[int]
    steering: list[float]
    nan_steering: np.ndarray
    columns: dict[str, np.ndarray | None]  # optional signals, None where the clip lacks one
    frame_at: dict[int, int]  # row offset -> position in frame_indices
    frame_indices: list[int]


def _plan_block(
    clip: _Clip, a: int, b: int, seen_max: int, result: ImportResult
) -> tuple[_Block, int]:
    """Read log rows a..b and find the frames they first point at."""
    log = clip.block(a, b)
    times = np.asarray(log["times"], dtype=np.float64)
    ptr = np.asarray(log["cam1_ptr"], dtype=np.float64)
    steer = np.asarray(log["steering_angle"], dtype=np.float64) / 10.0
    ok_time = np.isfinite(times) & (times >= 0) & (times < MAX_TIME_S)
    result.skipped["log rows with a bad time"] += int((~ok_time).sum())
    valid_ptr = ok_time & np.isfinite(ptr) & (ptr >= 0) & (ptr < MAX_FRAME_INDEX)
    ptr_int = np.where(valid_ptr, ptr, -1).astype(np.int64)
    new_rows = _new_frame_rows(ptr_int, valid_ptr, seen_max)
    if len(new_rows):
        seen_max = max(seen_max, int(ptr_int[new_rows].max()))
    in_x = ptr_int[new_rows] < clip.X.shape[0]
    result.skipped["frames beyond the end of X"] += int((~in_x).sum())
    new_rows = new_rows[in_x]
    nan_steer = ~np.isfinite(steer)
    result.skipped["log rows with NaN steering"] += int((nan_steer & ok_time).sum())
    block = _Block(
        rows=np.flatnonzero(ok_time).tolist(),
        t_ns=np.round(np.where(ok_time, times, 0) * 1e9).astype(np.int64).tolist(),
        steering=steer.tolist(),
        nan_steering=nan_steer,
        columns={k: _column(log, k) for k in OPTIONAL_LOG_KEYS},
        frame_at={row: i for i, row in enumerate(new_rows.tolist())},
        frame_indices=ptr_int[new_rows].tolist(),
    )
    return block, seen_max


def _write_block(
    block: _Block,
    frames: list[memoryview | bytes],
    writer: RecordingWriter,
    fmt: str,
    frame_times: list[int],
) -> None:
    """Write a block's log rows and frames in time order, in one batch (`_write_rows`); a
    block with a topic the recording has not met yet goes message by message, so that its
    channel is registered where mcap registers it (`_write_messages`): the same bytes."""
    if not _write_rows(block, frames, writer, fmt, frame_times):
        _write_messages(block, frames, writer, fmt, frame_times)


def _present(block: _Block) -> np.ndarray:
    """(rows, 4): which of a row's messages it has (frame, steering, kinematics, controls)."""
    present = np.zeros((len(block.steering), 4), dtype=bool)
    present[block.rows, 1:] = True
    present[:, 1] &= ~block.nan_steering
    present[list(block.frame_at), 0] = True  # frames are of rows with a sound time
    return present


def _write_rows(
    block: _Block,
    frames: list[memoryview | bytes],
    writer: RecordingWriter,
    fmt: str,
    frame_times: list[int],
) -> bool:
    """`_write_messages` as columns (`RecordingWriter.write_batch`): a row's log records are
    one `%` of a template with its headers and number texts, its frame's record is four parts
    (the frame not copied). False where the writer cannot take the batch."""
    n = len(block.steering)
    cols = block.columns
    present = _present(block)
    t_ns = np.asarray(block.t_ns, dtype=np.int64)
    frame_rows = list(block.frame_at)
    data = [frames[j] for j in block.frame_at.values()]  # byte-wide: slot views or bytes
    sizes = np.fromiter(map(len, data), dtype=np.int64, count=len(data))
    heads = image_heads(t_ns[frame_rows], sizes)
    tail = image_tail(fmt, CAMERA_FRONT.rsplit("/", 1)[-1])
    texts = {
        "steering": number_bytes(block.steering, n),
        **{k: number_bytes(cols[k], n) for k in _KINEMATICS_KEYS + _CONTROLS_KEYS if k},
        None: number_bytes(None, n),
    }
    lengths = np.zeros((n, 4), dtype=np.int64)
    lengths[frame_rows, 0] = np.fromiter(map(len, heads), np.int64, len(heads)) + sizes + len(tail)
    lengths[:, 1] = _STEERING_BYTES[1] + texts["steering"][1]
    lengths[:, 2] = KINEMATICS_TEMPLATE[1] + sum(texts[k][1] for k in _KINEMATICS_KEYS)
    lengths[:, 3] = CONTROLS_TEMPLATE[1] + sum(texts[k][1] for k in _CONTROLS_KEYS)
    rows, slots = np.nonzero(present)  # the messages, in row order

    def assemble(headers: np.ndarray) -> list[bytes | memoryview]:
        at = np.full((n, 4), -1, dtype=np.int64)
        at[rows, slots] = np.arange(len(rows))
        records = headers.view(f"V{headers.dtype.itemsize}")
        logged = np.empty(n, dtype=object)
        logged[:] = b""
        full = np.flatnonzero(present[:, 1] & present[:, 3])
        bare = np.flatnonzero(~present[:, 1] & present[:, 3])  # NaN steering: no steering
        for which, template, steer in ((full, _ROW_FULL, True), (bare, _ROW_BARE, False)):
            if not len(which):
                continue
            fields = []
            if steer:
                fields += [records[at[which, 1]].tolist(), texts["steering"][0][which].tolist()]
            fields.append(records[at[which, 2]].tolist())
            fields += [texts[k][0][which].tolist() for k in _KINEMATICS_KEYS]
            fields.append(records[at[which, 3]].tolist())
            fields += [texts[k][0][which].tolist() for k in _CONTROLS_KEYS]
            logged[which] = list(map(template.__mod__, zip(*fields, strict=True)))
        logged = logged.tolist()
        image_records = records[at[frame_rows, 0]].tolist()
        parts: list[bytes | memoryview] = []
        prev = 0
        for row, record, head, frame in zip(frame_rows, image_records, heads, data, strict=True):
            parts += logged[prev:row]
            parts += (record, head, frame, tail)
            prev = row
        parts += logged[prev:]
        return parts

    ok = writer.write_batch(_ROW_TOPICS, slots, t_ns[rows], lengths[rows, slots], assemble)
    if ok:
        frame_times.extend(t_ns[frame_rows].tolist())
    return ok


# A row's kinematics and controls fields: the clip's columns, None for those it never has.
_KINEMATICS_KEYS = ("speed", "car_accel", None, None, "app_v_yaw")
_CONTROLS_KEYS = ("gas", "brake")
_STEERING_BYTES = steering_template("steering_wheel")
# A row's log records: each a header (`%b`) then its payload's template.
_ROW_BARE = b"%b" + KINEMATICS_TEMPLATE[0] + b"%b" + CONTROLS_TEMPLATE[0]
_ROW_FULL = b"%b" + _STEERING_BYTES[0] + _ROW_BARE


def _write_messages(
    block: _Block,
    frames: list[memoryview | bytes],
    writer: RecordingWriter,
    fmt: str,
    frame_times: list[int],
) -> None:
    """Write a block's log rows and frames in time order, in one batch: each row's payloads are
    formatted a column at a time, and laid out in row order (frame, steering, kinematics,
    controls; those a row lacks left out) by a mask rather than a loop over rows."""
    n = len(block.steering)
    cols = block.columns
    steering = steering_payloads(block.steering, "steering_wheel")
    kinematics = kinematics_payloads(
        n, speed_mps=cols["speed"], accel_mps2=cols["car_accel"], yaw_rate_dps=cols["app_v_yaw"]
    )
    controls = controls_payloads(n, throttle=cols["gas"], brake=cols["brake"])
    t_ns = block.t_ns
    frame_id = CAMERA_FRONT.rsplit("/", 1)[-1]
    images: list[Payload | None] = [None] * n
    for row, j in block.frame_at.items():  # rows in increasing order
        t = t_ns[row]
        images[row] = image_parts(t, frames[j], fmt, frame_id)  # the frame copied once
        frame_times.append(t)
    present = _present(block).ravel()
    payloads: list[Payload | None] = [None] * (4 * n)
    payloads[0::4], payloads[1::4], payloads[2::4], payloads[3::4] = (
        images,
        steering,
        kinematics,
        controls,
    )
    topics = compress(_ROW_TOPICS * n, present)
    times = np.repeat(np.asarray(t_ns, dtype=np.int64), 4)[present].tolist()
    writer.write_many(zip(topics, times, compress(payloads, present), strict=True))


_ROW_TOPICS = [CAMERA_FRONT, STEERING, KINEMATICS, CONTROLS]  # a row's messages, in order


class _CameraFile:
    """A worker's open camera file. `X` as HDF5 stores it in a Comma clip (one contiguous,
    unfiltered block of uint8 frames) is read through a memory map of each block's frames:
    the pixels straight from the page cache, where h5py's read copies every frame into a new
    array first (about as much CPU again as merging its planes, and most of it in the
    kernel). Any other layout, or a block the file is too short to hold, is read with h5py."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.h5 = h5_file(path)
        self.X = self.h5["X"]
        self._offset = _contiguous_offset(self.X, path)

    def mapped(self, lo: int, hi: int) -> np.ndarray | None:
        """Frames lo..hi as an (n, 3, H, W) array over a map of the file (unmapped when the
        array and every view of it are gone), or None where X is to be read with h5py."""
        if self._offset is None:
            return None
        frame_bytes = int(np.prod(self.X.shape[1:]))
        start = self._offset + lo * frame_bytes
        aligned = start - start % mmap.ALLOCATIONGRANULARITY
        length = start - aligned + (hi - lo) * frame_bytes
        with open(self.path, "rb") as f:
            if os.fstat(f.fileno()).st_size < aligned + length:  # cut short since it was opened
                raise ChangedSourceError(self.path, "cut short while it was imported")
            window = mmap.mmap(f.fileno(), length, access=mmap.ACCESS_READ, offset=aligned)
        window.madvise(mmap.MADV_SEQUENTIAL)
        block = np.frombuffer(window, np.uint8, (hi - lo) * frame_bytes, start - aligned)
        return block.reshape(hi - lo, *self.X.shape[1:])

    def close(self) -> None:
        self.h5.close()


def _contiguous_offset(X: h5py.Dataset, path: Path) -> int | None:
    """Where X's frames start in the file, when they lie there as one contiguous, unfiltered
    block that the file holds whole (a truncated file is left to h5py, which names it)."""
    plist = X.id.get_create_plist()
    layout_ok = plist.get_layout() == h5py.h5d.CONTIGUOUS
    if not layout_ok or plist.get_nfilters() or plist.get_external_count():
        return None
    offset, size = X.id.get_offset(), X.id.get_storage_size()
    if offset is None or size != X.size * X.dtype.itemsize:
        return None
    return offset if offset + size <= path.stat().st_size else None


_worker_files: dict[str, _CameraFile] = {}


def encode_frames(
    cam_path: str, indices: list[int], options: ImportOptions, ticket: tuple[str, int] | None = None
) -> list[int | bytes]:
    """In a worker process: read frames `indices` (increasing) from X and encode each once.
    The camera file stays open in the worker between calls. With the ticket of memory this
    worker inherited (`_Slots`), frames are written one after another into its slot and
    returned as lengths; otherwise (or past the slot's end) as bytes."""
    if cam_path not in _worker_files:
        for camera in _worker_files.values():
            camera.close()
        _worker_files.clear()
        _worker_files[cam_path] = _CameraFile(Path(cam_path))
    camera = _worker_files[cam_path]
    memory, pos, end = None, 0, 0  # no slot: every frame comes back as bytes
    if ticket is not None and _inherited is not None and _inherited[0] == ticket[0]:
        memory, pos = _inherited[1], ticket[1] * SLOT_BYTES
        end = pos + SLOT_BYTES
    out: list[int | bytes] = []
    for frame in _frames(camera, indices):
        data = encode_planes(frame, options)
        if memory is not None and pos + len(data) <= end:
            memory[pos : pos + len(data)] = data  # OpenCV's buffer copied once, into the slot
            pos += len(data)
            out.append(len(data))
        else:
            out.append(data.tobytes())
    return out


def _frames(camera: _CameraFile, indices: list[int]) -> Iterator[np.ndarray]:
    """Frames `indices` (increasing) of X: from one map of the block, or read in slices with
    h5py. No read goes past the block's last frame."""
    if not indices:
        return
    X, last = camera.X, indices[-1] + 1
    block = camera.mapped(indices[0], last)
    if block is not None:
        for index in indices:
            yield block[index - indices[0]]
        return
    i = 0
    while i < len(indices):
        lo = indices[i]
        hi = min(lo + FRAME_SLICE, X.shape[0], last)
        chunk = _read(X, lo, hi, camera.path)
        while i < len(indices) and indices[i] < hi:
            yield chunk[indices[i] - lo]
            i += 1


def _column(log: dict[str, np.ndarray], key: str) -> np.ndarray | None:
    """A block's values of an optional signal, or None when the clip lacks it."""
    return log.get(key)


def _provenance(job, clip: _Clip, options, source_files, frame_times):
    dt = np.diff(np.asarray(frame_times, dtype=np.int64))
    cam_hz = round(1e9 / float(np.median(dt)), 3) if len(dt) else 0.0
    return make_provenance(
        job,
        source_files,
        options,
        units={
            "steering": "degrees at the steering wheel (steering_angle / 10)",
            "speed": "m/s",
            "accel": "m/s^2",
            "yaw_rate": "deg/s (app_v_yaw)",
            "time": "seconds of the log's `times`, as integer ns",
            "brake": "counts (brake_computer + brake_user)",
        },
        rates={"camera": cam_hz, "log": 100.0},
        steer_ratio=COMMA_STEER_RATIO,
        extra={
            "log_keys": sorted([*clip.required, *clip.optional]),
            "frames_in_X": int(clip.X.shape[0]),
        },
    )


# -- the format, as the registry asks it ---------------------------------------------------------


def root_jobs(root: Path) -> list[ImportJob]:
    """Every clip pair of a dataset root (`camera/<clip>.h5` + `log/<clip>.h5`)."""
    cams = {p.stem: p for p in sorted((root / "camera").glob("*.h5"))}
    logs = {p.stem: p for p in sorted((root / "log").glob("*.h5"))}
    unpaired = sorted(set(cams) ^ set(logs))
    if unpaired:
        which = "camera" if unpaired[0] in cams else "log"
        other = "log" if which == "camera" else "camera"
        raise BadInputError(root / which / f"{unpaired[0]}.h5", f"no matching {other}/ file")
    if not cams:
        raise BadInputError(root, "comma dataset root with no clips in camera/ and log/")
    return [ImportJob(NAME, name, {"camera": cams[name], "log": logs[name]}) for name in cams]


def file_job(path: Path) -> ImportJob:
    """A single file of a clip pair: its partner is the same name in the sibling folder."""
    role = path.parent.name
    if role not in ("camera", "log"):
        raise BadInputError(path, "a Comma clip file must sit in a camera/ or log/ folder")
    other = "log" if role == "camera" else "camera"
    partner = path.parent.parent / other / path.name
    if not partner.exists():
        raise BadInputError(partner, f"partner {other} file of {path.name} not found")
    pair = {role: path, other: partner}
    return ImportJob(NAME, path.stem, pair)


def log_rows(job: ImportJob) -> int:
    """Progress-bar units: the log's rows (0 when the log cannot be read)."""
    try:
        check_source(job.sources["log"], "log")
        with h5py.File(job.sources["log"], "r") as f:
            return len(f["times"]) if isinstance(f.get("times"), h5py.Dataset) else 0
    except (OSError, BadInputError):
        return 0


class CommaImporter:
    """A dataset root of clip pairs, or one file of a pair named on the command line."""

    name = NAME
    description = "Comma.ai research dataset 2016 (camera/ + log/ HDF5)"
    own_options: tuple[str, ...] = ()

    def detect(self, path: Path, in_tree: bool = False) -> bool:
        if path.is_dir():
            return (path / "camera").is_dir() and (path / "log").is_dir()
        return not in_tree and path.suffix.lower() in (".h5", ".hdf5")

    def jobs(self, path: Path) -> list[ImportJob]:
        return root_jobs(path) if path.is_dir() else [file_job(path)]

    def source_files(self, job: ImportJob) -> list[dict[str, object]]:
        return [source_file_entry(job.sources[k], levels=2) for k in ("camera", "log")]

    def size(self, job: ImportJob) -> int:
        return log_rows(job)

    def run(self, job, out_path, options, progress) -> ImportResult:
        return import_comma(job, out_path, options, progress)

    def clip_path(self, job: ImportJob) -> Path:
        camera = job.sources["camera"]  # root/camera/<clip>.h5: the root holds the clip
        return camera.parent.parent / camera.stem

    def skip_reason(self, path: Path) -> str | None:
        if path.suffix.lower() in (".h5", ".hdf5"):
            return "HDF5 files outside a Comma camera/ + log/ pair"
        return None


IMPORTER = CommaImporter()
