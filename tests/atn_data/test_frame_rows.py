"""FrameRows writes the bytes the typed one-row writes give, a block at a time."""

from __future__ import annotations

import numpy as np
import pytest

from atn_data import chunk_writer
from atn_data.frame_rows import BLOCK_ROWS, FrameRows
from atn_data.layout import CAMERA_FRONT, RecordingWriter
from atn_data.reader import RecordingReader

T0 = 1_619_181_212_345_000_000


def _rows(n: int, seed: int) -> list[tuple]:
    """Rows as a tub gives them: mostly steered, some not (the autopilot's), speeds and
    throttles missing or odd (negative zero, huge, infinite), a PNG among the JPEGs."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        t = T0 + i * 50_000_000 + int(rng.integers(0, 1000))
        fmt = "png" if i % 97 == 3 else "jpeg"
        data = (b"\x89PNG" if fmt == "png" else b"\xff\xd8") + rng.bytes(int(rng.integers(0, 900)))
        steer = None if i % 7 == 0 else float(rng.normal(0, 15))
        speed = [None, -0.0, 1e300, float("inf"), float(rng.uniform(0, 9))][i % 5]
        throttle = None if i % 11 == 0 else float(rng.uniform(-1, 1))
        rows.append((t, data, fmt, steer, speed, throttle, None if i % 2 else 0.25))
    return rows


def _one_by_one(path, rows) -> dict[str, int]:
    with RecordingWriter(path, chunk_size=20_000) as w:
        for t, data, fmt, steer, speed, throttle, brake in rows:
            w.image(CAMERA_FRONT, t, data, fmt)
            if steer is not None:
                w.steering(t, steer, "road_wheel")
            w.kinematics(t, speed_mps=speed)
            w.controls(t, throttle=throttle, brake=brake)
        w.add_metadata("after", {"k": "v"})
        return dict(w.counts)


def _in_blocks(path, rows) -> dict[str, int]:
    with RecordingWriter(path, chunk_size=20_000) as w:
        frame_rows = FrameRows(w, CAMERA_FRONT, "road_wheel")
        for t, data, fmt, steer, speed, throttle, brake in rows:
            frame_rows.add(t, data, fmt, steer, speed_mps=speed, throttle=throttle, brake=brake)
        frame_rows.flush()
        w.add_metadata("after", {"k": "v"})
        return dict(w.counts)


@pytest.mark.parametrize("n", [1, BLOCK_ROWS - 1, 3 * BLOCK_ROWS + 17])
def test_frame_rows_write_the_bytes_of_one_call_a_message(tmp_path, n):
    """Blocks past the first go through write_batch, the first through write_many: both give
    the file the typed writes give, counted alike, and it reads back."""
    rows = _rows(n, seed=n)
    one = _one_by_one(tmp_path / "one.mcap", rows)
    blocks = _in_blocks(tmp_path / "blocks.mcap", rows)
    assert one == blocks
    assert (tmp_path / "blocks.mcap").read_bytes() == (tmp_path / "one.mcap").read_bytes()
    with RecordingReader(tmp_path / "blocks.mcap") as rec:
        frames = [m.value.data for m in rec.messages([CAMERA_FRONT])]
    assert frames == [r[1] for r in rows]


def test_frame_rows_without_the_batched_path_write_the_same_bytes(tmp_path, monkeypatch):
    """On an mcap the batched path was not checked against, the rows go one message at a
    time through mcap's own writer: the same file still."""
    rows = _rows(2 * BLOCK_ROWS + 5, seed=3)
    _one_by_one(tmp_path / "one.mcap", rows)
    monkeypatch.setattr(chunk_writer, "MCAP_VERSION", "")
    _in_blocks(tmp_path / "blocks.mcap", rows)
    assert (tmp_path / "blocks.mcap").read_bytes() == (tmp_path / "one.mcap").read_bytes()


def test_frame_rows_refuse_an_unknown_steering_frame(tmp_path):
    with (
        pytest.raises(ValueError, match="steering frame"),
        RecordingWriter(tmp_path / "x.mcap") as w,
    ):
        FrameRows(w, CAMERA_FRONT, "wheel")
