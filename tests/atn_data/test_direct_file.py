"""`DirectFile` writes the bytes a buffered file would, whole blocks past the page cache, and
falls back to the page cache where the filesystem or device refuses O_DIRECT."""

from __future__ import annotations

import errno
import os

import numpy as np
import pytest

import atn_data.direct_file as direct_file
from atn_data.direct_file import ALIGN, DirectFile


def _pieces(seed: int) -> list[bytes]:
    """Writes of many sizes: empty, a byte, a block and a byte, several buffers at once."""
    rng = np.random.default_rng(seed)
    sizes = [0, 1, ALIGN - 1, ALIGN + 1, 3 * 16 * ALIGN + 5, 31, 16 * ALIGN]
    sizes += rng.integers(0, 40_000, 30).tolist()
    return [rng.bytes(int(n)) for n in sizes]


@pytest.mark.parametrize("buffer_bytes", [ALIGN, 16 * ALIGN])
def test_the_file_holds_what_was_written_and_tell_counts_it(tmp_path, buffer_bytes):
    pieces = _pieces(1)
    path = tmp_path / "out.bin"
    with DirectFile(path, buffer_bytes) as f:
        for i, piece in enumerate(pieces):
            assert f.write(memoryview(piece) if i % 2 else piece) == len(piece)
            assert f.tell() == sum(map(len, pieces[: i + 1]))
    assert path.read_bytes() == b"".join(pieces)


def test_a_flush_puts_the_partial_block_in_the_file_and_writing_goes_on(tmp_path):
    path = tmp_path / "out.bin"
    f = DirectFile(path, 4 * ALIGN)
    f.write(b"a" * (ALIGN + 10))
    f.flush()
    assert path.read_bytes() == b"a" * (ALIGN + 10)
    f.write(b"b" * (5 * ALIGN))
    os.fsync(f.fileno())
    f.close()
    f.close()  # a second close does nothing
    assert path.read_bytes() == b"a" * (ALIGN + 10) + b"b" * (5 * ALIGN)


def test_a_filesystem_refusing_o_direct_gets_the_same_bytes_buffered(tmp_path, monkeypatch):
    real_open = os.open

    def refusing(path, flags, *args):
        if flags & direct_file.O_DIRECT:
            raise OSError(errno.EINVAL, "Invalid argument")
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", refusing)
    pieces = _pieces(2)
    with DirectFile(tmp_path / "out.bin", 2 * ALIGN) as f:
        assert not f.direct
        for piece in pieces:
            f.write(piece)
    assert (tmp_path / "out.bin").read_bytes() == b"".join(pieces)


def test_a_device_refusing_a_direct_write_gets_it_and_the_rest_buffered(tmp_path, monkeypatch):
    real_write = os.write
    refused = []

    def once(fd, data):
        if not refused:
            refused.append(len(data))
            raise OSError(errno.EINVAL, "Invalid argument")
        return real_write(fd, data)

    pieces = _pieces(3)
    with DirectFile(tmp_path / "out.bin", 2 * ALIGN) as f:
        monkeypatch.setattr(os, "write", once)
        for piece in pieces:
            f.write(piece)
        assert refused and not f.direct
    assert (tmp_path / "out.bin").read_bytes() == b"".join(pieces)


def test_other_write_errors_are_raised(tmp_path, monkeypatch):
    def full(fd, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    f = DirectFile(tmp_path / "out.bin", ALIGN)
    monkeypatch.setattr(os, "write", full)
    with pytest.raises(OSError, match="No space"):
        f.write(b"x" * ALIGN)
    monkeypatch.undo()
    f.close()  # the block that failed goes out now
    assert (tmp_path / "out.bin").read_bytes() == b"x" * ALIGN


def test_a_buffer_off_the_alignment_is_refused(tmp_path):
    with pytest.raises(ValueError, match="multiple"):
        DirectFile(tmp_path / "out.bin", ALIGN + 1)
