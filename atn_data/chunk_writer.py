"""Batched `mcap.writer.Writer.add_message` for uncompressed chunks: the bytes mcap writes.

A Comma log is 100 Hz, fifteen messages a frame; one `add_message` each (a Message object, a
write into a BytesIO, an index tuple) costs more than the rest of the import. `ChunkWriter`
keeps the open chunk as a list of packed headers and payloads, does the writer's bookkeeping
(chunk times, message index, statistics) a batch at a time and writes each chunk from that list.
It reaches into the writer's private state (`writer._Writer__chunk_builder` & co.), so it is
used only on the mcap versions it was checked against (`CHECKED_MCAP_VERSIONS`: the byte-for-byte
tests in tests/atn_data/test_chunk_writer.py pass there) and only on a writer laid out as
theirs; elsewhere `ChunkWriter.of` gives None and the caller writes one message at a time.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable, Sequence

import mcap
import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer
from zlib_ng import zlib_ng  # the same CRC-32 as zlib's, faster (SIMD)

# Versions of mcap whose Writer this module mirrors, checked by tests/atn_data/test_chunk_writer.py.
CHECKED_MCAP_VERSIONS = frozenset({"1.6.0"})
MCAP_VERSION: str = getattr(mcap, "__version__", "")

# What `ChunkWriter.write_many` writes as a message: bytes, or bytes-like parts.
Payload = bytes | tuple[bytes | memoryview, ...]

_OP_MESSAGE = int(Opcode.MESSAGE)
_NO_TIME = 2**64  # above any log time: the first message's time replaces it
# A Message record: opcode, length of what follows, channel, sequence, log and publish time.
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
# The same header as a numpy record (packed, 31 bytes), for a batch of messages at once.
MESSAGE_HEADER_DTYPE = np.dtype(
    {
        "names": ["op", "length", "channel", "sequence", "log_time", "publish_time"],
        "formats": ["u1", "<u8", "<u2", "<u4", "<u8", "<u8"],
        "offsets": [0, 1, 9, 11, 15, 23],
        "itemsize": _MESSAGE_HEADER.size,
    }
)
_OP_CHUNK = int(Opcode.CHUNK)
# A Chunk record up to its data: opcode, length, start and end time, uncompressed size and CRC,
# compression (the empty string: its length) and the data's length.
_CHUNK_HEADER = struct.Struct("<BQQQQIIQ")


class _Records:
    """A message index's (log time, offset) records as two flat lists: what write_many adds
    makes no tuple per message (nor work for the garbage collector); `append` takes the
    pairs mcap's add_message adds."""

    __slots__ = ("times", "offsets")

    def __init__(self, pairs: Iterable[tuple[int, int]] = ()) -> None:
        self.times: list[int] = []
        self.offsets: list[int] = []
        for pair in pairs:
            self.append(pair)

    def append(self, pair: tuple[int, int]) -> None:
        self.times.append(pair[0])
        self.offsets.append(pair[1])

    def __len__(self) -> int:
        return len(self.times)

    def __iter__(self):
        return zip(self.times, self.offsets, strict=True)


class _PackedMessageIndex(MessageIndex):
    """A MessageIndex record (its `records` a `_Records`) written with one pack of its
    entries (same bytes)."""

    def write(self, stream: RecordBuilder) -> None:
        records = self.records
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(records) * 16)
        packed = np.empty((len(records), 2), dtype="<u8")
        packed[:, 0], packed[:, 1] = records.times, records.offsets
        stream.write(packed.tobytes())
        stream.finish_record()


