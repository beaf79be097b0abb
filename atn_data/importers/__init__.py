"""Importers, one module per source format, and the discovery that maps what a user names on
the command line (a dataset root, a clip pair, a recording folder, a CSV) to import jobs."""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import h5py

from atn_data.errors import BadInputError, UnknownFormatError
from atn_data.importers.comma import import_comma
from atn_data.importers.comma2k19 import VIDEO, import_comma2k19, is_segment
from atn_data.importers.comma2k19 import clip_id as comma2k19_clip_id
from atn_data.importers.comma2k19 import frame_count as comma2k19_frame_count
from atn_data.importers.comma2k19 import source_files as comma2k19_source_files
from atn_data.importers.common import (
    MAX_TABLE_BYTES,
    ImportJob,
    ImportOptions,
    ImportResult,
    check_source,
    is_current,
    open_source,
    source_file_entry,
)
from atn_data.importers.donkey import MANIFEST, import_donkey, is_tub, record_count
from atn_data.importers.donkey import source_files as donkey_source_files
from atn_data.importers.tree import TreeScan, walk
from atn_data.importers.udacity import LOG_NAME, import_udacity
from atn_data.importers.udacity import source_files as udacity_source_files
from atn_data.importers.udacity_bag import import_udacity_bag
from atn_data.importers.udacity_bag import message_count as bag_message_count
from atn_data.progress import Advance

FORMATS = ("auto", "comma", "comma2k19", "udacity", "donkey", "udacity-bag")

