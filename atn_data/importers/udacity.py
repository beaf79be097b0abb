"""Udacity self-driving-car simulator recordings (training mode) to MCAP.

Both forms the real world holds (FORMATS.md): the simulator's own `driving_log.csv` (no header,
no spaces, absolute paths, Windows backslashes) and Udacity's sample data (header, relative
paths, a space after each comma); decimal commas from some locales; images resolved by file
name inside the recording's `IMG/` because recordings get moved. The built-in simulator's
ground-truth sidecar (docs/interfaces.md) adds labels and kinematics when present.
"""

from __future__ import annotations

import calendar
import csv
import itertools
import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import TextIO

import blake3
import numpy as np

from atn_data.errors import (
    BadFieldError,
    BadInputError,
    EmptyRecordingError,
    MissingSignalError,
    UnsafePathError,
)
from atn_data.importers.common import (
    MAX_TABLE_BYTES,
    MAX_TIME_NS,
    ImportJob,
    ImportOptions,
    ImportResult,
    SourceWatch,
    bounded_lines,
    check_source,
    hash_file,
    make_provenance,
    open_source,
    read_source,
    source_file_entry,
)
from atn_data.importers.decode_check import DecodeCheck
from atn_data.layout import (
    CAMERA_FRONT,
    CAMERA_LEFT,
    CAMERA_RIGHT,
    HASH_ALGORITHM,
    LABELS,
    RecordingWriter,
)
from atn_data.progress import Advance
from schemas.constants import MPH_TO_MPS, UDACITY_MAX_STEER_DEG

NAME = "udacity"
LOG_NAME = "driving_log.csv"
SIDECAR_NAME = "ground_truth.csv"
IMAGE_NAME = re.compile(
    r"^(center|left|right)_(\d{4})_(\d{2})_(\d{2})_(\d{2})_(\d{2})_(\d{2})_(\d{3})\.(jpg|png)$",
    re.IGNORECASE,
)
CAMERAS = ((0, CAMERA_FRONT), (1, CAMERA_LEFT), (2, CAMERA_RIGHT))
# Plausible ranges of steering, throttle, brake, speed (mph): used only to choose between the
# readings of a decimal-comma row, where "0,5" may be one number or two.
_RANGES = ((-1.0, 1.0), (-1.0, 1.0), (0.0, 1.0), (0.0, 200.0))
_INT = re.compile(r"^-?\d+$")
_FRAC = re.compile(r"^\d+([eE][-+]?\d+)?$")


@dataclass
class Row:
    """One sound row of driving_log.csv."""

    time_ns: int
    images: tuple[Path | None, Path | None, Path | None]
    steering: float
    throttle: float
    brake: float
    speed_mph: float


@dataclass
class Truth:
    """Sidecar ground truth for one centre image."""

    heading_deg: float | None
    curb_distance_m: float | None
    accel_mps2: float | None
    yaw_rate_dps: float | None
    label: Path | None
    position: tuple[str, float, float] | None = None  # (frame, x_m, y_m) of the world


def image_time_ns(name: str) -> int | None:
    """Log time from `center_yyyy_MM_dd_HH_mm_ss_fff.jpg` (local time, stored as if UTC)."""
    m = IMAGE_NAME.match(name)
    if not m:
        return None
    y, mo, d, h, mi, s, ms = (int(v) for v in m.groups()[1:8])
    try:
        seconds = calendar.timegm((y, mo, d, h, mi, s, 0, 0, 0))
    except (ValueError, OverflowError):
        return None
    if not (1 <= mo <= 12 and 1 <= d <= 31 and h < 24 and mi < 60 and s < 61):
        return None
    t = seconds * 1_000_000_000 + ms * 1_000_000
    return t if 0 <= t <= MAX_TIME_NS else None  # what a recording holds: 1970 to 2262


