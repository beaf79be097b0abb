"""RecordingWriter's batched path: `write_many` and the column-at-a-time payloads give the
same bytes as one `write_raw`, `steering`, `kinematics` or `controls` call per message."""

from __future__ import annotations

import math

import numpy as np
import pytest

from atn_data.chunk_writer import ChunkWriter
from atn_data.layout import (
    CAMERA_FRONT,
    CONTROLS,
    CONTROLS_TEMPLATE,
    KINEMATICS,
    KINEMATICS_TEMPLATE,
    STEERING,
    Provenance,
    RecordingWriter,
    controls_payloads,
    kinematics_payloads,
    number_bytes,
    source_digest,
    steering_payloads,
    steering_template,
)
from atn_data.protobuf import encode_image, image_parts
from atn_data.reader import RecordingReader
from tests.fixtures.message_logs import T0, jittery_log

ODD = [0.0, -0.0, 1.5, -27.25, 1e-300, 1e300, 3, None, math.nan, math.inf, -math.inf, 0.1 + 0.2]


def _write(path, chunk_size: int, batches: list[list], one_by_one_first: int = 0) -> bytes:
    with RecordingWriter(path, chunk_size=chunk_size) as w:
        for i, batch in enumerate(batches):
            if i < one_by_one_first:
                for m in batch:
                    w.write_raw(*m)
            else:
                w.write_many(batch)
        w.add_provenance(Provenance(source_format="comma", clip_id="c"))
        counts = dict(w.counts)
    return path.read_bytes(), counts


@pytest.mark.parametrize("chunk_size", [1, 700, 5000, 4 * 1024 * 1024])
def test_write_many_is_write_raw_byte_for_byte(tmp_path, chunk_size):
    msgs = jittery_log(600)
    want, want_counts = _write(tmp_path / "a.mcap", chunk_size, [msgs], one_by_one_first=1)
    batches = [msgs[:1], msgs[1:400], [], msgs[400:1700], msgs[1700:]]
    got, got_counts = _write(tmp_path / "b.mcap", chunk_size, batches)
    assert got == want and got_counts == want_counts
    mixed, _ = _write(tmp_path / "c.mcap", chunk_size, batches, one_by_one_first=2)
    assert mixed == want  # write_raw then write_many within one chunk
    with RecordingReader(tmp_path / "b.mcap", require_camera=False) as rec:
        got_times = [m.log_time_ns for m in rec.messages([STEERING])]
    assert got_times == sorted(t for topic, t, _ in msgs if topic == STEERING)


@pytest.mark.parametrize("chunk_size", [1, 700, 5000, 4 * 1024 * 1024])
def test_write_raw_between_batches_is_the_same_bytes(tmp_path, chunk_size):
    """write_many holds the open chunk's records itself: a write_raw after it (and a batch
    after that, and a channel registered by write_raw) still lands in order."""
    msgs = jittery_log(600, 2)
    want, want_counts = _write(tmp_path / "a.mcap", chunk_size, [msgs], one_by_one_first=1)
    with RecordingWriter(tmp_path / "b.mcap", chunk_size=chunk_size) as w:
        w.write_many(msgs[:300])
        for m in msgs[300:900]:  # the image topic's channel is registered here
            w.write_raw(*m)
        w.write_many(msgs[900:1500])
        w.write_raw(*msgs[1500])
        w.write_many(msgs[1501:])
        w.add_provenance(Provenance(source_format="comma", clip_id="c"))
        got_counts = dict(w.counts)
    assert (tmp_path / "b.mcap").read_bytes() == want and got_counts == want_counts


def test_write_many_without_the_mcap_internals_writes_one_by_one(tmp_path, monkeypatch):
    msgs = jittery_log(200, 1)
    want, _ = _write(tmp_path / "a.mcap", 2000, [msgs])
    monkeypatch.setattr(ChunkWriter, "of", classmethod(lambda cls, w: None))
    got, _ = _write(tmp_path / "b.mcap", 2000, [msgs])
    assert got == want


def test_column_payloads_are_the_per_message_bytes(tmp_path):
    n = len(ODD)
    rev = ODD[::-1]
    with RecordingWriter(tmp_path / "one.mcap") as w:
        for i in range(n):
            t = T0 + i
            w.steering(t, ODD[i], "road_wheel")
            w.kinematics(t, speed_mps=ODD[i], accel_mps2=rev[i], curb_distance_m=ODD[i])
            w.controls(t, throttle=rev[i], brake=None)
    steer = steering_payloads(ODD, "road_wheel")
    kin = kinematics_payloads(
        n, speed_mps=ODD, accel_mps2=np.array(rev, float), curb_distance_m=ODD
    )
    ctl = controls_payloads(n, throttle=rev)
    batch = []
    for i in range(n):
        t = T0 + i
        batch += [(STEERING, t, steer[i]), (KINEMATICS, t, kin[i]), (CONTROLS, t, ctl[i])]
    with RecordingWriter(tmp_path / "many.mcap") as w:
        w.write_many(batch)
    assert (tmp_path / "many.mcap").read_bytes() == (tmp_path / "one.mcap").read_bytes()


