"""The decode check counts the frames that do not decode, in its own process."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from atn_data.importers import decode_check
from atn_data.importers.decode_check import BATCH, SLOTS, DecodeCheck


def _frames(n: int, seed: int) -> tuple[list[bytes], int]:
    """JPEGs of a few sizes, every seventh cut to its first third (does not decode): the
    frames and how many are broken."""
    rng = np.random.default_rng(seed)
    frames, broken = [], 0
    for i in range(n):
        side = int(rng.integers(8, 64))
        img = rng.integers(0, 255, (side, side, 3), dtype=np.uint8)
        data = cv2.imencode(".jpg", img)[1].tobytes()
        if i % 7 == 3:
            data, broken = data[: len(data) // 3], broken + 1
        frames.append(data)
    return frames, broken


@pytest.mark.parametrize("slot_bytes", [64 * 1024, 3000])
def test_undecodable_frames_are_counted_across_every_slot(slot_bytes):
    """More batches than slots, and (with small slots) frames past a slot's room, sent whole."""
    frames, broken = _frames(BATCH * SLOTS * 3 + 5, seed=slot_bytes)
    assert any(len(f) > 3000 for f in frames)
    with DecodeCheck(slot_bytes=slot_bytes) as check:
        for data in frames:
            check.submit(data)
        assert check.undecodable() == broken
    assert broken > 0


def test_without_fork_each_frame_is_checked_as_it_comes(monkeypatch):
    monkeypatch.setattr(decode_check, "can_fork", lambda: False)
    frames, broken = _frames(50, seed=1)
    with DecodeCheck() as check:
        for data in frames:
            check.submit(data)
        assert check.undecodable() == broken
