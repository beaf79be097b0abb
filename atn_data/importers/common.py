"""What every importer shares: options, results, provenance of source files, and the check
that an output is already complete and current."""

from __future__ import annotations

import json
import math
import mmap
import os
import stat
import threading
from collections import Counter, deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import blake3
import cv2
import numpy as np

from atn_data import __version__
from atn_data.errors import (
    AtnDataError,
    BadFieldError,
    BadInputError,
    ChangedSourceError,
    TruncatedFileError,
    UnsafePathError,
)
from atn_data.import_options import DONKEY_MAX_ANGLE_DEG as DONKEY_MAX_ANGLE_DEG
from atn_data.import_options import ImportOptions as ImportOptions
from atn_data.importers import registry
from atn_data.layout import HASH_ALGORITHM, Provenance, portable, portable_name
from atn_data.reader import RecordingReader

# The most a source image can hold: a 320x160 frame is ~20 KB as JPEG; even an 8000x6000 PNG
# fits. Bounds what one read takes whatever the file claims to be.
MAX_IMAGE_BYTES = 64 * 1024 * 1024
# A driving log or sidecar: one row per frame, ~200 bytes a row; a week of 15 Hz rows.
MAX_TABLE_BYTES = 2 * 1024 * 1024 * 1024
# How much of a source file `hash_file` reads at once (a buffer that stays in the L2 cache),
# or maps at once (a multiple of mmap.ALLOCATIONGRANULARITY).
HASH_BLOCK = 1024 * 1024
HASH_WINDOW = 8 * 1024 * 1024


@dataclass
class ImportJob:
    """One clip to import: its format, id and source files."""

    format: str
    clip_id: str
    sources: dict[str, Path]  # role -> file or folder ("camera", "log", "csv", ...)

    def __post_init__(self) -> None:
        # A clip named after a file or folder whose name is not UTF-8: its output, its
        # provenance and the summary name it with those bytes as %XX (`portable_name`).
        self.clip_id = portable_name(self.clip_id)

    @property
    def output_name(self) -> str:
        return f"{self.clip_id}.mcap"


@dataclass
class ImportResult:
    """What one import did: counts written and what was skipped, by reason."""

    job: ImportJob
    output: Path
    frames: int = 0
    messages: int = 0
    skipped: Counter = field(default_factory=Counter)
    up_to_date: bool = False
    undecodable: int = 0  # frames imported byte for byte that do not decode

    def warnings(self) -> list[str]:
        clip = self.job.clip_id
        lines = [f"{clip}: skipped {n} {why}" for why, n in sorted(self.skipped.items())]
        if self.undecodable:
            lines.append(
                f"{self.job.clip_id}: {self.undecodable} of {self.frames} frames do not decode "
                "(corrupt or truncated; imported as they are, curate drops them as bad_image)"
            )
        return lines


def hash_file(path: Path, root: Path | None = None, mapped: bool = False) -> str:
    """BLAKE3 (`HASH_ALGORITHM`, the provenance's digest of a source file), opened through
    `open_source` (no FIFO, device, or link out of `root`). Read a block at a time into one
    buffer; or, `mapped`, hashed where the page cache holds it, a window at a time (about a
    quarter less CPU on a camera file: no copy). A mapped file that shrinks meanwhile kills the
    process with SIGBUS, so `mapped` is only for a worker process whose death the importer
    reads as a changed source (`SourceWatch`); a read just ends early."""
    h = blake3.blake3()
    stop = getattr(hashing, "stop", None)  # a BackgroundHash's, or an importer worker's
    fd = open_source(path, root)
    try:
        size = os.fstat(fd).st_size
        if mapped:
            for offset in range(0, size, HASH_WINDOW):
                _check_stop(stop)
                length = min(HASH_WINDOW, size - offset)
                with mmap.mmap(fd, length, access=mmap.ACCESS_READ, offset=offset) as window:
                    window.madvise(mmap.MADV_SEQUENTIAL)
                    h.update(window)
        else:
            buffer = bytearray(max(1, min(HASH_BLOCK, size)))
            view = memoryview(buffer)
            while n := os.readv(fd, [buffer]):
                _check_stop(stop)
                h.update(view[:n])
    finally:
        os.close(fd)
    return h.hexdigest()