class _ChunkAccess:
    """The parts of an `mcap.writer.Writer` (1.6) that `add_message` updates; `of` is None for
    a writer laid out otherwise or configured otherwise than uncompressed, data CRCs off."""

    def __init__(self, writer: Writer) -> None:
        self.builder = writer._Writer__chunk_builder  # type: ignore[attr-defined]
        self.chunk_size = writer._Writer__chunk_size  # type: ignore[attr-defined]
        self.stats = writer._Writer__statistics  # type: ignore[attr-defined]
        self.stream = writer._Writer__stream  # type: ignore[attr-defined]
        self.records = writer._Writer__record_builder  # type: ignore[attr-defined]
        self.chunk_indices = writer._Writer__chunk_indices  # type: ignore[attr-defined]
        self.flush = writer._Writer__flush  # type: ignore[attr-defined]
        self.crcs = writer._Writer__enable_crcs  # type: ignore[attr-defined]
        self.index_messages = bool(writer._Writer__index_types & IndexType.MESSAGE)  # type: ignore[attr-defined]
        plain = writer._Writer__compression == CompressionType.NONE  # type: ignore[attr-defined]
        if not plain or writer._Writer__enable_data_crcs or self.builder is None:  # type: ignore[attr-defined]
            raise AttributeError("a chunk written otherwise than ChunkWriter's")

    @classmethod
    def of(cls, writer: Writer) -> _ChunkAccess | None:
        try:
            access = cls(writer)
            cb = access.builder
            cb.record_writer._buffer.tell  # noqa: B018 - present, or AttributeError
            cb.message_indices, cb.num_messages, cb.message_start_time, cb.message_end_time  # noqa: B018
            access.stats.message_count, access.stats.channel_message_counts  # noqa: B018
            access.stats.chunk_count, access.records.count  # noqa: B018
        except AttributeError:
            return None
        return access

    def write_chunk(self, data: bytes) -> None:
        """`Writer.__finalize_chunk` (mcap 1.6) of an uncompressed chunk whose records are
        `data`: the same Chunk, MessageIndex and ChunkIndex records, the chunk's bytes written
        to the file from `data` itself (not copied into a record builder first)."""
        cb, records = self.builder, self.records
        if cb.num_messages == 0:
            return
        self.stats.chunk_count += 1
        size = len(data)
        crc = zlib_ng.crc32(data) if self.crcs else 0
        self.flush()
        start = self.stream.tell()
        header = _CHUNK_HEADER.pack(
            _OP_CHUNK, size + 40, cb.message_start_time, cb.message_end_time, size, crc, 0, size
        )
        self.stream.write(header)
        self.stream.write(data)
        index = ChunkIndex(
            message_start_time=cb.message_start_time,
            message_end_time=cb.message_end_time,
            chunk_start_offset=start,
            chunk_length=len(header) + size,
            message_index_offsets={},
            message_index_length=0,
            compression="",
            compressed_size=size,
            uncompressed_size=size,
        )
        index_start = self.stream.tell()
        if self.index_messages:
            for channel, message_index in cb.message_indices.items():
                index.message_index_offsets[channel] = index_start + records.count
                message_index.write(records)
        index.message_index_length = records.count
        self.flush()
        self.chunk_indices.append(index)
        cb.reset()

    def open_chunk(self) -> tuple[int, int, int]:
        """(messages, first time, last time) of the chunk being built, as add_message keeps
        them (its first time is that of its first message until a smaller one comes)."""
        cb = self.builder
        first = cb.message_start_time if cb.num_messages else _NO_TIME
        return cb.num_messages, first, cb.message_end_time

    def close_chunk(self, count: int, first: int, last: int) -> None:
        """Store the chunk's state in the builder and its new messages in the statistics."""
        cb, stats = self.builder, self.stats
        added = count - cb.num_messages
        if added == 0:
            return
        cb.num_messages, cb.message_start_time, cb.message_end_time = count, first, last
        if stats.message_count == 0:
            stats.message_start_time = first
        else:
            stats.message_start_time = min(first, stats.message_start_time)
        stats.message_end_time = max(last, stats.message_end_time)
        stats.message_count += added


