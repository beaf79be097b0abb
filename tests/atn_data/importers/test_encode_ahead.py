"""Frames encoded ahead are written where the import wrote them, the same bytes."""

from __future__ import annotations

import numpy as np
import pytest

from atn_data.importers import encode_ahead
from atn_data.importers.common import ImportOptions, encode_bgr
from atn_data.importers.encode_ahead import SLOTS, EncodeAhead
from atn_data.layout import CAMERA_FRONT, CAMERA_LEFT, RecordingWriter

T0 = 1_700_000_000_000_000_000


def _calls(n: int) -> list[tuple]:
    """A drive's writes as a ROS 2 import makes them: raw side frames of two sizes between
    compressed front frames, steering and kinematics."""
    rng = np.random.default_rng(5)
    calls = []
    for i in range(n):
        t = T0 + i * 100_000_000
        side = (40, 64) if i % 3 else (8, 8)  # every third below AHEAD_PIXELS: encoded here
        calls.append(("raw_image", CAMERA_LEFT, t, rng.integers(0, 255, (*side, 3), np.uint8)))
        calls.append(("image", CAMERA_FRONT, t + 1, b"\xff\xd8" + rng.bytes(50)))
        calls.append(("steering", t + 2, float(i), "road_wheel"))
        calls.append(("kinematics", t + 3, float(i) / 2))
    return calls


def _write(path, calls, options) -> None:
    with RecordingWriter(path) as writer:
        with EncodeAhead(writer, options) as ahead:
            for name, *args in calls:
                getattr(ahead, name)(*args, **({"fmt": "jpeg"} if "image" in name else {}))
        writer.add_metadata("after", {"k": "v"})


def _direct(path, calls, options) -> None:
    with RecordingWriter(path) as writer:
        for name, *args in calls:
            if name == "raw_image":
                topic, t, bgr = args
                writer.image(topic, t, encode_bgr(bgr, options), "jpeg")
            elif name == "image":
                writer.image(*args, "jpeg")
            else:
                getattr(writer, name)(*args)
        writer.add_metadata("after", {"k": "v"})


@pytest.mark.parametrize("fork", [True, False])
def test_frames_encoded_ahead_give_the_bytes_of_encoding_each_in_place(tmp_path, monkeypatch, fork):
    monkeypatch.setattr(encode_ahead, "AHEAD_PIXELS", 1000)
    if not fork:
        monkeypatch.setattr(encode_ahead, "can_fork", lambda: False)
    calls = _calls(3 * SLOTS + 2)
    options = ImportOptions()
    _direct(tmp_path / "direct.mcap", calls, options)
    _write(tmp_path / "ahead.mcap", calls, options)
    assert (tmp_path / "ahead.mcap").read_bytes() == (tmp_path / "direct.mcap").read_bytes()


def test_an_error_in_the_encoder_is_raised_and_nothing_is_kept(tmp_path, monkeypatch):
    monkeypatch.setattr(encode_ahead, "AHEAD_PIXELS", 1)
    monkeypatch.setattr(encode_ahead, "encode_bgr", lambda bgr, options: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        _write(tmp_path / "x.mcap", _calls(2), ImportOptions())
    assert not (tmp_path / "x.mcap").exists()
