"""`ChunkWriter` writes the bytes mcap's own `Writer.add_message` writes, and stands aside (the
caller writes one message at a time) on an mcap it was not checked against."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

import atn_data.chunk_writer as chunk_writer
from atn_data.chunk_writer import ChunkWriter
from atn_data.layout import (
    CAMERA_FRONT,
    CONTROLS,
    KINEMATICS,
    STEERING,
    RecordingWriter,
    controls_payloads,
    kinematics_payloads,
    steering_payloads,
)
from atn_data.protobuf import image_parts
from atn_data.reader import RecordingReader
from tests.fixtures.message_logs import T0, jittery_log


class _File:
    """A writer as RecordingWriter makes it, and its channels registered when first met."""

    def __init__(self, chunk_size: int) -> None:
        self.buf = io.BytesIO()
        self.writer = Writer(self.buf, chunk_size=chunk_size, compression=CompressionType.NONE)
        self.writer.start(profile="atn-data", library="test")
        self.channels: dict[str, int] = {}
        self.sequence: dict[str, int] = {}

    def register(self, topic: str) -> int:
        schema = self.writer.register_schema(topic + ".schema", "jsonschema", b"{}")
        self.channels[topic] = self.writer.register_channel(topic, "json", schema)
        self.sequence[topic] = 0
        return self.channels[topic]

    def add(self, topic: str, t: int, payload: bytes) -> None:
        """One message through mcap's own add_message."""
        channel = self.channels.get(topic)
        if channel is None:
            channel = self.register(topic)
        seq = self.sequence[topic]
        self.writer.add_message(channel, log_time=t, data=payload, publish_time=t, sequence=seq)
        self.sequence[topic] = seq + 1

    def finish(self, fast: ChunkWriter | None = None) -> bytes:
        """Metadata while a chunk is open (it goes before that chunk), then the end."""
        self.writer.add_metadata("atn_data.provenance", {"clip_id": "c"})
        if fast is not None:
            fast.close()
        self.writer.finish()
        return self.buf.getvalue()


def _stock(msgs, chunk_size: int) -> bytes:
    f = _File(chunk_size)
    for m in msgs:
        f.add(*m)
    return f.finish()


def _parted(batch):
    """The batch with each frame's payload as `image_parts` gives it: views of one buffer."""
    out = []
    for topic, t, p in batch:
        if topic == CAMERA_FRONT:
            view = memoryview(bytearray(p))
            p = (b"", view[:7], view[7:])
        out.append((topic, t, p))
    return out


@pytest.mark.parametrize("chunk_size", [1, 700, 5000, 4 * 1024 * 1024])
def test_chunk_writer_writes_what_mcaps_writer_writes(chunk_size):
    """The same messages through mcap.writer.Writer.add_message and through ChunkWriter, in
    batches, with stock add_message calls (and a channel registered by one) between them."""
    msgs = jittery_log(600, 4)
    want = _stock(msgs, chunk_size)
    f = _File(chunk_size)
    fast = ChunkWriter.of(f.writer)
    assert fast is not None
    written: dict[str, int] = {}

    def many(batch):
        for topic, n in fast.write_many(batch, f.channels, f.sequence, f.register).items():
            written[topic] = written.get(topic, 0) + n

    many(msgs[:1])
    many([])
    many(_parted(msgs[1:300]))
    fast.spill()
    for m in msgs[300:900]:  # the image topic's channel is registered by add here
        f.add(*m)
    many(_parted(msgs[900:1500]))
    fast.spill()
    f.add(*msgs[1500])
    many(_parted(msgs[1501:]))
    assert f.finish(fast) == want
    batched = msgs[:300] + msgs[900:1500] + msgs[1501:]
    assert written == {t: sum(1 for m in batched if m[0] == t) for t in written}