class SourceWatch:
    """Source files' size and modification time when an import opened them, to be checked
    before its output is kept: a source cut short or rewritten meanwhile would give frames
    from two files, or from past its end (h5py reads zeros there without a word). `folders`:
    every regular file (links followed) directly in each, as listed when the watch starts."""

    def __init__(self, paths: list[Path], folders: Iterable[Path] = ()) -> None:
        self._states = {p: _state(p) for p in paths}
        self._folders = {folder: _folder_states(folder) for folder in folders}

    def check(self, files: bool = True, folders: bool = True) -> None:
        """ChangedSourceError naming the first source that changed since; None if none did.
        `files`, `folders`: whether to look at the paths, at the folders' files."""
        for path, (size, mtime_ns) in self._states.items() if files else ():
            try:
                now = _state(path)
            except FileNotFoundError:
                now = None
            _compare(path, (size, mtime_ns), now)
        for folder, states in self._folders.items() if folders else ():
            if not states:
                continue
            now_states = _folder_states(folder, names=states)
            for name, was in states.items():
                if now_states.get(name) != was:
                    _compare(folder / name, was, now_states.get(name))

    @contextmanager
    def blamed(self, *errors: type[BaseException]) -> Iterator[None]:
        """Inside: any of `errors` (a worker's death, its bad-input error) is first put down to
        a source that changed, when one did (`check`), and raised as it came otherwise."""
        try:
            yield
        except errors:
            self.check()
            raise


def _compare(path: Path, was: tuple[int, int], now: tuple[int, int] | None) -> None:
    """ChangedSourceError naming `path` when its state `now` (None: gone) is not what `was`."""
    if now is None:
        raise ChangedSourceError(path, "removed while it was imported")
    if now[0] != was[0]:
        why = f"changed while it was imported ({was[0]} bytes, now {now[0]})"
        raise ChangedSourceError(path, why)
    if now[1] != was[1]:
        raise ChangedSourceError(path, "rewritten while it was imported")


def _state(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_size, st.st_mtime_ns


def _folder_states(folder: Path, names: Iterable[str] | None = None) -> dict[str, tuple[int, int]]:
    """(size, mtime) by name of the regular files (links followed) directly in `folder`, or of
    `names` in it (those gone left out); {} without the folder. Each file is stat'ed by name
    relative to the folder's descriptor: a tub holds thousands of images, and a Path and its
    stat each cost more than the rest of a frame's watch."""
    flags = os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(folder, flags)
    except (FileNotFoundError, NotADirectoryError):
        return {}
    states: dict[str, tuple[int, int]] = {}
    try:
        if names is None:
            with os.scandir(fd) as it:
                names = sorted(e.name for e in it if _is_file(e))
        for name in names:
            try:
                st = os.stat(name, dir_fd=fd)
            except OSError:  # gone, or a link in a loop since: as gone (its import refuses it)
                continue
            states[name] = (st.st_size, st.st_mtime_ns)
    finally:
        os.close(fd)
    return states


class HashCancelled(Exception):
    """The import a `BackgroundHash` hashed for ended without its digests."""


HASH_THREAD = "provenance hash"  # a BackgroundHash's thread, by name
# The calling thread's stop event (any object with `is_set`), if it runs a BackgroundHash or
# an importer's worker set one (`hash_file` looks at it).
hashing = threading.local()


def _check_stop(stop) -> None:
    if stop is not None and stop.is_set():
        raise HashCancelled


class BackgroundHash:
    """Digests of large source files computed in a thread while the import runs (blake3
    releases the GIL), so provenance costs no extra wall time. `entries` computes the
    provenance entries another way (a folder of images) instead of one per path. `result()`,
    which an importer asks for before it keeps its output, also checks that none of `paths`
    changed since (`SourceWatch`): the digests and the frames are then of the same file.
    Use as a context manager: an import that fails stops its hash (within a block of
    `hash_file`) instead of leaving it to read the sources on beside the next import."""

    def __init__(
        self,
        paths: list[Path],
        levels: int = 1,
        entries: Callable[[], list[dict[str, object]]] | None = None,
    ) -> None:
        self._paths = paths
        self._levels = levels
        self._entries = entries
        self._watch = SourceWatch(paths)
        self._result: list[dict[str, object]] | None = None
        self._error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=HASH_THREAD)
        self._thread.start()

    def __enter__(self) -> BackgroundHash:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.cancel()

    def cancel(self) -> None:
        """Stop hashing and wait for the thread to end: its digests are no longer wanted."""
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        hashing.stop = self._stop
        try:
            if self._entries is not None:
                self._result = self._entries()
            else:
                self._result = [source_file_entry(p, self._levels) for p in self._paths]
        except BaseException as exc:  # surfaced in result()
            self._error = exc

    def result(self) -> list[dict[str, object]]:
        self._thread.join()
        self._watch.check()  # before the hash's own error: a vanished file is named as such
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result


