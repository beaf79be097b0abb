"""rosbags' reading of a ROS 2 MCAP chunk, its messages parsed by offset in the chunk's bytes.

rosbags (`rosbag2.storage_mcap.msgsrc`) reads each message record of a chunk through a
`BytesIO` of its own: five reads, two `tell`s and two buffers a message, most of a ROS 2
import's reader once its frames are decoded. `msgsrc` here yields the same `Msg` tuples in the
same order, the same errors for a damaged chunk, from one pass of `struct.unpack_from` over the
chunk; `install` puts it in place of rosbags' own (in rosbags' module: for every reader in the
process, which reads the same messages either way), only on the rosbags versions it was checked
against (`CHECKED_ROSBAGS_VERSIONS`: tests/atn_data/importers/test_rosbags_mcap.py compares the
two there, message for message and error for error). Written by hand because no library reads
a chunk's records faster: mcap's own reader builds a record object a message.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from operator import itemgetter

CHECKED_ROSBAGS_VERSIONS = frozenset({"0.11.9"})

_OP_MESSAGE = 0x05
_LENGTH = struct.Struct("<Q")
_HEADER = struct.Struct("<HIQQ")  # a message record's channel, sequence, log and publish time
_CRC = struct.Struct("<I")
_FIXED = 9 + 24  # a chunk record's opcode, length, start, end and size: then its CRC
_BEFORE_DATA = 9 + 40  # up to the data: those, the CRC and two lengths (and the compression's name)


@cache
def rosbags_version() -> str:
    """The installed rosbags' version (read once: `importlib.metadata` parses its metadata
    file on every call)."""
    try:
        return version("rosbags")
    except PackageNotFoundError:
        return ""


def install() -> bool:
    """Use `msgsrc` for rosbags' MCAP chunks where this rosbags is one it was checked against;
    whether it is in place."""
    if rosbags_version() not in CHECKED_ROSBAGS_VERSIONS:
        return False
    from rosbags.rosbag2 import storage_mcap

    if storage_mcap.msgsrc is not msgsrc:
        _theirs.append(storage_mcap.msgsrc)
        storage_mcap.msgsrc = msgsrc
    return True


_theirs: list = []  # rosbags' own msgsrc, once `install` has replaced it


def rosbags_msgsrc():
    """rosbags' own `msgsrc`, installed or not (what the tests compare `msgsrc` with)."""
    from rosbags.rosbag2 import storage_mcap

    return _theirs[0] if _theirs else storage_mcap.msgsrc


def msgsrc(chunk, channel_map: dict, start: int, stop: int, bio) -> Iterator:
    """rosbags' `msgsrc`: first a marker at the chunk's start time (rosbags' merge of the
    chunks takes it before the chunk is read), then the chunk's messages of `channel_map`
    logged in [start, stop), in time order (a stable sort: the file's order among equals)."""
    from rosbags.rosbag2.storage_mcap import Msg, decompress, read_exact

    yield Msg(chunk.message_start_time, 0, None, None)
    bio.seek(chunk.chunk_start_offset + _FIXED)
    crc = _CRC.unpack(read_exact(bio, 4))[0]
    bio.seek(chunk.chunk_start_offset + _BEFORE_DATA + len(chunk.compression))
    packed = read_exact(bio, chunk.compressed_size)
    data = decompress(packed, chunk.compression, chunk.uncompressed_size, crc)
    found = chunk_messages(data, chunk.chunk_start_offset, channel_map, start, stop, Msg)
    found.sort(key=itemgetter(0))
    yield from found


def chunk_messages(data: bytes, offset: int, channel_map: dict, start: int, stop: int, make):
    """`make(log time, offset, connection, data)` of each message record in a chunk's records
    `data` on a channel of `channel_map` logged in [start, stop), in the file's order; other
    records skipped. A record cut short raises rosbags' ReaderError, word for word."""
    from rosbags.rosbag2.storage_mcap import ReaderError

    out = []
    size, pos = len(data), 0
    length_at, header_at = _LENGTH.unpack_from, _HEADER.unpack_from
    while pos < size:
        op = data[pos]
        pos += 1
        if pos + 8 > size:
            raise ReaderError(_truncated(pos, 8, size - pos))
        length = length_at(data, pos)[0]
        pos += 8
        if op != _OP_MESSAGE:
            pos += length  # as a skip past the end: the loop ends there
            if pos > _MAX_SEEK:
                raise OverflowError("Python int too large to convert to C ssize_t")
            continue
        end = pos + length
        if end > size:
            raise ReaderError(_truncated(pos, length, size - pos))
        if length < _HEADER.size:
            raise struct.error(f"unpack requires a buffer of {_HEADER.size} bytes")
        channel, _, log_time, _ = header_at(data, pos)
        if start <= log_time < stop and channel in channel_map:
            out.append(make(log_time, offset, channel_map[channel], data[pos + _HEADER.size : end]))
        pos = end
    return out


_MAX_SEEK = 2**63 - 1  # the furthest a BytesIO seeks (past it, rosbags' skip overflows)


def _truncated(pos: int, want: int, got: int) -> str:
    return f"Truncated record at offset {pos}: expected {want} bytes, got {got}."