class ChunkWriter:
    """`add_message` of many messages into an uncompressed, chunked `Writer`, the bytes it
    writes; `spill` before anything else writes into the open chunk (the writer's own
    add_message, register_schema, register_channel), `close` just before `Writer.finish`
    (where mcap writes its open chunk: after the metadata added while it was open)."""

    def __init__(self, access: _ChunkAccess) -> None:
        self._fast = access
        self._open: list[bytes | memoryview] = []  # the open chunk's records, held here
        self._open_size = 0
        self._owned = 0  # the first held parts that are bytes (no caller's memory): copied

    @classmethod
    def of(cls, writer: Writer) -> ChunkWriter | None:
        """A ChunkWriter for `writer`, or None where its mcap is not one this was checked
        against, or the writer is not laid out or configured as one of those."""
        if MCAP_VERSION not in CHECKED_MCAP_VERSIONS:
            return None
        access = _ChunkAccess.of(writer)
        return None if access is None else cls(access)

    def write_many(
        self,
        messages: Iterable[tuple[str, int, Payload]],
        channels: dict[str, int],
        sequence: dict[str, int],
        register: Callable[[str], object],
    ) -> dict[str, int]:
        """Write (topic, integer log time ns, payload) messages in order, each with log and
        publish time t on `channels[topic]` with sequence number `sequence[topic]` (advanced
        here); `register(topic)` adds a topic met first here to `channels` and `sequence`
        (with the writer's register_channel). Returns how many messages of each topic it wrote.

        A payload is bytes, or a tuple of bytes-like parts (`atn_data.protobuf.image_parts`:
        a frame's bytes are then copied once, into the chunk); a memoryview part is copied
        before this returns unless its chunk was written by then, so its memory may change
        after. Each message is one packed header and its payload, kept in a list for the open
        chunk and joined once when the chunk ends, where add_message would end it."""
        fast = self._fast
        cb, chunk_size = fast.builder, fast.chunk_size
        indices = cb.message_indices
        pack = _MESSAGE_HEADER.pack
        # topic -> [channel, its next sequence number, append to its index in the open chunk]
        state: dict[str, list] = {}
        parts = self._open
        pos = self._open_size + self._take_builder_records()
        add, extend = parts.append, parts.extend
        count, lo, hi = fast.open_chunk()
        for topic, t, payload in messages:
            s = state.get(topic)
            if s is None:
                if topic not in channels:  # registered where add_message would: it may end a chunk
                    fast.close_chunk(count, lo, hi)
                    self.spill()
                    register(topic)
                    pos = self._take_builder_records()
                    count, lo, hi = fast.open_chunk()
                    for other in state.values():
                        other[2] = None  # mcap may have ended the chunk: new indices
                s = state[topic] = [channels[topic], sequence[topic], None]
            seq = s[1]
            s[1] = seq + 1
            if type(payload) is tuple:  # in parts, each of byte-wide items
                n = sum(map(len, payload))
                add(pack(_OP_MESSAGE, n + 22, s[0], seq, t, t))
                extend(payload)
            else:
                n = len(payload)
                add(pack(_OP_MESSAGE, n + 22, s[0], seq, t, t))
                add(payload)
            index_add = s[2]
            if index_add is None:
                index_add = s[2] = self._index_adders(indices, s[0])
            index_add[0](t)
            index_add[1](pos)
            count += 1
            if t < lo:
                lo = t
            if t > hi:
                hi = t
            pos += n + 31
            if pos > chunk_size:
                pos = 0
                count, lo, hi = self._cut_chunk(count, lo, hi)
                for other in state.values():
                    other[2] = None
        self._hold_open(pos, count, lo, hi)
        written = {}
        for topic, s in state.items():
            written[topic] = k = s[1] - sequence[topic]
            sequence[topic] = s[1]
            fast.stats.channel_message_counts[s[0]] += k
        return written

    def write_batch(
        self,
        topics: Sequence[str],
        topic_of: np.ndarray,
        times: np.ndarray,
        lengths: np.ndarray,
        assemble: Callable[[np.ndarray], list[bytes | memoryview]],
        channels: dict[str, int],
        sequence: dict[str, int],
    ) -> dict[str, int]:
        """`write_many` of messages given as columns, every topic registered: message i on
        `topics[topic_of[i]]` at log and publish time `times[i]` (int64 ns) with a payload of
        `lengths[i]` bytes. `assemble(headers)` gets the messages' packed record headers (a
        `MESSAGE_HEADER_DTYPE` array, channel and sequence numbers filled in) and returns the
        records as parts: header i then payload i, for each i in order. Header, index and
        chunk bookkeeping is done a column at a time, and the chunks cut from those parts where
        `write_many` would end them: the same bytes, without a Python step per message."""
        m = len(times)
        if m == 0:
            return {}
        fast = self._fast
        cb, chunk_size = fast.builder, fast.chunk_size
        topic_of = np.asarray(topic_of, dtype=np.intp)
        times = np.asarray(times, dtype=np.int64)
        lengths = np.asarray(lengths, dtype=np.int64)
        members = [np.flatnonzero(topic_of == k) for k in range(len(topics))]
        # a topic with messages must be registered (KeyError): write_many would register it
        ids = [channels[t] if len(idx) else 0 for t, idx in zip(topics, members, strict=True)]
        seq = np.empty(m, dtype=np.int64)
        for k, idx in enumerate(members):
            seq[idx] = sequence[topics[k]] + np.arange(len(idx))
        headers = np.empty(m, dtype=MESSAGE_HEADER_DTYPE)
        headers["op"] = _OP_MESSAGE
        headers["length"] = lengths + 22
        headers["channel"] = np.asarray(ids, dtype=np.uint16)[topic_of]
        headers["sequence"] = seq
        headers["log_time"] = times
        headers["publish_time"] = times
        batch = _Parts(assemble(headers))
        ends = np.cumsum(lengths + _MESSAGE_HEADER.size)
        if batch.size != int(ends[-1]):
            raise ValueError(f"assembled {batch.size} bytes for records of {int(ends[-1])}")
        parts = self._open
        pos = self._open_size + self._take_builder_records()
        count, lo, hi = fast.open_chunk()
        first, base = 0, 0
        while first < m:
            # the message that ends the chunk: the first whose end passes chunk_size
            last = max(int(np.searchsorted(ends, chunk_size - pos + base, side="right")), first)
            stop = min(last + 1, m)
            starts = ends[first:stop] - lengths[first:stop] - _MESSAGE_HEADER.size
            seg_times = times[first:stop]
            seg_topics = topic_of[first:stop]
            self._index_batch(cb.message_indices, ids, seg_topics, seg_times, pos + starts - base)
            count += stop - first
            lo, hi = min(lo, int(seg_times.min())), max(hi, int(seg_times.max()))
            parts.extend(batch.take(int(ends[stop - 1]) - base))
            pos += int(ends[stop - 1]) - base
            base, first = int(ends[stop - 1]), stop
            if pos > chunk_size:
                pos = 0
                count, lo, hi = self._cut_chunk(count, lo, hi)
        self._hold_open(pos, count, lo, hi)
        written = {}
        for k, idx in enumerate(members):
            if len(idx):
                written[topics[k]] = len(idx)
                sequence[topics[k]] += len(idx)
                fast.stats.channel_message_counts[ids[k]] += len(idx)
        return written

    def _cut_chunk(self, count: int, lo: int, hi: int) -> tuple[int, int, int]:
        """End the open chunk with the records held for it and open the next: its count and
        time bounds to fill."""
        fast = self._fast
        fast.close_chunk(count, lo, hi)
        fast.write_chunk(b"".join(self._open))
        self._clear()
        return fast.open_chunk()

    def _hold_open(self, pos: int, count: int, lo: int, hi: int) -> None:
        """Leave the open chunk's records held here, `pos` bytes of them, for the next write."""
        self._fast.close_chunk(count, lo, hi)
        self._open_size = pos
        # views of the caller's memory still held: copied now, as the caller may reuse it;
        # parts held since an earlier batch were copied then (not walked again: a chunk holds
        # thousands of small parts and a pass-through import holds it for hundreds of batches)
        held = self._open
        for i in range(self._owned, len(held)):
            if type(held[i]) is memoryview:
                held[i] = bytes(held[i])
        self._owned = len(held)

    @classmethod
    def _index_batch(
        cls, indices: dict[int, MessageIndex], ids: list[int], topic_of, times, offsets
    ) -> None:
        """Add a chunk's messages to its per-channel indices, the channels that are new to it
        in the order of their first message (the order mcap writes the indices in)."""
        present = np.unique(topic_of, return_index=True)
        for k in present[0][np.argsort(present[1])].tolist():
            mask = topic_of == k
            records = cls._index_records(indices, ids[k])
            records.times.extend(times[mask].tolist())
            records.offsets.extend(offsets[mask].tolist())

    def spill(self) -> None:
        """Hand the records held for the open chunk to the writer's chunk builder, before
        anything else writes into it."""
        if self._open:
            self._fast.builder.record_writer.write(b"".join(self._open))
            self._clear()

    def close(self) -> None:
        """Write the open chunk, if its records are held here; then `Writer.finish` may go on."""
        if self._open:
            self._fast.write_chunk(b"".join(self._open))
            self._clear()

    def _clear(self) -> None:
        self._open.clear()
        self._open_size = 0
        self._owned = 0

    @staticmethod
    def _index_adders(indices: dict[int, MessageIndex], channel: int) -> tuple:
        """Appends to the time and offset lists of `channel`'s index in the open chunk; one
        mcap made (an add_message before) is made a `_PackedMessageIndex` with its records."""
        records = ChunkWriter._index_records(indices, channel)
        return records.times.append, records.offsets.append

    @staticmethod
    def _index_records(indices: dict[int, MessageIndex], channel: int) -> _Records:
        """The records of `channel`'s index in the open chunk, made a `_PackedMessageIndex`'s
        (with the records mcap put in it) if it was not one."""
        index = indices.get(channel)
        if not isinstance(index, _PackedMessageIndex):
            records = _Records(index.records if index is not None else ())
            index = indices[channel] = _PackedMessageIndex(channel_id=channel, records=records)
        return index.records

    def _take_builder_records(self) -> int:
        """Move the records mcap put in the open chunk (channels, schemas, add_message's
        messages) to the end of the held records, where write_many goes on; their size."""
        records = self._fast.builder.record_writer
        if not records.count:
            return 0
        data = records.end()
        self._open.append(data)
        return len(data)


class _Parts:
    """A batch's parts, taken from the front a number of bytes at a time (a part cut where
    a chunk ends: the rest stays for the next)."""

    def __init__(self, parts: list[bytes | memoryview]) -> None:
        self._parts = parts
        self._lens = np.fromiter(map(len, parts), dtype=np.int64, count=len(parts))
        self._ends = np.cumsum(self._lens)
        self.size = int(self._ends[-1]) if len(parts) else 0
        self._next = 0  # first part not yet taken
        self._done = 0  # bytes taken

    def take(self, n: int) -> list[bytes | memoryview]:
        """The next `n` bytes, as parts."""
        end = self._done + n
        j = int(np.searchsorted(self._ends, end, side="left"))  # the part holding byte end-1
        out = self._parts[self._next : j]
        if j < len(self._parts):
            if int(self._ends[j]) == end:
                out.append(self._parts[j])
                j += 1
            else:
                view = memoryview(self._parts[j])
                cut = len(view) - (int(self._ends[j]) - end)
                out.append(view[:cut])
                self._parts[j] = view[cut:]
        self._next, self._done = j, end
        return out
