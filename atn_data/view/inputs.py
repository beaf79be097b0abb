"""What a PATH given to `atn-data view` is: an MCAP recording, a folder of them, a curated
shards folder, or a training run folder (docs/interfaces.md)."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from atn_data.errors import AtnDataError, BadInputError
from atn_data.run_folder import RunFolder

RECORDING, SHARDS, RUN = "recording", "shards", "run"
_ORDER = {RECORDING: 0, SHARDS: 1, RUN: 2}


@dataclass(frozen=True)
class Source:
    kind: str
    path: Path


def _walk(folder: Path) -> list[Source]:
    """Recordings, shards folders and runs under `folder`: a shards folder or run found inside
    is taken whole (its MCAPs are not recordings of their own); hidden entries (partial
    outputs) are skipped."""
    out: list[Source] = []
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        for d in list(dirs):
            sub = here / d
            kind = SHARDS if is_shards(sub) else RUN if is_run(sub) else None
            if kind is not None:
                out.append(Source(kind, sub))
                dirs.remove(d)
        out += [
            Source(RECORDING, here / f)
            for f in sorted(files)
            if f.endswith(".mcap") and not f.startswith(".")
        ]
    return out


def is_shards(folder: Path) -> bool:
    return (folder / "manifest.parquet").is_file()


def is_run(folder: Path) -> bool:
    """config.json beside the weights, the curves or evaluation's predictions/ folder."""
    return RunFolder(folder).is_run()


def classify(path: str | Path) -> list[Source]:
    """The sources one PATH stands for."""
    path = Path(path)
    if not path.exists():
        raise BadInputError(path, "no such file or folder")
    if path.is_file():
        return [Source(RECORDING, path)]
    if is_shards(path):
        return [Source(SHARDS, path)]
    if is_run(path):
        return [Source(RUN, path)]
    found = _walk(path)
    if not found:
        raise BadInputError(
            path,
            "folder holds no .mcap files and is neither a shards folder (manifest.parquet) "
            "nor a training run (config.json + metrics.json or predictions/)",
        )
    return found


def collect(paths: list[str | Path]) -> tuple[list[Source], list[AtnDataError]]:
    """All sources, recordings first so that shards and run predictions find the frame times of
    clips already logged; duplicates dropped. A path that is none of them is an error, and the
    others still count."""
    seen: set[tuple[str, Path]] = set()
    out: list[Source] = []
    errors: list[AtnDataError] = []
    for p in paths:
        try:
            found = classify(p)
        except AtnDataError as exc:
            errors.append(exc)
            continue
        for s in found:
            key = (s.kind, s.path.resolve())
            if key not in seen:
                seen.add(key)
                out.append(s)
    return sorted(out, key=lambda s: _ORDER[s.kind]), errors