def source_file_entry(
    path: Path, levels: int = 1, mapped: bool = False, root: Path | None = None
) -> dict[str, object]:
    """Provenance entry for one source file: its name with `levels` path parts (never the
    machine-specific folder above), size and digest (under the key `HASH_ALGORITHM`;
    `mapped`: see `hash_file`). With `root`, the file is opened only inside it: a link out of
    the recording is one UnsafePathError, never hashed into its provenance."""
    name = "/".join(path.parts[-levels:])
    digest = hash_file(path, root, mapped=mapped)
    return {"name": name, "size": path.stat().st_size, HASH_ALGORITHM: digest}


def source_file_entries(paths: list[Path], levels: int, mapped: bool) -> list[dict[str, object]]:
    """`source_file_entry` of each path: one task for an importer's worker process."""
    return [source_file_entry(p, levels, mapped) for p in paths]


def make_provenance(
    job: ImportJob,
    source_files: list[dict[str, object]],
    options: ImportOptions,
    units: dict[str, str],
    rates: dict[str, float],
    steer_ratio: float | None,
    extra: dict[str, object] | None = None,
) -> Provenance:
    """A clip's provenance; the options it records are the image encoding and the format's own
    (its importer's `own_options`), which the up-to-date check compares."""
    own = registry.get(job.format).own_options
    params = {"format": job.format, **options.as_parameters(own), **(extra or {})}
    return Provenance(
        source_format=job.format,
        clip_id=job.clip_id,
        source_files=source_files,
        units=units,
        sample_rates_hz=rates,
        steer_ratio=steer_ratio,
        tool_version=__version__,
        parameters=params,
    )


def is_current(
    output: Path, source_files: list[dict[str, object]], parameters: dict[str, object]
) -> bool:
    """True when `output` is a complete recording made by this tool version from exactly these
    source files with these option `parameters` (`ImportOptions.as_parameters`)."""
    if not output.exists():
        return False
    try:
        with RecordingReader(output, require_camera=False) as rec:
            prov = rec.provenance()
    except AtnDataError:
        return False
    if prov is None or prov.tool_version != __version__:
        return False
    same_params = all(prov.parameters.get(k) == portable(v) for k, v in parameters.items())
    return same_params and prov.source_files == portable(source_files)


