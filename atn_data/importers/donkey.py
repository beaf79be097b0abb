"""DonkeyCar tubs (datastore v2, DonkeyCar 4.x and 5.x) to MCAP.

A tub is a folder (donkeycar/parts/tub_v2.py, datastore_v2.py) holding:

- `manifest.json`: five JSON lines: the record keys (`inputs`), their `types`, user metadata,
  manifest metadata (created_at, sessions) and the catalog metadata (`paths`, the catalogs in
  order; `current_index`, the next record index; `max_len`, records per catalog;
  `deleted_indexes`, records marked deleted by the tub UI or the car's "wipe" button).
- `catalog_N.catalog`: one JSON record a line (`cam/image_array` naming a JPEG in `images/`,
  `user/angle` in -1..1 with -1 full left, `user/throttle` in -1..1, `user/mode`,
  `_timestamp_ms` wall clock, `_index`, `_session_id`), `catalog_N.catalog_manifest` beside it.

Records are read one line at a time; a deleted record is never imported (DonkeyCar's own
iterator counts records by position across catalogs, and so does this). The angle has no unit:
`donkey_max_angle_deg` maps +-1 to road-wheel degrees. A zero-byte or corrupt image (a known
crash of the DonkeyCar trainer) skips its record. Records not driven by the user (`user/mode`
`local_angle` or `local`: the autopilot steered) keep their frame but carry no human steering.
"""

from __future__ import annotations

import math
import os
import re
import stat
from collections import Counter
from collections.abc import Iterator
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from functools import partial
from itertools import islice
from pathlib import Path

import blake3
import numpy as np

from atn_data.errors import (
    BadFieldError,
    BadInputError,
    EmptyRecordingError,
    MissingSignalError,
    UnsafePathError,
)
from atn_data.frame_rows import FrameRows
from atn_data.importers.common import (
    MAX_IMAGE_BYTES,
    MAX_TABLE_BYTES,
    MAX_TIME_NS,
    BackgroundHash,
    ImportJob,
    ImportOptions,
    ImportResult,
    SourceWatch,
    bounded_lines,
    check_source,
    check_time_ns,
    jpeg_decodes,
    json_record,
    make_provenance,
    open_source,
    read_bounded,
    read_source,
    source_file_entry,
)
from atn_data.importers.image_worker import ImageWorker, Item, answered
from atn_data.importers.udacity import folder_entry
from atn_data.layout import CAMERA_FRONT, RecordingWriter
from atn_data.progress import Advance

NAME = "donkey"
MANIFEST = "manifest.json"
IMAGES = "images"
MANIFEST_LINES = 5
# Speed keys some car templates record (odometry, DonkeyGym's simulator), in m/s.
SPEED_KEYS = ("enc/speed", "pos/speed")
HUMAN_MODES = ("user",)
_CATALOG = re.compile(r"^catalog_\d+\.catalog$")
_IMAGE = re.compile(r"^[\w.-]+\.(jpg|jpeg|png)$", re.IGNORECASE)
# Records whose images the worker reads at once, and batches read ahead of the writing: a few
# MB of a tub's frames (160x120 JPEGs of ~5 KB) in flight.
IMAGE_BATCH = 64
BATCHES_AHEAD = 2


def is_tub(folder: Path) -> bool:
    """A folder holding a tub's manifest.json beside at least one catalog."""
    return (folder / MANIFEST).is_file() and any(folder.glob("catalog_*.catalog"))


@dataclass
class TubManifest:
    """What manifest.json says; `catalogs` are paths inside the tub, in order."""

    inputs: list[str]
    catalogs: list[Path]
    current_index: int
    deleted: frozenset[int]


def read_manifest(tub: Path) -> TubManifest:
    """The tub's manifest.json, checked line by line (one BadFieldError naming what is wrong)."""
    path = tub / MANIFEST
    check_source(path, "tub manifest", root=tub)
    lines: list[str] = []
    with os.fdopen(open_source(path, tub, MAX_TABLE_BYTES), "rb") as f:
        for raw in bounded_lines(f, path):
            lines += [ln for ln in raw.decode("utf-8", "replace").splitlines() if ln]
            if len(lines) >= MANIFEST_LINES:
                break
    if len(lines) < MANIFEST_LINES:
        raise BadFieldError(path, f"{len(lines)} lines, a tub manifest has {MANIFEST_LINES}")
    try:
        inputs = json_record(lines[0])
        meta = json_record(lines[4])
    except ValueError as exc:
        raise BadFieldError(path, f"not JSON lines ({getattr(exc, 'msg', exc)})") from exc
    if not isinstance(meta, dict) or not isinstance(meta.get("paths"), list):
        raise MissingSignalError(path, "line 5 holds no catalog `paths`")
    catalogs = []
    for name in meta["paths"]:
        if not isinstance(name, str) or not _CATALOG.match(name):
            raise BadFieldError(path, f"catalog path {name!r} is not a catalog_N.catalog name")
        catalogs.append(tub / name)
    deleted = meta.get("deleted_indexes", [])
    if not isinstance(deleted, list) or not all(isinstance(i, int) for i in deleted):
        raise BadFieldError(path, "`deleted_indexes` must be a list of record indexes")
    current = meta.get("current_index", 0)
    return TubManifest(
        inputs=[str(k) for k in inputs if isinstance(k, str)] if isinstance(inputs, list) else [],
        catalogs=catalogs,
        current_index=current if isinstance(current, int) and 0 <= current < 2**63 else 0,
        deleted=frozenset(deleted),
    )