def parse_numbers(tokens: list[str]) -> tuple[float, float, float, float] | None:
    """steering, throttle, brake, speed from the numeric tokens of a row.

    Four tokens are plain numbers (a quoted "0,5" is a decimal comma). More than four come from
    a decimal-comma locale splitting numbers at the comma: try every way of joining neighbours
    and keep the reading that is in range; an ambiguous row is malformed.
    """
    tokens = [t.strip() for t in tokens]
    if len(tokens) == 4:
        try:
            values = tuple(float(t.replace(",", ".")) for t in tokens)
        except ValueError:
            return None
        return values if all(np.isfinite(v) or np.isnan(v) for v in values) else None
    if not 4 < len(tokens) <= 8:
        return None
    readings = set()
    for widths in itertools.product((1, 2), repeat=4):
        if sum(widths) != len(tokens):
            continue
        values, i = [], 0
        for w in widths:
            part = tokens[i : i + w]
            i += w
            if w == 2 and not (_INT.match(part[0]) and _FRAC.match(part[1])):
                break
            values.append(float(".".join(part)))
        else:
            if all(lo <= v <= hi for v, (lo, hi) in zip(values, _RANGES, strict=True)):
                readings.add(tuple(values))
    if not readings:
        return None
    # Still ambiguous ("0,0,0,30,19": brake 0.30 or speed 30.19?): keyboard driving gives whole
    # throttle and brake far more often than a whole speed, so prefer fewer fractional pedals.
    ranked = sorted(readings, key=_pedal_fractions)
    best = [v for v in ranked if _pedal_fractions(v) == _pedal_fractions(ranked[0])]
    return best[0] if len(best) == 1 else None


def _pedal_fractions(values: tuple[float, ...]) -> int:
    return int(values[1] % 1 != 0) + int(values[2] % 1 != 0)


def resolve_image(raw: str, rec_dir: Path, folder: str = "IMG") -> tuple[Path | None, str | None]:
    """The file a logged path names, looked up by name in the recording's `folder`.

    Returns (path, None) or (None, reason). A relative path that climbs out of the recording is
    refused without being read.
    """
    raw = raw.strip()
    if not raw:
        return None, "empty image path"
    norm = raw.replace("\\", "/")
    absolute = norm.startswith("/") or re.match(r"^[A-Za-z]:/", norm) is not None
    if not absolute:
        depth = 0
        for part in PurePosixPath(norm).parts:
            depth += -1 if part == ".." else (0 if part == "." else 1)
            if depth < 0:
                return None, "image paths escaping the recording folder"
    name = norm.rsplit("/", 1)[-1]
    if not IMAGE_NAME.match(name):
        return None, "image paths not named like the simulator's"
    return rec_dir / folder / name, None


@contextmanager
def _table(path: Path, errors: str = "strict") -> Iterator[TextIO]:
    """A CSV of the recording opened safely (regular file, bounded; read through
    `bounded_lines`), its csv.Error and bad UTF-8 turned into one BadFieldError naming the file
    and the line."""
    fd = open_source(path, path.parent, MAX_TABLE_BYTES)
    with open(fd, newline="", encoding="utf-8-sig", errors=errors) as f:
        try:
            yield f
        except csv.Error as exc:
            raise BadFieldError(path, f"not a well-formed CSV near line {_line(f)}: {exc}") from exc
        except UnicodeDecodeError as exc:
            raise BadFieldError(
                path, f"not UTF-8 text (byte 0x{exc.object[exc.start]:02x} near line {_line(f)})"
            ) from exc


def _line(f: TextIO) -> str:
    """The line a csv reader had reached, when known."""
    return str(getattr(f, "line_num", "?"))


def _rows(csv_path: Path, result: ImportResult) -> list[Row]:
    """Sound rows of the log in time order; counts what it skips in `result.skipped`."""
    rec_dir = csv_path.parent
    rows: list[Row] = []
    with _table(csv_path, errors="replace") as f:
        reader = csv.reader(bounded_lines(f, csv_path), skipinitialspace=True)
        for n, fields in enumerate(reader):
            f.line_num = reader.line_num  # type: ignore[attr-defined] - for error messages
            if not fields or all(not x.strip() for x in fields):
                continue
            if n == 0 and fields[0].strip().lower() == "center":
                continue  # Udacity sample-data header
            row = _parse_row(fields, rec_dir, result)
            if row is not None:
                rows.append(row)
    rows.sort(key=lambda r: r.time_ns)
    return rows


