"""The output folder appears complete or not at all: everything is written into a hidden
sibling folder and swapped in by rename when the run succeeds, so a crash midway leaves no
finished-looking shard or manifest under the name the user gave."""

from __future__ import annotations

import fnmatch
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from atn_data.errors import BadInputError, OutputError
from atn_data.safe_write import (
    clear_stale,
    commit,
    ensure_folder,
    fsync_dir,
    output_error,
    temp_path_for,
)

OUTPUT_PATTERNS = ("shard-*.mcap", "manifest.parquet", "report.json", "summary.txt")


def check_output(out: Path) -> None:
    """Refuse to replace a folder that holds anything curate did not write."""
    if not out.exists():
        return
    if not out.is_dir():
        raise BadInputError(out, "output exists and is not a folder")
    foreign = [
        p.name
        for p in out.iterdir()
        if not any(fnmatch.fnmatchcase(p.name, pat) for pat in OUTPUT_PATTERNS)
    ]
    if foreign:
        raise BadInputError(
            out, f"output folder holds files curate did not write ({sorted(foreign)[0]}, ...)"
        )


@contextmanager
def staged_output(out: Path) -> Iterator[Path]:
    """A fresh folder to write into; renamed to `out` (replacing an earlier curate output) only
    when the block ends without an exception, removed otherwise."""
    check_output(out)
    ensure_folder(out.parent)
    clear_stale(out)
    staging = temp_path_for(out)
    shutil.rmtree(staging, ignore_errors=True)
    try:
        staging.mkdir()
    except OSError as exc:
        raise output_error(out, exc) from exc
    try:
        yield staging
        fsync_dir(staging)
        _swap_in(staging, out)
    except OutputError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise OutputError(out, exc.problem) from exc  # the folder the user named
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def _swap_in(staging: Path, out: Path) -> None:
    """Rename the complete staging folder to `out`, moving an earlier output aside first."""
    if not out.exists():
        commit(staging, out)
        return
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    try:
        os.rename(out, old)
    except OSError as exc:
        raise output_error(out, exc) from exc
    try:
        commit(staging, out)
    except BaseException:
        os.rename(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)