def source_files(job: ImportJob) -> list[dict[str, object]]:
    """Provenance entries of everything the tub is made of."""
    images = folder_entry(job.sources["tub"] / IMAGES)
    return table_entries(job) + ([images] if images else [])


def table_entries(job: ImportJob) -> list[dict[str, object]]:
    """Provenance entries of the tub's manifest, catalogs and catalog manifests."""
    tub = job.sources["tub"]
    manifest = read_manifest(tub)
    entries = [source_file_entry(tub / MANIFEST, root=tub)]
    for cat in manifest.catalogs:
        for p in (cat, cat.with_suffix(".catalog_manifest")):
            if p.is_file():
                entries.append(source_file_entry(p, root=tub))
    return entries


@dataclass
class _Record:
    """One catalog record and where it is (for messages naming it)."""

    catalog: Path
    line: int
    index: int
    fields: dict

    @property
    def where(self) -> str:
        return f"line {self.line} (record {self.index})"


def _records(tub: Path, manifest: TubManifest, result: ImportResult) -> Iterator[_Record]:
    """Records not marked deleted, one bounded line at a time, positions counted as DonkeyCar
    does. A line JSON cannot read (bad syntax or UTF-8, too many digits, too deep) is skipped."""
    position = 0
    for cat in manifest.catalogs:
        try:
            fd = open_source(cat, tub, MAX_TABLE_BYTES)
        except FileNotFoundError:
            result.skipped["catalogs named in the manifest but missing"] += 1
            continue
        with os.fdopen(fd, "rb") as f:
            for line, raw in enumerate(bounded_lines(f, cat), start=1):
                if not raw.strip():
                    continue
                index, position = position, position + 1
                if index in manifest.deleted:
                    result.skipped["records marked deleted"] += 1
                    continue
                try:
                    record = json_record(raw)
                except ValueError:
                    result.skipped["catalog lines that are not JSON"] += 1
                    continue
                if not isinstance(record, dict):
                    result.skipped["catalog lines that are not JSON"] += 1
                    continue
                yield _Record(cat, line, index, record)


def _timed(
    records: Iterator[_Record], result: ImportResult, progress: Advance | None
) -> Iterator[tuple[_Record, int]]:
    """Each record with its time as ns; those without one are counted and left out."""
    for record in records:
        if progress:
            progress(1)
        t = _time_ns(record)
        if t is None:
            result.skipped["records without a timestamp"] += 1
            continue
        yield record, t


def _number(rec: _Record, key: str | None, scale: float = 1.0) -> float | None:
    """A record's number times `scale`; None when absent, not a number, NaN or infinite (as
    DonkeyCar writes a missing reading). A number no float holds is one BadFieldError."""
    value = rec.fields.get(key) if key else None
    if type(value) is float and value - value == 0.0:  # finite: most readings, quickly
        number = value * scale
        if number - number == 0.0:
            return number
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number = float(value) * scale
    except OverflowError:
        number = math.inf if isinstance(value, float) else None
    if number is None or (math.isfinite(value) and not math.isfinite(number)):
        raise BadFieldError(rec.catalog, f"{rec.where}: `{key}` is beyond what a float holds")
    return number if math.isfinite(number) else None


def _time_ns(rec: _Record) -> int | None:
    """A record's `_timestamp_ms` as ns; None without one (absent, NaN, negative); one
    BadFieldError naming the record when no recording holds it (infinite, past 2262)."""
    t_ms = rec.fields.get("_timestamp_ms")
    if isinstance(t_ms, bool) or not isinstance(t_ms, int | float) or t_ms != t_ms or t_ms < 0:
        return None
    if isinstance(t_ms, float) and math.isinf(t_ms):
        raise BadFieldError(rec.catalog, f"{rec.where}: `_timestamp_ms` is infinite")
    t_ns = int(t_ms) * 1_000_000
    if 0 <= t_ns <= MAX_TIME_NS:  # the record named only where it is not (one f-string less)
        return t_ns
    return check_time_ns(t_ns, rec.catalog, f"{rec.where} `_timestamp_ms`")