def _parse_row(fields: list[str], rec_dir: Path, result: ImportResult) -> Row | None:
    if len(fields) < 7:
        result.skipped["malformed rows"] += 1
        return None
    numbers = parse_numbers(fields[3:])
    if numbers is None:
        result.skipped["malformed rows"] += 1
        return None
    images: list[Path | None] = []
    for i in range(3):
        path, why = resolve_image(fields[i], rec_dir)
        if why is not None and (i == 0 or why != "empty image path"):
            result.skipped[why] += 1
        images.append(path)
    if images[0] is None:
        return None
    t = image_time_ns(images[0].name)
    if t is None:
        result.skipped["image names with an impossible time"] += 1
        return None
    return Row(t, (images[0], images[1], images[2]), *numbers)


def _float_or_none(text: str | None) -> float | None:
    if not isinstance(text, str):
        return None
    text = text.strip()
    if not text:
        return None
    try:
        return float(text.replace(",", "."))
    except ValueError:
        return None


def _position(rec: dict[str, str]) -> tuple[str, float, float] | None:
    """The world position of a sidecar row (newer sidecars have one), None where absent."""
    x, y = _float_or_none(rec.get("x_m", "")), _float_or_none(rec.get("y_m", ""))
    world = (rec.get("world") or "").strip()
    return None if x is None or y is None or not world else (world, x, y)


def _sidecar(rec_dir: Path, result: ImportResult) -> dict[str, Truth]:
    """Ground truth by centre image name, from the built-in simulator's sidecar if present;
    rows of the wrong length are skipped and counted."""
    path = rec_dir / SIDECAR_NAME
    if not path.exists() and not path.is_symlink():
        return {}
    out: dict[str, Truth] = {}
    with _table(path) as f:
        reader = csv.DictReader(bounded_lines(f, path))
        if reader.fieldnames is None or "image" not in reader.fieldnames:
            raise MissingSignalError(path, "sidecar without an `image` column")
        for rec in reader:
            f.line_num = reader.line_num  # type: ignore[attr-defined] - for error messages
            if None in rec or None in rec.values() or not rec["image"].strip():
                result.skipped["sidecar rows of the wrong length"] += 1
                continue
            label = None
            if rec.get("label"):
                label, _ = resolve_image(rec["label"], rec_dir, folder="LABELS")
            out[rec["image"].strip()] = Truth(
                heading_deg=_float_or_none(rec.get("heading_deg", "")),
                curb_distance_m=_float_or_none(rec.get("curb_distance_m", "")),
                accel_mps2=_float_or_none(rec.get("accel_mps2", "")),
                yaw_rate_dps=_float_or_none(rec.get("yaw_rate_dps", "")),
                label=label,
                position=_position(rec),
            )
    return out