__all__ = [
    "FORMATS",
    "Discovery",
    "ImportJob",
    "ImportOptions",
    "ImportResult",
    "discover",
    "discover_all",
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


def _donkey_job(tub: Path) -> ImportJob:
    return ImportJob("donkey", tub.resolve().name, {"tub": tub})


# -- what a folder or file is, when it is a recording itself -----------------------------------


def _comma_folder(path: Path) -> list[ImportJob] | None:
    if (path / "camera").is_dir() and (path / "log").is_dir():
        return _comma_root_jobs(path)
    return None


def _udacity_folder(path: Path) -> list[ImportJob] | None:
    return [_udacity_job(path)] if (path / LOG_NAME).exists() else None


def _donkey_folder(path: Path) -> list[ImportJob] | None:
    return [_donkey_job(path)] if is_tub(path) else None


def _bag_file(path: Path) -> list[ImportJob] | None:
    return [_bag_job(path)] if path.suffix.lower() == ".bag" else None


def _bag_job(path: Path) -> ImportJob:
    return ImportJob("udacity-bag", path.stem, {"bag": path})


def _comma2k19_folder(path: Path) -> list[ImportJob] | None:
    return [_comma2k19_job(path)] if is_segment(path) else None


def _comma2k19_job(segment: Path) -> ImportJob:
    return ImportJob("comma2k19", comma2k19_clip_id(segment), {"segment": segment})


FOLDER_KINDS = [_comma_folder, _comma2k19_folder, _donkey_folder, _udacity_folder]
FILE_KINDS = [_bag_file]


def _detect(path: Path) -> str:
    if path.is_dir():
        if (path / "camera").is_dir() and (path / "log").is_dir():
            return "comma"
        if is_tub(path):
            return "donkey"
        if is_segment(path):
            return "comma2k19"
        if (path / LOG_NAME).exists():
            return "udacity"
        return "tree"
    if path.suffix.lower() in (".h5", ".hdf5"):
        return "comma"
    if path.suffix.lower() == ".csv":
        return "udacity"
    if path.name == MANIFEST:
        return "donkey"
    if path.suffix.lower() == ".bag":
        return "udacity-bag"
    if path.name == VIDEO:
        return "comma2k19"
    raise UnknownFormatError(
        path,
        "not a Comma dataset (camera/ + log/), clip file (.h5), Udacity recording or bag, "
        "or DonkeyCar tub",
    )


def discover(src: Path, fmt: str = "auto") -> list[ImportJob]:
    """Import jobs for one command-line source (a tree's skipped entries: `discover_tree`)."""
    if not src.exists():
        raise BadInputError(src, "no such file or folder")
    kind = _detect(src) if fmt == "auto" else fmt
    if kind == "tree":
        scan = discover_tree(src)
        if scan.errors and not scan.jobs:
            raise scan.errors[0]
        return scan.jobs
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
    if kind == "donkey":
        tub = src.parent if src.is_file() else src
        if not (tub / MANIFEST).is_file():
            raise BadInputError(tub, f"no {MANIFEST}: not a DonkeyCar tub")
        return [_donkey_job(tub)]
    if kind == "comma2k19":
        segment = src.parent if src.is_file() else src
        if not (segment / VIDEO).is_file():
            raise BadInputError(segment, f"no {VIDEO}: not a comma2k19 segment")
        return [_comma2k19_job(segment)]
    if kind == "udacity-bag":
        if src.is_dir():
            bags = sorted(src.glob("*.bag"))
            if not bags:
                raise BadInputError(src, "no .bag files in this folder")
            return [_bag_job(b) for b in bags]
        return [_bag_job(src)]
    raise UnknownFormatError(src, f"unknown format {fmt!r}")


def discover_tree(root: Path) -> TreeScan:
    """Every recording of a known kind under `root`; raises when the tree holds none."""
    scan = walk(root, FOLDER_KINDS, FILE_KINDS)
    if not scan.jobs and not scan.errors:
        skipped = sum(scan.skipped.values())
        raise UnknownFormatError(
            root, f"no recording of a known kind in this folder or below ({skipped} files skipped)"
        )
    return scan


@dataclass
class Discovery:
    """Jobs for every command-line source, the sources (or recordings inside a tree) that could
    not be understood, and what tree walks skipped, by reason with an example each."""

    jobs: list[ImportJob] = field(default_factory=list)
    errors: list[BadInputError] = field(default_factory=list)
    skipped: Counter = field(default_factory=Counter)
    examples: dict[str, Path] = field(default_factory=dict)

    def found(self) -> Counter:
        return Counter(job.format for job in self.jobs)


def discover_all(sources: Iterable[Path], fmt: str = "auto") -> Discovery:
    """Jobs for every source, de-duplicated (a clip pair named twice imports once), each with
    a clip id no other job has (the folder above is put in front of one that is taken)."""
    seen: dict[tuple[str, ...], ImportJob] = {}
    out = Discovery()
    for src in map(Path, sources):
        try:
            if fmt == "auto" and src.is_dir() and _detect(src) == "tree":
                scan = discover_tree(src)
                jobs = scan.jobs
                out.errors.extend(scan.errors)
                out.skipped.update(scan.skipped)
                for why, example in scan.examples.items():
                    out.examples.setdefault(why, example)
            else:
                jobs = discover(src, fmt)
        except BadInputError as exc:
            out.errors.append(exc)
            continue
        for job in jobs:
            key = tuple(sorted(str(p.resolve()) for p in job.sources.values()))
            seen.setdefault(key, job)
    out.jobs = list(seen.values())
    _unique_clip_ids(out.jobs)
    return out


def _folders_above(job: ImportJob) -> list[str]:
    """Names of the folders above a job's recording, nearest first."""
    first = next(iter(job.sources.values())).resolve()
    above = first.parent if first.is_file() and job.format != "comma" else first
    if job.format == "comma":  # camera/<clip>.h5: the dataset root holds the clip
        above = first.parent.parent / first.stem
    return [p.name for p in above.parents if p.name]


def _unique_clip_ids(jobs: list[ImportJob]) -> None:
    """Clip ids (and so output names) that no two jobs share: jobs whose ids collide (two tubs
    called `data`) each get the names of the folders above them put in front, as many as it
    takes (`2021-04-23-data`, `2021-04-24-data`), a number after them as the last resort."""
    groups: dict[str, list[ImportJob]] = {}
    for job in jobs:
        groups.setdefault(job.clip_id, []).append(job)
    taken = {clip for clip, group in groups.items() if len(group) == 1}
    for clip, group in groups.items():
        if len(group) == 1:
            continue
        above = [_folders_above(job) for job in group]
        for depth in range(1, max(len(a) for a in above) + 1):
            names = ["-".join([*reversed(a[:depth]), clip]) for a in above]
            if len(set(names)) == len(names) and not taken & set(names):
                break
        else:
            names = [f"{clip}-{n}" for n in range(1, len(group) + 1)]
        for job, name in zip(group, names, strict=True):
            job.clip_id = name
            taken.add(name)


def current_sources(job: ImportJob) -> list[dict[str, object]]:
    """Provenance entries of a job's inputs as they are now."""
    if job.format == "udacity":
        return udacity_source_files(job)
    if job.format == "donkey":
        return donkey_source_files(job)
    if job.format == "udacity-bag":
        return [source_file_entry(job.sources["bag"])]
    if job.format == "comma2k19":
        return comma2k19_source_files(job)
    return [source_file_entry(job.sources[k], levels=2) for k in ("camera", "log")]


def run_job(
    job: ImportJob,
    out_dir: Path,
    options: ImportOptions,
    overwrite: bool = False,
    progress: Advance | None = None,
) -> ImportResult:
    """Import one clip into `out_dir/<clip>.mcap`, unless an identical import is already there."""
    out_path = out_dir / job.output_name
    if out_path.exists() and not overwrite:
        sources = current_sources(job)
        if is_current(out_path, sources, options):
            return ImportResult(job=job, output=out_path, up_to_date=True)
    importer = {
        "comma": import_comma,
        "udacity": import_udacity,
        "donkey": import_donkey,
        "udacity-bag": import_udacity_bag,
        "comma2k19": import_comma2k19,
    }
    return importer[job.format](job, out_path, options, progress)


def job_size(job: ImportJob) -> int:
    """Progress-bar units a job will report: log rows (Comma), CSV rows (Udacity), records
    (DonkeyCar)."""
    if job.format == "donkey":
        return record_count(job)
    if job.format == "udacity-bag":
        return bag_message_count(job)
    if job.format == "comma2k19":
        return comma2k19_frame_count(job)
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
