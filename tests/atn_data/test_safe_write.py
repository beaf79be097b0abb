"""The safe writer every output goes through: complete or absent, OS errors as OutputError."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from atn_data.errors import OutputError
from atn_data.layout import CAMERA_FRONT, RecordingWriter
from atn_data.safe_write import atomic_write, clear_stale, prepare_output_folder
from tests.fixtures.disks import full_disk_at, leftovers, read_only_disk_at


@pytest.fixture
def full_disk(tmp_path):
    yield from full_disk_at(tmp_path)


@pytest.fixture
def read_only_disk(tmp_path):
    yield from read_only_disk_at(tmp_path)


def _write_recording(path, frames: int = 200) -> None:
    with RecordingWriter(path) as w:
        for i in range(frames):
            w.image(CAMERA_FRONT, i * 50_000_000, os.urandom(4096), "jpeg")


def test_a_recording_that_does_not_fit_is_an_output_error_and_leaves_nothing(full_disk):
    with pytest.raises(OutputError, match="no space left") as err:
        _write_recording(full_disk / "rec" / "clip.mcap")
    assert err.value.path == full_disk / "rec" / "clip.mcap"
    assert leftovers(full_disk) == ["rec"]


def test_a_recording_whose_summary_does_not_fit_is_not_renamed_into_place(full_disk):
    """The bug the class came from: finish() failing at close renamed the partial file. The
    messages wait in the 4 MB chunk buffer, so it is finish() that meets the full disk."""
    with pytest.raises(OutputError):
        _write_recording(full_disk / "clip.mcap", frames=10)
    assert leftovers(full_disk) == []


def test_atomic_write_on_a_full_disk(full_disk):
    with pytest.raises(OutputError, match="no space left"):
        atomic_write(full_disk / "big.bin", b"x" * (1 << 20))
    assert leftovers(full_disk) == []


def test_read_only_mount_and_file_in_the_way(read_only_disk, tmp_path):
    with pytest.raises(OutputError, match="read-only"):
        prepare_output_folder(read_only_disk / "out")
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        prepare_output_folder(tmp_path / "file")
    with pytest.raises(OutputError, match="not a folder"):
        prepare_output_folder(tmp_path / "file" / "sub")


def test_stale_partials_of_dead_processes_are_cleared_live_ones_kept(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    stale = tmp_path / f".clip.mcap.partial-{dead.pid}"
    stale.write_bytes(b"half")
    (tmp_path / f".clip.mcap.old-{dead.pid}").mkdir()
    live = tmp_path / f".clip.mcap.partial-{os.getppid()}"
    live.write_bytes(b"being written")
    clear_stale(tmp_path / "clip.mcap")
    assert sorted(p.name for p in tmp_path.iterdir()) == [live.name]
