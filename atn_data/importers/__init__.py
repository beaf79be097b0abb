"""Importers, one module per source format, and the discovery that maps what a user names on
the command line (a dataset root, a clip pair, a recording folder, a CSV) to import jobs."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import h5py

from atn_data.errors import BadInputError, UnknownFormatError
from atn_data.importers.comma import import_comma
from atn_data.importers.common import (
    MAX_TABLE_BYTES,
    ImportJob,
    ImportOptions,
    ImportResult,
    ProgressFn,
    check_source,
    is_current,
    open_source,
    source_file_entry,
)
from atn_data.importers.udacity import LOG_NAME, import_udacity
from atn_data.importers.udacity import source_files as udacity_source_files

FORMATS = ("auto", "comma", "udacity")

__all__ = [
    "FORMATS",
    "ImportJob",
    "ImportOptions",
    "ImportResult",
    "discover",
    "run_job",
]


def _comma_root_jobs(root: Path) -> list[ImportJob]:
    cams = {p.stem: p for p in sorted((root / "camera").glob("*.h5"))}
    logs = {p.stem: p for p in sorted((root / "log").glob("*.h5"))}
    unpaired = sorted(set(cams) ^ set(logs))
    if unpaired:
        which = "camera" if unpaired[0] in cams else "log"
        other = "log" if which == "camera" else "camera"
        raise BadInputError(root / which / f"{unpaired[0]}.h5", f"no matching {other}/ file")
    if not cams:
        raise BadInputError(root, "comma dataset root with no clips in camera/ and log/")
    return [ImportJob("comma", name, {"camera": cams[name], "log": logs[name]}) for name in cams]


def _comma_file_job(path: Path) -> ImportJob:
    """A single file of a clip pair: its partner is the same name in the sibling folder."""
    role = path.parent.name
    if role not in ("camera", "log"):
        raise BadInputError(path, "a Comma clip file must sit in a camera/ or log/ folder")
    other = "log" if role == "camera" else "camera"
    partner = path.parent.parent / other / path.name
    if not partner.exists():
        raise BadInputError(partner, f"partner {other} file of {path.name} not found")
    pair = {role: path, other: partner}
    return ImportJob("comma", path.stem, pair)


def _udacity_job(folder: Path) -> ImportJob:
    return ImportJob("udacity", folder.name, {"csv": folder / LOG_NAME})


def _detect(path: Path) -> str:
    if path.is_dir():
        if (path / "camera").is_dir() and (path / "log").is_dir():
            return "comma"
        if (path / LOG_NAME).exists() or any(path.glob(f"*/{LOG_NAME}")):
            return "udacity"
    elif path.suffix.lower() in (".h5", ".hdf5"):
        return "comma"
    elif path.suffix.lower() == ".csv":
        return "udacity"
    raise UnknownFormatError(
        path, "not a Comma dataset (camera/ + log/), clip file (.h5) or Udacity recording"
    )


def discover(src: Path, fmt: str = "auto") -> list[ImportJob]:
    """Import jobs for one command-line source."""
    if not src.exists():
        raise BadInputError(src, "no such file or folder")
    kind = _detect(src) if fmt == "auto" else fmt
    if kind == "comma":
        if src.is_dir():
            return _comma_root_jobs(src)
        return [_comma_file_job(src)]
    if kind == "udacity":
        if src.is_file():
            return [ImportJob("udacity", src.parent.name, {"csv": src})]
        if (src / LOG_NAME).exists():
            return [_udacity_job(src)]
        folders = sorted(p.parent for p in src.glob(f"*/{LOG_NAME}"))
        if not folders:
            raise BadInputError(src, f"no {LOG_NAME} in this folder or its subfolders")
        return [_udacity_job(f) for f in folders]
    raise UnknownFormatError(src, f"unknown format {fmt!r}")


def discover_all(
    sources: Iterable[Path], fmt: str = "auto"
) -> tuple[list[ImportJob], list[BadInputError]]:
    """Jobs for every source, de-duplicated (a clip pair named twice imports once), and the
    sources that could not be understood."""
    jobs: dict[tuple[str, ...], ImportJob] = {}
    errors: list[BadInputError] = []
    for src in sources:
        try:
            for job in discover(Path(src), fmt):
                key = tuple(sorted(str(p.resolve()) for p in job.sources.values()))
                jobs.setdefault(key, job)
        except BadInputError as exc:
            errors.append(exc)
    return list(jobs.values()), errors


def current_sources(job: ImportJob) -> list[dict[str, object]]:
    """Provenance entries of a job's inputs as they are now."""
    if job.format == "udacity":
        return udacity_source_files(job)
    return [source_file_entry(job.sources[k], levels=2) for k in ("camera", "log")]


def run_job(
    job: ImportJob,
    out_dir: Path,
    options: ImportOptions,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
) -> ImportResult:
    """Import one clip into `out_dir/<clip>.mcap`, unless an identical import is already there."""
    out_path = out_dir / job.output_name
    if out_path.exists() and not overwrite:
        sources = current_sources(job)
        if is_current(out_path, sources, options):
            return ImportResult(job=job, output=out_path, up_to_date=True)
    if job.format == "comma":
        return import_comma(job, out_path, options, progress)
    return import_udacity(job, out_path, options, progress)


def job_size(job: ImportJob) -> int:
    """Progress-bar units a job will report: log rows (Comma) or CSV rows (Udacity)."""
    if job.format == "comma":
        try:
            check_source(job.sources["log"], "log")
            with h5py.File(job.sources["log"], "r") as f:
                return len(f["times"]) if isinstance(f.get("times"), h5py.Dataset) else 0
        except (OSError, BadInputError):
            return 0
    try:
        fd = open_source(job.sources["csv"], limit=MAX_TABLE_BYTES)
    except (OSError, BadInputError):
        return 0  # the import itself reports what is wrong with it
    with os.fdopen(fd, "rb") as f:
        return sum(1 for line in f if line.strip())
