"""A new output file written past the page cache (O_DIRECT), for recordings written once.

A buffered write copies every byte into page-cache pages the kernel first allocates and later
writes back: for an import, most of its kernel CPU (and, in a VM whose fresh guest pages fault
on the host, several times a bare machine's). Written from one page-aligned buffer in whole
blocks with O_DIRECT, the device reads the bytes from that buffer instead. A filesystem that
refuses O_DIRECT (tmpfs on older kernels, some FUSE mounts) gets the same bytes buffered.
"""

from __future__ import annotations

import errno
import fcntl
import mmap
import os
from pathlib import Path

ALIGN = 4096  # O_DIRECT's alignment of memory, file offset and length on any common device
BUFFER_BYTES = 4 * 1024 * 1024  # a recording's chunk: one write per chunk or so
O_DIRECT: int = getattr(os, "O_DIRECT", 0)


class DirectFile:
    """A new file (created or truncated) opened for writing, as a binary file object with
    `write`, `tell`, `flush`, `fileno`, `close`: bytes gather in an aligned buffer and go out a
    whole buffer at a time with O_DIRECT; `flush` writes the last partial block through the
    page cache (O_DIRECT writes whole blocks only), so what follows it is buffered too."""

    def __init__(self, path: str | Path, buffer_bytes: int = BUFFER_BYTES) -> None:
        if buffer_bytes <= 0 or buffer_bytes % ALIGN:
            raise ValueError(f"buffer_bytes must be a positive multiple of {ALIGN}")
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_CLOEXEC", 0)
        self._direct = bool(O_DIRECT)
        try:
            self._fd = os.open(path, flags | O_DIRECT, 0o666)
        except OSError as exc:
            if exc.errno != errno.EINVAL or not O_DIRECT:
                raise
            self._fd = os.open(path, flags, 0o666)  # the filesystem refuses O_DIRECT
            self._direct = False
        self._buffer = mmap.mmap(-1, buffer_bytes)  # anonymous: page-aligned
        self._view = memoryview(self._buffer)
        self._fill = 0  # bytes in the buffer
        self._written = 0  # bytes in the file
        self.closed = False

    @property
    def direct(self) -> bool:
        """Whether the next whole buffer goes out past the page cache."""
        return self._direct

    def write(self, data: bytes | bytearray | memoryview) -> int:
        src = memoryview(data).cast("B")
        n, pos, size = src.nbytes, 0, len(self._buffer)
        while pos < n:
            take = min(n - pos, size - self._fill)
            self._view[self._fill : self._fill + take] = src[pos : pos + take]
            self._fill += take
            pos += take
            if self._fill == size:
                self._write_out(size)
        return n

    def tell(self) -> int:
        return self._written + self._fill

    def fileno(self) -> int:
        return self._fd

    def flush(self) -> None:
        """Everything written so far in the file: whole blocks as before, the rest buffered."""
        whole = self._fill - self._fill % ALIGN if self._direct else 0
        if whole:
            self._write_out(whole)
        if self._fill:
            self._buffered()
            self._write_out(self._fill)

    def close(self) -> None:
        if self.closed:
            return
        try:
            self.flush()
        finally:
            self.closed = True
            self._view.release()
            self._buffer.close()
            os.close(self._fd)

    def _write_out(self, length: int) -> None:
        """Write the buffer's first `length` bytes at the file's end; the rest moves to the
        buffer's start. A device that takes O_DIRECT writes but not this one (EINVAL: a
        larger block size) gets it, and what follows, buffered."""
        done = 0
        while done < length:
            try:
                done += os.write(self._fd, self._view[done:length])
            except OSError as exc:
                if exc.errno != errno.EINVAL or not self._direct:
                    raise
                self._buffered()
                continue
            if self._direct and done % ALIGN:  # a short write off the alignment: rare
                self._buffered()
        self._written += length
        rest = self._fill - length
        if rest:
            self._view[:rest] = self._view[length : self._fill]
        self._fill = rest

    def _buffered(self) -> None:
        """From here on, write through the page cache."""
        if self._direct:
            flags = fcntl.fcntl(self._fd, fcntl.F_GETFL)
            fcntl.fcntl(self._fd, fcntl.F_SETFL, flags & ~O_DIRECT)
            self._direct = False

    def __enter__(self) -> DirectFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