class _Images:
    """The tub's `images/` folder, resolved once and held open: an image that is a regular file
    is opened by name in it without following a link; a link, or anything else, is opened the
    checked way (`read_source`). Each read gives the image's digest too, so the folder's
    provenance entry reads none of them again."""

    def __init__(self, tub: Path) -> None:
        self.tub, self.folder = tub, tub / IMAGES
        self._fd: int | None = None
        try:
            real = self.folder.resolve(strict=True)
            if real.is_relative_to(tub.resolve()):
                flags = os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0)
                self._fd = os.open(real, flags)
        except (OSError, RuntimeError):  # no folder, not one, a loop: each read says
            self._fd = None

    def read(self, name: str) -> tuple[bytes, str]:
        """The image's bytes and their digest."""
        data = self._plain(name)
        if data is None:
            data = read_source(self.folder / name, root=self.tub)
        return data, blake3.blake3(data).hexdigest()

    def _plain(self, name: str) -> bytes | None:
        """The bytes of `name` when it is a regular file in the folder; None otherwise."""
        if self._fd is None:
            return None
        flags = os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(name, flags, dir_fd=self._fd)
        except FileNotFoundError:
            raise
        except OSError:  # a link (ELOOP), or unreadable: the checked way says what it is
            return None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_IMAGE_BYTES:
                return None
            # a regular file (O_NONBLOCK does not apply to it); one cut short the watch finds
            data = read_bounded(fd, MAX_IMAGE_BYTES, st.st_size)
        finally:
            os.close(fd)
        return data if len(data) <= MAX_IMAGE_BYTES else None

    def __enter__(self) -> _Images:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _image(images: _Images, name: object) -> Item:
    """A record's image bytes, format and digest, or why its record is skipped."""
    if not isinstance(name, str) or not _IMAGE.match(name):
        return "records without an image name"
    try:
        data, digest = images.read(name)
    except FileNotFoundError:
        return "records whose image is missing"
    except UnsafePathError as exc:
        return f"images refused ({exc.problem})"
    fmt = "png" if data.startswith(b"\x89PNG") else "jpeg"
    if not data or not (data.startswith(b"\xff\xd8") or fmt == "png") or not jpeg_decodes(data):
        return "zero-byte or corrupt images"
    return data, fmt, digest


def _read_images(tub: Path, names: list[object]) -> list[Item]:
    """In the image worker: each named image's bytes, format and digest, or why its record is
    skipped (reading, hashing and checking the images are half a tub's import)."""
    with _Images(tub) as images:
        return [_image(images, name) for name in names]


def _with_images(
    records: Iterator[tuple[_Record, int]], worker: ImageWorker
) -> Iterator[tuple[_Record, int, Item]]:
    """Each (record, time) with its image as the worker read it, in order, IMAGE_BATCH
    records a batch."""

    def batches() -> Iterator[tuple[list, list[object]]]:
        while batch := list(islice(records, IMAGE_BATCH)):
            yield batch, [record.fields.get("cam/image_array") for record, _ in batch]

    for batch, items in answered(worker, batches()):
        yield from ((record, t, item) for (record, t), item in zip(batch, items, strict=True))


def import_donkey(
    job: ImportJob,
    out_path: Path,
    options: ImportOptions,
    progress: Advance | None = None,
) -> ImportResult:
    """Import one tub into `out_path` (atomically). Images pass through untouched; a worker
    process reads and checks them a few batches ahead (`_read_images`, `ImageWorker`)."""
    tub = job.sources["tub"]
    result = ImportResult(job=job, output=out_path)
    watch = SourceWatch(watched_files(tub), folders=[tub / IMAGES])  # before anything is read
    # the worker forked before this process starts threads (the tables' hash); its copy of the
    # watch looks at the images last, while this process finishes the file
    read = partial(_read_images, tub)
    closing = partial(watch.check, files=False)
    with ImageWorker(read, slots=BATCHES_AHEAD + 1, closing=closing) as worker:
        with watch.blamed(BadInputError, OSError, BrokenProcessPool):
            return _import(job, tub, out_path, options, progress, result, watch, worker)


def watched_files(tub: Path) -> list[Path]:
    """What a tub's import watches for changes besides every image (the watch's folder): the
    manifest, the catalogs and their manifests, each one the provenance's digest covers."""
    with os.scandir(tub) as it:
        names = sorted(e.name for e in it if e.name == MANIFEST or e.name.startswith("catalog_"))
    return [tub / name for name in names if (tub / name).is_file()]