def encode_planes(chw_rgb: np.ndarray, options: ImportOptions) -> np.ndarray:
    """Encode one channels-first RGB frame once, as the recording will keep it, as OpenCV's
    buffer (uint8, byte-wide: copied once, where it goes). Merging the planes in BGR order is
    one SIMD pass, where transpose + cvtColor would be two strided ones."""
    return _encoded(cv2.merge((chw_rgb[2], chw_rgb[1], chw_rgb[0])), options)


def encode_bgr(bgr: np.ndarray, options: ImportOptions) -> bytes:
    """Encode one decoded BGR frame (HxWx3, or HxW grey) once, as the recording will keep it."""
    return _encoded(bgr, options).tobytes()


def _encoded(bgr: np.ndarray, options: ImportOptions) -> np.ndarray:
    if options.image_format == "png":
        ok, buf = cv2.imencode(".png", bgr)
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, options.jpeg_quality])
    if not ok:
        raise RuntimeError("OpenCV failed to encode a frame")
    return buf.reshape(-1)


def open_source(path: Path, root: Path | None = None, limit: int | None = None) -> int:
    """Open a source file for reading, the one way importers do: resolved, refused when it
    leaves `root` (a link outside the recording), when it is no regular file (FIFO, device:
    opened non-blocking so a FIFO cannot hang) or when it is larger than `limit`. Returns a
    file descriptor; raises FileNotFoundError for a missing file, UnsafePathError otherwise."""
    real = _resolved(path)
    if root is not None and not real.is_relative_to(root.resolve()):
        raise UnsafePathError(path, "links outside the recording folder")
    fd = os.open(real, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
            raise UnsafePathError(path, kind)
        if limit is not None and st.st_size > limit:
            raise UnsafePathError(path, f"larger than {limit // (1024 * 1024)} MB")
        os.set_blocking(fd, True)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _resolved(path: Path) -> Path:
    """`path` with its links resolved; a link that leads back to itself is no source file."""
    try:
        return path.resolve()
    except RuntimeError as exc:  # Python 3.11's word for a symlink loop (3.13: OSError ELOOP)
        raise UnsafePathError(path, "a symlink loop") from exc


def read_source(path: Path, root: Path | None = None, limit: int = MAX_IMAGE_BYTES) -> bytes:
    """All bytes of a source file opened through `open_source`, never more than `limit`."""
    fd = open_source(path, root, limit)
    try:
        data = read_bounded(fd, limit)
    finally:
        os.close(fd)
    if len(data) > limit:
        raise UnsafePathError(path, f"larger than {limit // (1024 * 1024)} MB")
    return data


def read_bounded(fd: int, limit: int, size: int | None = None) -> bytes:
    """An open regular file's bytes (`size`: its fstat's), read on to `limit + 1` at most
    where it grew since (more than `limit`: past the bound). Sized by fstat, not by the bound:
    a buffered `read(limit + 1)` allocates the whole bound (64 MB an image) on every call."""
    size = os.fstat(fd).st_size if size is None else size
    data = os.read(fd, size + 1)
    while size < len(data) <= limit:  # it grew since the fstat: on to the bound
        more = os.read(fd, limit + 1 - len(data))
        if not more:
            break
        data += more
    return data


def check_source(path: Path, what: str, root: Path | None = None) -> None:
    """A source file that exists and is a regular file inside `root` (or one BadInputError)."""
    try:
        os.close(open_source(path, root))
    except FileNotFoundError as exc:
        raise BadInputError(path, f"{what} not found") from exc
    except PermissionError as exc:
        raise BadInputError(path, f"{what} cannot be read (permission denied)") from exc


_In = TypeVar("_In")
_Out = TypeVar("_Out")


def computed_ahead(
    fn: Callable[[_In], _Out], items: Iterable[_In], depth: int = 4
) -> Iterator[_Out]:
    """`fn(item)` for each item in order, computed in one worker thread up to `depth` items
    ahead of the caller: for work that releases the GIL (OpenCV's resize and encode) beside
    the caller's own (decoding the next frame), on the second core. Memory: `depth` results."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending: deque = deque()
        for item in items:
            pending.append(pool.submit(fn, item))
            if len(pending) >= depth:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def jpeg_decodes(data: bytes | memoryview) -> bool:
    """Whether a frame decodes, judged as curate judges it (1/8 scale, OpenCV)."""
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
    return img is not None


# -- checked reading: bounded lines, JSON records, numpy files, times, watched folders ----------

# The longest line a table or catalog may have: a DonkeyCar record with a lidar scan inline is
# tens of KB, a Udacity row ~200 bytes. Bounds what one line takes whatever the file holds.
MAX_LINE_BYTES = 16 * 1024 * 1024
# The latest log time a recording holds: readers keep times as signed 64-bit nanoseconds.
MAX_TIME_NS = 2**63 - 1


def bounded_lines(f, path: Path, limit: int | None = None) -> Iterator:
    """The lines of an open file (bytes or text), none longer than `limit` (default
    `MAX_LINE_BYTES`, characters of text or bytes): a longer one is one BadFieldError naming
    the file and its line number, found without reading more than `limit` of it."""
    limit = MAX_LINE_BYTES if limit is None else limit
    number = 0
    while line := f.readline(limit + 1):
        number += 1
        if len(line) > limit:
            raise BadFieldError(path, f"line {number} is longer than {limit} characters")
        yield line


def json_record(raw: bytes | str) -> object:
    """One JSON value, or ValueError for anything that is no JSON a record can be: bad syntax,
    bad UTF-8, an integer of more digits than Python converts, nesting deeper than the parser
    recurses."""
    try:
        return json.loads(raw)
    except RecursionError as exc:
        raise ValueError("nested deeper than a record can be") from exc


def npy_header(f, path: Path) -> tuple[tuple[int, ...], np.dtype]:
    """Shape and dtype of an open `.npy` file (at its start), checked against the file's real
    size before anything is allocated: a header may declare any shape. Leaves `f` at 0."""
    size = os.fstat(f.fileno()).st_size
    try:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version in ((2, 0), (3, 0)):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"npy version {version} unknown")
    except (ValueError, OSError, EOFError, SyntaxError, TypeError) as exc:
        raise BadFieldError(path, f"not a numpy array file ({exc})") from exc
    if dtype.hasobject:
        raise BadFieldError(path, f"holds Python objects ({dtype}), not numbers")
    declared = math.prod(shape) * dtype.itemsize
    held = size - f.tell()
    if declared != held:
        raise TruncatedFileError(
            path, f"declares {declared} bytes of data (shape {shape}, {dtype}), holds {held}"
        )
    f.seek(0)
    return shape, dtype


def load_npy(path: Path, root: Path, limit: int = MAX_TABLE_BYTES) -> np.ndarray:
    """A numpy array file opened through `open_source`, its declared size checked first
    (`npy_header`), no pickles; whatever numpy raises reading it is one BadFieldError."""
    fd = open_source(path, root, limit)
    with os.fdopen(fd, "rb") as f:
        npy_header(f, path)
        try:
            return np.load(f, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise BadFieldError(path, f"not a numpy array file ({exc})") from exc


def check_time_ns(t_ns: int, where: Path, what: str) -> int:
    """`t_ns`, or BadFieldError naming `where` and `what` (the record) when no recording can
    hold it as a log time (negative, or past `MAX_TIME_NS`: year 2262)."""
    if not 0 <= t_ns <= MAX_TIME_NS:
        shown = str(t_ns) if abs(t_ns) < 10**30 else f"about 2^{t_ns.bit_length()}"
        raise BadFieldError(
            where, f"{what}: time {shown} ns is not one a recording holds (0 to 2^63-1)"
        )
    return t_ns


def _is_file(entry: os.DirEntry) -> bool:
    try:
        return entry.is_file()
    except OSError:  # a link in a loop: no file to watch, and its import refuses it
        return False