def _columns(batch):
    """A batch as `write_batch` takes it: topics, per-message columns, and an assemble that
    lays each header before its payload, the payload in two views of one buffer."""
    topics = sorted({m[0] for m in batch}, reverse=True)
    topic_of = np.array([topics.index(m[0]) for m in batch], dtype=np.int64)
    times = np.array([m[1] for m in batch], dtype=np.int64)
    lengths = np.array([len(m[2]) for m in batch], dtype=np.int64)

    def assemble(headers):
        assert headers.dtype == chunk_writer.MESSAGE_HEADER_DTYPE
        parts = []
        for header, (_topic, _t, payload) in zip(
            headers.view(f"V{headers.dtype.itemsize}").tolist(), batch, strict=True
        ):
            view = memoryview(bytearray(payload))
            parts += [header, view[:3], view[3:]]
        return parts

    return topics, topic_of, times, lengths, assemble


@pytest.mark.parametrize("chunk_size", [1, 700, 5000, 4 * 1024 * 1024])
def test_write_batch_writes_what_mcaps_writer_writes(chunk_size):
    """Batches as columns, between write_many batches and stock add_message calls, give the
    bytes of add_message alone; a batch with a topic not registered is refused whole."""
    msgs = jittery_log(600, 4)
    want = _stock(msgs, chunk_size)
    f = _File(chunk_size)
    fast = ChunkWriter.of(f.writer)
    topics_seen: set[str] = set()
    k = 0
    while len(topics_seen) < len({m[0] for m in msgs}):  # every channel registered by add
        f.add(*msgs[k])
        topics_seen.add(msgs[k][0])
        k += 1
    with pytest.raises(KeyError):
        fast.write_batch(*_columns([("/not/registered", T0, b"{}")]), {}, {})
    a, b, c = k + 400, k + 500, k + 900
    written = fast.write_batch(*_columns(msgs[k:a]), f.channels, f.sequence)
    assert written == {t: sum(1 for m in msgs[k:a] if m[0] == t) for t in topics_seen}
    fast.write_many(_parted(msgs[a:b]), f.channels, f.sequence, f.register)
    assert fast.write_batch(*_columns([]), f.channels, f.sequence) == {}
    fast.write_batch(*_columns(msgs[b:c]), f.channels, f.sequence)
    fast.spill()
    f.add(*msgs[c])
    fast.write_batch(*_columns(msgs[c + 1 :]), f.channels, f.sequence)
    assert len(msgs) > c + 100
    assert f.finish(fast) == want


def test_write_batch_refuses_parts_of_another_size():
    msgs = jittery_log(20, 4)
    f = _File(5000)
    for m in msgs:
        f.add(*m)
    fast = ChunkWriter.of(f.writer)
    topics, topic_of, times, lengths, assemble = _columns(msgs)
    with pytest.raises(ValueError, match="assembled"):
        fast.write_batch(topics, topic_of, times, lengths + 1, assemble, f.channels, f.sequence)


def test_chunk_writer_alone_is_the_same_bytes_and_reads_back():
    msgs = jittery_log(400, 5)
    want = _stock(msgs, 5000)
    f = _File(5000)
    fast = ChunkWriter.of(f.writer)
    fast.write_many(_parted(msgs), f.channels, f.sequence, f.register)
    got = f.finish(fast)
    assert got == want
    reader = make_reader(io.BytesIO(got))
    read = [
        (c.topic, m.log_time, m.data) for _s, c, m in reader.iter_messages(log_time_order=False)
    ]
    assert read == msgs


def test_a_writer_configured_otherwise_gets_no_chunk_writer():
    for kwargs in ({"compression": CompressionType.ZSTD}, {"use_chunking": False}):
        w = Writer(io.BytesIO(), **kwargs)
        w.start()
        assert ChunkWriter.of(w) is None


def _recording(n: int, seed: int) -> list[tuple[str, int, object]]:
    """A Comma-like log as the importer writes it: 100 Hz JSON rows and a 20 Hz camera, frames
    as `image_parts` views of one buffer."""
    rng = np.random.default_rng(seed)
    times = [T0 + i * 10_000_000 for i in range(n)]
    angles = rng.normal(0, 20, n).tolist()
    steer = steering_payloads(angles, "steering_wheel")
    kin = kinematics_payloads(n, speed_mps=rng.uniform(0, 30, n), accel_mps2=None)
    ctl = controls_payloads(n, throttle=rng.uniform(0, 1, n), brake=None)
    frames = memoryview(bytearray(rng.bytes(n * 400)))
    out = []
    for i, t in enumerate(times):
        if i % 5 == 0:
            frame = frames[i * 400 : i * 400 + 100 + i]
            out.append((CAMERA_FRONT, t, image_parts(t, frame, "jpeg", "front")))
        out += [(STEERING, t, steer[i]), (KINEMATICS, t, kin[i]), (CONTROLS, t, ctl[i])]
    return out