def _import(job, tub, out_path, options, progress, result, watch, worker) -> ImportResult:
    manifest = read_manifest(tub)
    scale = options.donkey_max_angle_deg
    times: list[int] = []
    digests: dict[str, str] = {}
    modes: Counter = Counter()
    speed_key = next((k for k in SPEED_KEYS if k in manifest.inputs), None)
    timed = _timed(_records(tub, manifest, result), result, progress)
    hashes = BackgroundHash([], entries=lambda: table_entries(job))
    with hashes, RecordingWriter(out_path) as writer:
        rows = FrameRows(writer, CAMERA_FRONT, "road_wheel")
        for record, t, image in _with_images(timed, worker):
            if isinstance(image, str):
                result.skipped[image] += 1
                continue
            fields = record.fields
            data, fmt, digests[fields["cam/image_array"]] = image
            mode = fields.get("user/mode")
            # -1 is full left; the layout's steering is positive right: same sign.
            steer = _number(record, "user/angle", scale)
            speed = _number(record, speed_key)
            throttle = _number(record, "user/throttle")
            times.append(t)
            modes[str(mode)] += 1
            if mode is not None and mode not in HUMAN_MODES:
                result.skipped["records steered by the autopilot (no human steering)"] += 1
                steer = None
            elif steer is None:
                result.skipped["records without a user/angle"] += 1
            rows.add(t, data, fmt, steer, speed_mps=speed, throttle=throttle)
        worker.close_soon()
        rows.flush()
        if not times:
            raise EmptyRecordingError(tub, f"no usable records ({_describe(result)})")
        dt = np.diff(np.asarray(times, dtype=np.int64))
        rate = round(1e9 / float(np.median(dt)), 3) if len(dt) and np.median(dt) > 0 else 0.0
        sources = hashes.result()
        entry = folder_entry(tub / IMAGES, digests)
        sources += [entry] if entry else []
        # the frames and the digests are of the files as they were at the start: the tables
        # looked at here, the images by the worker before the file is kept
        watch.check(folders=False)
        writer.before_commit = worker.closed
        prov = make_provenance(
            job,
            sources,
            options,
            units={
                "steering": f"road-wheel degrees (user/angle x {scale:g})",
                "steering_source": "user/angle in -1..1, -1 full left (same sign as the layout)",
                "speed": f"m/s ({speed_key})" if speed_key else "not recorded",
                "time": "_timestamp_ms (the car's wall clock), as integer ns",
                "throttle": "user/throttle in -1..1 (negative: reverse or brake)",
            },
            rates={"camera": rate},
            steer_ratio=None,
            extra={
                "tub_inputs": manifest.inputs,
                "deleted_records": len(manifest.deleted),
                "modes": dict(sorted(modes.items())),
            },
        )
        writer.add_provenance(prov)
        result.messages = sum(writer.counts.values())
    result.frames = len(times)
    result.skipped = +result.skipped
    return result


def record_count(job: ImportJob) -> int:
    """Progress-bar units: records in the catalogs (0 when the tub cannot be read)."""
    try:
        manifest = read_manifest(job.sources["tub"])
    except (OSError, BadFieldError, MissingSignalError):
        return 0
    return max(manifest.current_index, 0)


def _describe(result: ImportResult) -> str:
    return ", ".join(f"{n} {why}" for why, n in sorted(result.skipped.items())) or "no records"


# -- the format, as the registry asks it ---------------------------------------------------------


class DonkeyImporter:
    """A tub folder, or its `manifest.json` named on the command line."""

    name = NAME
    description = "DonkeyCar tub v2 (manifest.json, catalogs, images/)"
    own_options: tuple[str, ...] = ("donkey_max_angle_deg",)

    def detect(self, path: Path, in_tree: bool = False) -> bool:
        if path.is_dir():
            return is_tub(path)
        return not in_tree and path.name == MANIFEST

    def jobs(self, path: Path) -> list[ImportJob]:
        tub = path.parent if path.is_file() else path
        if not (tub / MANIFEST).is_file():
            raise BadInputError(tub, f"no {MANIFEST}: not a DonkeyCar tub")
        return [ImportJob(NAME, tub.resolve().name, {"tub": tub})]

    def source_files(self, job: ImportJob) -> list[dict[str, object]]:
        return source_files(job)

    def size(self, job: ImportJob) -> int:
        return record_count(job)

    def run(self, job, out_path, options, progress) -> ImportResult:
        return import_donkey(job, out_path, options, progress)

    def clip_path(self, job: ImportJob) -> Path:
        return job.sources["tub"]

    def skip_reason(self, path: Path) -> str | None:
        return None


IMPORTER = DonkeyImporter()
