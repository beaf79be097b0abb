"""rosbags' `rosbag1.Reader.messages`, each message record parsed by offset in its chunk's bytes.

rosbags merges the connections' indexes with `heapq.merge` over index tuples that compare in
Python, and reads each record's header into a dict through a `BytesIO` (a decode per field
name): most of a Udacity bag import's reader once its frames are decoded. `messages` here
yields the same (connection, time, bytes) in the same order: the indexes (each sorted by time
when rosbags opens the bag) in one stable sort by time, which is the merge's order, ties going
to the earlier connection as the merge sends them; a record of the usual shape (a message's
`op`, `conn` and `time` fields, maybe after connection records) read from the chunk's bytes,
and any other handed to rosbags' own parsing, so that a damaged record fails as it fails
there. Only on the rosbags versions it was checked against (`rosbags_mcap`'s list); tests in
tests/atn_data/importers/test_rosbags_ros1.py compare the two. Written by hand because no
library reads a ROS1 bag's records without building a header object for each.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterator
from io import BytesIO
from operator import itemgetter

from atn_data.importers.rosbags_mcap import CHECKED_ROSBAGS_VERSIONS, rosbags_version

_U32 = struct.Struct("<I").unpack_from
_TIME = struct.Struct("<II").unpack_from
_MSGDATA, _CONNECTION = 2, 7


def checked() -> bool:
    """Whether `messages` stands in for this rosbags' own."""
    return rosbags_version() in CHECKED_ROSBAGS_VERSIONS


def messages(reader, connections=(), start: int | None = None, stop: int | None = None):
    """`reader.messages(connections, start, stop)` of a rosbags ROS1 Reader, its messages in
    its order, its errors for a damaged record."""
    reader._check_open()
    if not connections:
        connections = reader.connections
    connmap = {x.id: x for x in reader.connections}
    entries = [entry for x in connections for entry in reader.indexes[x.id]]
    entries.sort(key=itemgetter(0))  # the merge of the sorted indexes: stable, by time
    yield from _read(reader, entries, connmap, start, stop)


def _read(reader, entries: list, connmap: dict, start, stop) -> Iterator[tuple]:
    raw, raw_pos = b"", -1  # the current chunk's bytes, and which chunk they are
    for entry in entries:
        time, chunk_pos, offset = entry
        if start is not None and time < start:
            continue
        if stop is not None and time >= stop:
            return
        if reader.current_chunk[0] != chunk_pos:
            raw = _load_chunk(reader, chunk_pos)
            raw_pos = chunk_pos
        elif raw_pos != chunk_pos:  # loaded before these messages were asked for
            raw, raw_pos = reader.current_chunk[1].getvalue(), chunk_pos
        got = _record(raw, offset)
        if got is None or got[1] != time or got[0] not in connmap:
            yield _as_rosbags(reader.current_chunk[1], offset, connmap, time)
            continue
        yield connmap[got[0]], time, got[2]


def _load_chunk(reader, chunk_pos: int) -> bytes:
    """rosbags' loading of a chunk (its decompressor, its read checks), kept as its current."""
    from rosbags.rosbag1.reader import read_bytes

    reader.current_chunk[1].close()
    chunk = reader.chunks[chunk_pos]
    reader.bio.seek(chunk.datapos)
    raw = chunk.decompressor(read_bytes(reader.bio, chunk.datasize))
    reader.current_chunk = (chunk_pos, BytesIO(raw))
    return raw


def _record(raw: bytes, pos: int) -> tuple[int, int, bytes] | None:
    """(connection id, time, bytes) of the message record at `pos`, past any connection
    records before it; None for a record of any other shape (rosbags then reads it)."""
    n = len(raw)
    while True:
        if pos + 4 > n:
            return None
        start = pos + 4
        end = start + _U32(raw, pos)[0]
        if end + 4 > n:
            return None
        fields = {}
        p = start
        while p < end:
            if p + 4 > end:
                return None
            stop = p + 4 + _U32(raw, p)[0]
            if stop > end:
                return None
            name, sep, value = raw[p + 4 : stop].partition(b"=")
            if not sep or name not in _NAMES:
                return None
            fields[name] = value
            p = stop
        op = fields.get(b"op")
        if op is None or len(op) != 1:
            return None
        size = _U32(raw, end)[0]
        if op[0] == _CONNECTION:
            pos = end + 4 + size
            continue
        conn, time = fields.get(b"conn"), fields.get(b"time")
        if op[0] != _MSGDATA or conn is None or len(conn) != 4 or time is None or len(time) != 8:
            return None
        if end + 4 + size > n:
            return None
        sec, nsec = _TIME(time)
        return _U32(conn)[0], sec * 1_000_000_000 + nsec, raw[end + 4 : end + 4 + size]


_NAMES = frozenset({b"op", b"conn", b"time"})  # a message record's fields; any other: rosbags'


def _as_rosbags(chunk: BytesIO, offset: int, connmap: dict, time: int) -> tuple:
    """The record at `offset` read as rosbags reads it, with its errors."""
    from rosbags.rosbag1.reader import Header, ReaderError, RecordType, read_bytes, read_uint32

    chunk.seek(offset)
    while True:
        header = Header.read(chunk)
        have = header.get_uint8("op")
        if have != RecordType.CONNECTION:
            break
        chunk.seek(read_uint32(chunk), os.SEEK_CUR)
    if have != RecordType.MSGDATA:
        raise ReaderError("Expected to find message data.")
    data = read_bytes(chunk, read_uint32(chunk))
    connection = connmap[header.get_uint32("conn")]
    if time != header.get_time("time"):
        raise AssertionError
    return connection, time, data
