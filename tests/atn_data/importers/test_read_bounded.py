"""`read_source` and `read_bounded`: a source file is read whole, never past its bound, and
without allocating the bound on each call (a 64 MB buffer an image)."""

from __future__ import annotations

import os
import tracemalloc

import pytest

from atn_data.errors import UnsafePathError
from atn_data.importers.common import read_bounded, read_source


def test_a_small_file_is_read_whole_without_allocating_its_bound(tmp_path):
    path = tmp_path / "frame.jpg"
    path.write_bytes(b"\xff\xd8" + bytes(range(256)) * 20)
    tracemalloc.start()
    try:
        data = read_source(path, root=tmp_path, limit=64 * 1024 * 1024)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert data == path.read_bytes()
    assert peak < 1024 * 1024


def test_a_file_that_grew_since_its_fstat_is_read_on_to_the_bound(tmp_path):
    path = tmp_path / "grown.bin"
    path.write_bytes(b"x" * 5000)
    fd = os.open(path, os.O_RDONLY)
    try:
        assert read_bounded(fd, limit=10_000, size=1000) == b"x" * 5000
    finally:
        os.close(fd)
    fd = os.open(path, os.O_RDONLY)
    try:  # past the bound: one byte more than it, so the caller can say so
        assert read_bounded(fd, limit=3000, size=1000) == b"x" * 3001
    finally:
        os.close(fd)


def test_a_file_larger_than_its_bound_is_refused(tmp_path):
    path = tmp_path / "big.bin"
    path.write_bytes(b"x" * 4096)
    with pytest.raises(UnsafePathError, match="larger than"):
        read_source(path, root=tmp_path, limit=1024)
