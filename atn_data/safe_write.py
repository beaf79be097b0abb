"""The one way outputs reach disk: written under a hidden temporary name, flushed, fsynced and
closed, and renamed into place only when all of that succeeded, so a full disk or a crash never
leaves a finished-looking file. OS errors of the write location become OutputError."""

from __future__ import annotations

import errno
import glob
import os
import shutil
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import BinaryIO

from atn_data.errors import OutputError

_WHY = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted (immutable or protected)",
    errno.EEXIST: "exists and is not a folder",
    errno.ENOTDIR: "a parent is a file, not a folder",
    errno.EFBIG: "file too large for the file system",
    errno.EIO: "input/output error",
}


def temp_path_for(path: Path) -> Path:
    """Name a file is written under until it is complete: hidden, never looks finished."""
    path = Path(path)
    return path.with_name(f".{path.name}.partial-{os.getpid()}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clear_stale(path: str | Path) -> None:
    """Remove what killed processes left while writing `path` (`.NAME.partial-PID` and
    `.NAME.old-PID` of PIDs no longer running): a rerun cleans up after a kill -9."""
    path = Path(path)
    if not path.parent.is_dir():
        return
    for kind in ("partial", "old"):
        for stale in path.parent.glob(f".{glob.escape(path.name)}.{kind}-*"):
            pid = stale.name.rsplit("-", 1)[-1]
            if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
                _unlink_quietly(stale)


def output_error(path: str | Path, exc: OSError) -> OutputError:
    """One-line error naming the write location for an OS error raised while writing there."""
    why = _WHY.get(exc.errno or 0) or exc.strerror or str(exc)
    return OutputError(path, f"cannot write: {why}")


def fsync_dir(folder: Path) -> None:
    """Make a rename durable: fsync the folder that holds it (ignored where unsupported)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def commit(tmp: Path, path: Path, *, replace_folder: bool = False) -> None:
    """Rename a complete temporary file (or folder) into place; raises OutputError. With
    `replace_folder`, whatever is at `path` is first moved aside (`.NAME.old-PID`), removed once
    the new one is in place and moved back if that rename fails."""
    path = Path(path)
    if replace_folder and path.exists():
        _swap_in(tmp, path)
        return
    try:
        os.replace(tmp, path)
    except OSError as exc:
        _unlink_quietly(tmp)
        raise output_error(path, exc) from exc
    fsync_dir(path.parent)


def _swap_in(tmp: Path, path: Path) -> None:
    old = path.with_name(f".{path.name}.old-{os.getpid()}")
    try:
        os.rename(path, old)
    except OSError as exc:
        _unlink_quietly(tmp)
        raise output_error(path, exc) from exc
    try:
        commit(tmp, path)
    except BaseException:
        os.rename(old, path)
        raise
    _unlink_quietly(old)


def _fsync(path: Path) -> None:
    """The bytes of a closed file, or the entries of a folder, are on disk."""
    if path.is_dir():
        fsync_dir(path)
        return
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | Path, *, replace_folder: bool = False) -> Iterator[Path]:
    """The hidden temporary path to make `path` at, for writers that open files themselves
    (parquet, HDF5, a zip, a folder of files): when the block ends without an exception it is
    fsynced and renamed into place (see `commit`), on any error removed. Errors of the block
    propagate as they are; those of the fsync and rename become OutputError."""
    path = Path(path)
    tmp = temp_path_for(path)
    ensure_folder(path.parent)
    clear_stale(path)
    _unlink_quietly(tmp)  # left by an earlier process of the same id
    try:
        yield tmp
        _guard(path, _fsync, tmp)
        commit(tmp, path, replace_folder=replace_folder)
    finally:
        _unlink_quietly(tmp)


@contextmanager
def atomic_file(path: str | Path) -> Iterator[BinaryIO]:
    """A binary file to write `path` through: renamed into place only after a successful flush,
    close and fsync; removed on any error. OS errors of the write become OutputError."""
    path = Path(path)
    with atomic_path(path) as tmp:
        f = _guard(path, open, tmp, "wb")
        try:
            yield GuardedFile(f, path)
        finally:
            _guard(path, f.close)


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` atomically (see atomic_file)."""
    with atomic_file(path) as f:
        f.write(data)


def atomic_write_via(path: str | Path, write: Callable[[Path], None]) -> None:
    """For libraries that write to a path themselves (parquet): `write(tmp)`, then fsync and
    rename as atomic_path does; OS errors of the write become OutputError too."""
    path = Path(path)
    with atomic_path(path) as tmp:
        _guard(path, write, tmp)


def _finish(f: BinaryIO) -> None:
    f.flush()
    os.fsync(f.fileno())


def _guard(path: Path, fn: Callable, *args):
    try:
        return fn(*args)
    except OSError as exc:
        raise output_error(path, exc) from exc


def _unlink_quietly(path: Path) -> None:
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except OSError:
        pass


class GuardedFile:
    """A writable file whose OS errors name the output they were writing (OutputError)."""

    def __init__(self, f: BinaryIO, path: Path) -> None:
        self._f = f
        self.path = path

    def write(self, data: bytes) -> int:
        return _guard(self.path, self._f.write, data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        _guard(self.path, self._f.flush)

    def fileno(self) -> int:
        return self._f.fileno()

    def sync(self) -> None:
        """Flush and fsync: the bytes are on disk, or OutputError."""
        _guard(self.path, _finish, self._f)

    def close(self) -> None:
        _guard(self.path, self._f.close)

    @property
    def closed(self) -> bool:
        return self._f.closed


def ensure_folder(folder: str | Path) -> Path:
    """Create an output folder if needed and check a file can be made in it: an existing file,
    a read-only mount or an immutable folder is one OutputError naming it."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(folder, "output exists and is not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError as exc:
        raise OutputError(folder, "output exists and is not a folder") from exc
    except OSError as exc:
        raise output_error(folder, exc) from exc
    return folder


def check_writable(folder: str | Path) -> None:
    """Fail early, before hours of work, where a folder cannot take a new file."""
    folder = Path(folder)
    probe = folder / f".atn-data-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError as exc:
        raise output_error(folder, exc) from exc
    os.close(fd)
    _unlink_quietly(probe)


def prepare_output_folder(folder: str | Path) -> Path:
    """An output folder that exists and takes new files, or OutputError."""
    ensure_folder(folder)
    check_writable(folder)
    return Path(folder)