@pytest.mark.parametrize("version", ["1.7.0", "1.5.2", "2.0.0", ""])
def test_an_unchecked_mcap_falls_back_to_its_own_writer(tmp_path, monkeypatch, version):
    """On an mcap version the batched path was not checked against, RecordingWriter writes each
    message with mcap's add_message: a valid file, each message read back as written."""
    msgs = _recording(300, seed=6)
    with RecordingWriter(tmp_path / "fast.mcap", chunk_size=5000) as w:
        assert w._chunks is not None
        w.write_many(msgs)
    monkeypatch.setattr(chunk_writer, "MCAP_VERSION", version)
    with RecordingWriter(tmp_path / "stock.mcap", chunk_size=5000) as w:
        assert w._chunks is None and ChunkWriter.of(w._writer) is None
        w.write_many(msgs)
        counts = dict(w.counts)
    joined = [(topic, t, b"".join(p) if type(p) is tuple else p) for topic, t, p in msgs]
    assert counts == {t: sum(1 for m in msgs if m[0] == t) for t in counts}
    with open(tmp_path / "stock.mcap", "rb") as f:
        read = [(c.topic, m.log_time, m.data) for _s, c, m in make_reader(f).iter_messages()]
    assert sorted(read) == sorted(joined)
    with RecordingReader(tmp_path / "stock.mcap") as rec:
        frames = [(m.log_time_ns, m.value.data) for m in rec.messages([CAMERA_FRONT])]
        steering = [m.value["angle_deg"] for m in rec.messages([STEERING])]
    assert frames == [(t, bytes(p[1])) for topic, t, p in msgs if topic == CAMERA_FRONT]
    assert steering == [json.loads(p)["angle_deg"] for topic, _t, p in msgs if topic == STEERING]
    assert (tmp_path / "stock.mcap").read_bytes() == (tmp_path / "fast.mcap").read_bytes()


def _write_mixed(path, msgs) -> dict[str, int]:
    """`write_raw` and the typed writes (held for a batch), `write_many` and metadata between
    them, as importers mix them; the writer's counts."""
    joined = [(topic, t, b"".join(p) if type(p) is tuple else p) for topic, t, p in msgs]
    with RecordingWriter(path, chunk_size=5000) as w:
        for m in joined[:500]:
            w.write_raw(*m)
        w.add_metadata("note", {"k": "v"})
        w.write_many(msgs[500:700])
        for m in joined[700:]:
            w.write_raw(*m)
        w.steering(T0 + 10**10, 1.5, "road_wheel")
        w.kinematics(T0 + 10**10, speed_mps=3.0)
        w.controls(T0 + 10**10, throttle=0.5, brake=None)
        return dict(w.counts)


def test_write_raw_held_for_a_batch_writes_one_add_message_each(tmp_path, monkeypatch):
    """Messages `write_raw` holds for `ChunkWriter.write_many` come out as the bytes mcap's own
    add_message writes one call at a time, in the calls' order, counted as they were given."""
    msgs = _recording(900, seed=7)
    fast = _write_mixed(tmp_path / "fast.mcap", msgs)
    monkeypatch.setattr(chunk_writer, "MCAP_VERSION", "")
    stock = _write_mixed(tmp_path / "stock.mcap", msgs)
    assert fast == stock
    assert fast[STEERING] == sum(1 for m in msgs if m[0] == STEERING) + 1
    assert (tmp_path / "stock.mcap").read_bytes() == (tmp_path / "fast.mcap").read_bytes()


def test_write_raw_refuses_an_unknown_topic_when_called(tmp_path):
    """A held message's topic is checked when it is given, not when its batch is written."""
    with pytest.raises(KeyError), RecordingWriter(tmp_path / "x.mcap") as w:
        w.write_raw(STEERING, T0, b'{"angle_deg":1}')
        w.write_raw("/no/such/topic", T0, b"{}")
    assert not (tmp_path / "x.mcap").exists()