def test_number_bytes_and_templates_make_the_column_payloads():
    """Texts of distinct values formatted once (-0.0 kept apart from 0.0, NaN and inf null)
    fill the templates to the bytes of the column payloads."""
    values = np.array([*ODD, -0.0, 0.0, -0.0, math.inf, -math.inf, 1e-300, 1e300, 0.1])
    n = len(values)
    texts, lengths = number_bytes(values, n)
    assert texts.tolist() == [p.encode() for p in _num_texts_of(values)]
    assert lengths.tolist() == [len(t) for t in texts.tolist()]
    nulls, null_lengths = number_bytes(None, 3)
    assert nulls.tolist() == [b"null"] * 3 and null_lengths.tolist() == [4] * 3
    template, fixed = steering_template("road_wheel")
    assert [template % (t,) for t in texts] == steering_payloads(values, "road_wheel")
    assert [len(template % (t,)) - fixed for t in texts] == lengths.tolist()
    kin = kinematics_payloads(n, speed_mps=values, yaw_rate_dps=values[::-1])
    rows = [(a, b"null", b"null", b"null", e) for a, e in zip(texts, texts[::-1], strict=True)]
    assert [KINEMATICS_TEMPLATE[0] % row for row in rows] == kin
    assert [CONTROLS_TEMPLATE[0] % (t, b"null") for t in texts] == controls_payloads(
        n, throttle=values
    )
    with pytest.raises(ValueError, match="expected 2"):
        number_bytes([1.0], 2)
    with pytest.raises(ValueError, match="frame"):
        steering_template("wheel")


def _num_texts_of(values):
    """`_num` of each, the one-row way: the reference for `number_bytes`."""
    from atn_data.layout import _num

    return [_num(v) for v in values.tolist()]


def test_column_payloads_refuse_what_the_methods_refuse():
    with pytest.raises(ValueError, match="frame"):
        steering_payloads([1.0], "wheel")
    with pytest.raises(ValueError, match="expected 2"):
        kinematics_payloads(2, speed_mps=[1.0])


def test_source_digest_reads_new_and_old_provenance():
    assert source_digest({"name": "a", "blake3": "ab"}) == ("blake3", "ab")
    assert source_digest({"name": "a", "sha256": "cd"}) == ("sha256", "cd")
    assert source_digest({"name": "a"}) is None


@pytest.mark.parametrize("fast", [True, False], ids=["batched", "one-by-one"])
@pytest.mark.parametrize("chunk_size", [700, 4 * 1024 * 1024])
def test_write_many_takes_payloads_in_parts(tmp_path, monkeypatch, fast, chunk_size):
    """A payload given as parts (`image_parts`: views of memory the caller reuses once
    write_many returns) is written as its joined bytes."""
    msgs = jittery_log(300, 3)
    want, _ = _write(tmp_path / "a.mcap", chunk_size, [msgs[:500], msgs[500:]])
    if not fast:
        monkeypatch.setattr(ChunkWriter, "of", classmethod(lambda cls, w: None))
    memory = bytearray(b"".join(p for _, _, p in msgs))
    with RecordingWriter(tmp_path / "b.mcap", chunk_size=chunk_size) as w:
        for batch in (msgs[:500], msgs[500:]):
            start = sum(len(p) for _, _, p in msgs[: msgs.index(batch[0])])
            parted, pos = [], start
            for topic, t, p in batch:
                view = memoryview(memory)[pos : pos + len(p)]
                parted.append((topic, t, (b"", view[:7], view[7:]) if topic == CAMERA_FRONT else p))
                pos += len(p)
            w.write_many(parted)
            memory[start:pos] = bytes(pos - start)  # the caller's memory reused
        w.add_provenance(Provenance(source_format="comma", clip_id="c"))
    assert (tmp_path / "b.mcap").read_bytes() == want
    t, frame = T0 + 123_456_789, b"\xff\xd8" * 50
    assert b"".join(image_parts(t, memoryview(frame), "jpeg", "front")) == (
        encode_image(t, frame, "jpeg", "front")
    )


def test_the_row_methods_write_what_json_dumps_writes(tmp_path):
    """Each row method's payload is json.dumps of its fields (non-finite and missing: null),
    numpy scalars and integers as floats."""
    import json

    values = [*ODD, np.float32(0.1), np.float64(-2.5), np.int64(7), True]
    with RecordingWriter(tmp_path / "rows.mcap") as w:
        for i, v in enumerate(values):
            w.steering(T0 + i, v, "steering_wheel" if i % 2 else "road_wheel")
            w.kinematics(T0 + i, speed_mps=v, yaw_rate_dps=values[-1 - i])
            w.controls(T0 + i, throttle=None, brake=v)

    def num(v):
        return None if v is None or not math.isfinite(float(v)) else float(v)

    want = []
    for i, v in enumerate(values):
        frame = "steering_wheel" if i % 2 else "road_wheel"
        kin = dict.fromkeys(("speed_mps", "accel_mps2", "heading_deg", "curb_distance_m"))
        kin.update(speed_mps=num(v), yaw_rate_dps=num(values[-1 - i]))
        want += [
            {"angle_deg": num(v), "frame": frame},
            kin,
            {"throttle": None, "brake": num(v)},
        ]
    from mcap.reader import make_reader

    with open(tmp_path / "rows.mcap", "rb") as f:
        got = [m.data for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert got == [json.dumps(d, separators=(",", ":")).encode() for d in want]