def folder_entry(folder: Path, known: dict[str, str] | None = None) -> dict[str, object] | None:
    """Provenance of an image folder: file count and one digest (`HASH_ALGORITHM`) over each
    file's name and digest, in name order. `known`: digests by name of files an import has
    just read whole (and watched since), so they are not read a second time."""
    if not folder.is_dir():
        return None
    known = known or {}
    parts: list[bytes] = []
    # names sorted as strings: the order of sorted paths of one folder, without a Path each
    for name in sorted(os.listdir(folder)):
        try:
            digest = known.get(name) or hash_file(folder / name, root=folder.parent)
        except (UnsafePathError, OSError):
            continue  # not a file the import would read: links outside, FIFOs, folders
        parts += (os.fsencode(name), b"\0", bytes.fromhex(digest))
    digest = blake3.blake3(b"".join(parts)).hexdigest()
    return {"name": f"{folder.name}/", "files": len(parts) // 3, HASH_ALGORITHM: digest}


def source_files(job: ImportJob) -> list[dict[str, object]]:
    """Provenance entries of everything a Udacity recording is made of."""
    rec_dir = job.sources["csv"].parent
    entries = [source_file_entry(job.sources["csv"], root=rec_dir)]
    if (rec_dir / SIDECAR_NAME).exists():
        entries.append(source_file_entry(rec_dir / SIDECAR_NAME, root=rec_dir))
    for folder in ("IMG", "LABELS"):
        entry = folder_entry(rec_dir / folder)
        if entry:
            entries.append(entry)
    return entries


def _read_image(path: Path | None, result: ImportResult, kind: str) -> bytes | None:
    if path is None:
        return None
    try:
        data = read_source(path, root=path.parent.parent)
    except FileNotFoundError:
        result.skipped[f"missing {kind} images"] += 1
        return None
    except UnsafePathError as exc:
        result.skipped[f"{kind} images refused ({exc.problem})"] += 1
        return None
    except OSError as exc:
        result.skipped[f"{kind} images that cannot be read ({exc.strerror})"] += 1
        return None
    magic = b"\xff\xd8" if kind != "label" else b"\x89PNG"
    if not data.startswith(magic):
        result.skipped[f"{kind} images that are not {'PNG' if kind == 'label' else 'JPEG'}"] += 1
        return None
    return data


def import_udacity(
    job: ImportJob,
    out_path: Path,
    options: ImportOptions,
    progress: Advance | None = None,
    sources: list[dict[str, object]] | None = None,
) -> ImportResult:
    """Import one recording folder into `out_path` (atomically). JPEGs pass through untouched.
    Every file of it is watched (`watched_files`): one cut short or rewritten meanwhile is one
    ChangedSourceError, and no output."""
    csv_path = job.sources["csv"]
    check_source(csv_path, "driving log", root=csv_path.parent)
    rec_dir = csv_path.parent
    folders = [rec_dir / "IMG", rec_dir / "LABELS"]
    watch = SourceWatch(watched_files(rec_dir, csv_path), folders)  # before anything is read
    with watch.blamed(BadInputError, OSError):
        return _import(job, csv_path, out_path, options, progress, sources, watch)


def watched_files(rec_dir: Path, csv_path: Path) -> list[Path]:
    """What a recording's import watches for changes besides every file of `IMG/` and
    `LABELS/` (the watch's folders; each one the provenance's folder digests cover): its
    driving log and the sidecar."""
    return [p for p in (csv_path, rec_dir / SIDECAR_NAME) if p.is_file()]


def _import(job, csv_path, out_path, options, progress, sources, watch) -> ImportResult:
    result = ImportResult(job=job, output=out_path)
    if csv_path.stat().st_size == 0:
        raise EmptyRecordingError(csv_path, "empty CSV")
    rows = _rows(csv_path, result)
    if not rows:
        raise EmptyRecordingError(csv_path, f"no usable rows ({_describe(result)})")
    truth = _sidecar(csv_path.parent, result)
    times: list[int] = []
    with DecodeCheck() as check, RecordingWriter(out_path, direct=True) as writer:
        for row in _progress(rows, progress):
            if _write_row(writer, row, truth, result, check):
                times.append(row.time_ns)
        result.undecodable += check.undecodable()
        if not times:
            raise EmptyRecordingError(
                csv_path, f"no row has its centre image ({_describe(result)})"
            )
        dt = np.diff(np.asarray(times, dtype=np.int64))
        rate = round(1e9 / float(np.median(dt)), 3) if len(dt) and np.median(dt) > 0 else 0.0
        if sources is None:
            sources = source_files(job)
        watch.check()  # the frames and the digests are of the files as they were at the start
        prov = make_provenance(
            job,
            sources,
            options,
            units={
                "steering": "road-wheel degrees (normalised x 25)",
                "speed": "m/s (from mph)",
                "time": "image file name, local time of recording, stored as if UTC, ns",
                "throttle": "[0, 1] as logged",
                "brake": "[0, 1] as logged",
            },
            rates={"camera": rate},
            steer_ratio=None,
            extra={"sidecar": bool(truth)},
        )
        writer.add_provenance(prov)
        result.messages = sum(writer.counts.values())
    result.frames = len(times)
    result.skipped = +result.skipped
    return result


def _progress(rows: list[Row], progress: Advance | None) -> Iterator[Row]:
    for row in rows:
        yield row
        if progress:
            progress(1)


def _describe(result: ImportResult) -> str:
    return ", ".join(f"{n} {why}" for why, n in sorted(result.skipped.items())) or "nothing to read"


def _write_row(
    writer: RecordingWriter,
    row: Row,
    truth: dict[str, Truth],
    result: ImportResult,
    check: DecodeCheck,
) -> bool:
    """Write one row's messages; False when its centre image is missing (row skipped)."""
    front = _read_image(row.images[0], result, "center")
    if front is None:
        return False
    check.submit(front)
    t = row.time_ns
    writer.image(CAMERA_FRONT, t, front, "jpeg")
    for i, topic in CAMERAS[1:]:
        data = _read_image(row.images[i], result, topic.rsplit("/", 1)[-1])
        if data is not None:
            writer.image(topic, t, data, "jpeg")
    gt = truth.get(row.images[0].name)
    if gt is not None:
        label = _read_image(gt.label, result, "label")
        if label is not None:
            writer.image(LABELS, t, label, "png")
    if np.isfinite(row.steering):
        writer.steering(t, row.steering * UDACITY_MAX_STEER_DEG, "road_wheel")
    else:
        result.skipped["rows with NaN steering"] += 1
    writer.kinematics(
        t,
        speed_mps=row.speed_mph * MPH_TO_MPS,
        accel_mps2=gt.accel_mps2 if gt else None,
        heading_deg=gt.heading_deg if gt else None,
        curb_distance_m=gt.curb_distance_m if gt else None,
        yaw_rate_dps=gt.yaw_rate_dps if gt else None,
    )
    writer.controls(t, throttle=row.throttle, brake=row.brake)
    if gt is not None and gt.position is not None:
        writer.position(t, gt.position[0], x_m=gt.position[1], y_m=gt.position[2])
    return True


# -- the format, as the registry asks it ---------------------------------------------------------


def folder_job(folder: Path) -> ImportJob:
    """The recording whose driving log is in `folder`, named after the folder."""
    return ImportJob(NAME, folder.name, {"csv": folder / LOG_NAME})


def log_rows(job: ImportJob) -> int:
    """Progress-bar units: the log's non-blank lines (0 when it cannot be read: the import
    itself reports what is wrong with it)."""
    csv_path = job.sources["csv"]
    try:
        fd = open_source(csv_path, csv_path.parent, MAX_TABLE_BYTES)
    except (OSError, BadInputError):
        return 0
    with os.fdopen(fd, "rb") as f:
        try:
            return sum(1 for line in bounded_lines(f, csv_path) if line.strip())
        except BadInputError:
            return 0


class UdacityImporter:
    """A recording folder (or its `driving_log.csv`), or a folder of recording folders."""

    name = NAME
    description = "Udacity simulator recording (driving_log.csv + IMG/)"
    own_options: tuple[str, ...] = ()

    def detect(self, path: Path, in_tree: bool = False) -> bool:
        if path.is_dir():
            return (path / LOG_NAME).exists()
        return not in_tree and path.suffix.lower() == ".csv"

    def jobs(self, path: Path) -> list[ImportJob]:
        if path.is_file():
            return [ImportJob(NAME, path.parent.name, {"csv": path})]
        if (path / LOG_NAME).exists():
            return [folder_job(path)]
        folders = sorted(p.parent for p in path.glob(f"*/{LOG_NAME}"))
        if not folders:
            raise BadInputError(path, f"no {LOG_NAME} in this folder or its subfolders")
        return [folder_job(f) for f in folders]

    def source_files(self, job: ImportJob) -> list[dict[str, object]]:
        return source_files(job)

    def size(self, job: ImportJob) -> int:
        return log_rows(job)

    def run(self, job, out_path, options, progress) -> ImportResult:
        return import_udacity(job, out_path, options, progress)

    def clip_path(self, job: ImportJob) -> Path:
        return job.sources["csv"].parent

    def skip_reason(self, path: Path) -> str | None:
        if path.suffix.lower() == ".csv":
            return "CSV files that are not a Udacity driving_log.csv"
        return None


IMPORTER = UdacityImporter()
