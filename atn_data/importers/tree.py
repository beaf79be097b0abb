"""Any folder tree: every recording of a known kind inside it, and what was skipped and why.

A folder that is a recording (a Comma dataset root, a Udacity recording, a DonkeyCar tub, a
comma2k19 segment) is taken whole and not looked into further; recording files (`.bag`) are
taken where they lie. Everything else is counted as skipped, by reason, with one example path
per reason. Links are not followed (a tree never leads out of itself), hidden entries are
skipped.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from atn_data.errors import BadInputError

# A recogniser: the jobs of a folder when it is a recording of its kind, else None.
FolderRecogniser = Callable[[Path], "list | None"]
FileRecogniser = Callable[[Path], "list | None"]


@dataclass
class TreeScan:
    """What a walk found: jobs (with each job's format), errors of recordings that could not be
    understood, and skipped entries by reason with an example of each."""

    jobs: list = field(default_factory=list)
    errors: list[BadInputError] = field(default_factory=list)
    skipped: Counter = field(default_factory=Counter)
    examples: dict[str, Path] = field(default_factory=dict)

    def skip(self, why: str, path: Path) -> None:
        self.skipped[why] += 1
        self.examples.setdefault(why, path)

    def found(self) -> Counter:
        return Counter(job.format for job in self.jobs)


def _skip_reason(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix == ".mcap":
        return "MCAP files (already imported, or not a source recording)"
    if suffix in (".h5", ".hdf5"):
        return "HDF5 files outside a Comma camera/ + log/ pair"
    if suffix == ".csv":
        return "CSV files that are not a Udacity driving_log.csv"
    if suffix in (".jpg", ".jpeg", ".png"):
        return "images outside a recording"
    return "files of no known recording kind"


def walk(
    root: Path,
    folder_kinds: list[FolderRecogniser],
    file_kinds: list[FileRecogniser],
) -> TreeScan:
    """Walk `root` in sorted order; recognised folders are not descended into."""
    scan = TreeScan()
    for here, dirs, files in os.walk(root, followlinks=False):
        folder = Path(here)
        dirs.sort()
        if _take(folder, folder_kinds, scan):
            dirs[:] = []
            continue
        for name in [d for d in dirs if d.startswith(".")]:
            scan.skip("hidden folders", folder / name)
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        for d in list(dirs):
            if (folder / d).is_symlink():
                scan.skip("links to folders (not followed)", folder / d)
                dirs.remove(d)
        for name in sorted(files):
            path = folder / name
            if name.startswith("."):
                scan.skip("hidden files", path)
                continue
            if not _take(path, file_kinds, scan):
                scan.skip(_skip_reason(path), path)
    return scan


def _take(path: Path, kinds: list[FolderRecogniser] | list[FileRecogniser], scan: TreeScan) -> bool:
    """Give `path` (a folder or a file) to the first recogniser that claims it; False: none."""
    for recognise in kinds:
        try:
            jobs = recognise(path)
        except BadInputError as exc:
            scan.errors.append(exc)
            return True
        if jobs is not None:
            scan.jobs.extend(jobs)
            return True
    return False
