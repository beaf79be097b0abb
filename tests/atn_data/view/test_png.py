"""The view's label paths: the fast decoder gives OpenCV's pixels or steps aside for OpenCV;
the palette conversion shows the same pixels in colour without decoding them."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest

from atn_data.errors import BadInputError
from atn_data.reader import Image
from atn_data.view.png import decode_gray8, encode_palette, gray8_as_palette
from atn_data.view.png import palette_chunk as png_palette_chunk
from atn_data.view.recording import (
    colour_label,
    decode_label_block,
    decode_labels,
    label_palette,
)


def _opencv(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)


def _labels(seed: int, h: int, w: int) -> np.ndarray:
    """Blocky class ids with noise: rows compress, and every byte value can appear."""
    rng = np.random.default_rng(seed)
    ids = np.repeat(rng.integers(0, 12, (h, 1), dtype=np.uint8), w, axis=1)
    ids[rng.random((h, w)) < 0.05] = rng.integers(0, 256, dtype=np.uint8)
    return ids


@pytest.mark.parametrize(("h", "w"), [(160, 320), (1, 1), (7, 1), (1, 9), (33, 65)])
def test_opencv_default_pngs_decode_to_the_same_pixels(h, w):
    for seed in range(3):
        data = cv2.imencode(".png", _labels(seed, h, w))[1].tobytes()
        fast = decode_gray8(data)
        assert fast is not None and fast.dtype == np.uint8 and fast.flags.c_contiguous
        np.testing.assert_array_equal(fast, _opencv(data))


def _png(ids: np.ndarray, filters: list[int]) -> bytes:
    """A gray8 PNG whose rows use the given filters (0 None, 1 Sub), written by hand."""
    h, w = ids.shape
    rows = []
    for row, f in zip(ids, filters, strict=True):
        body = row if f == 0 else np.diff(row, prepend=np.uint8(0)).astype(np.uint8)
        rows.append(bytes([f]) + body.tobytes())
    header = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"".join(rows))
    body = _chunk(b"IHDR", header) + _chunk(b"IDAT", idat) + _chunk(b"IEND", b"")
    return b"\x89PNG\r\n\x1a\n" + body


def test_rows_mixing_none_and_sub():
    ids = _labels(4, 12, 40)
    for filters in ([0] * 12, [1] * 12, [0, 1] * 6, [1] * 11 + [0]):
        data = _png(ids, filters)
        np.testing.assert_array_equal(_opencv(data), ids)
        np.testing.assert_array_equal(decode_gray8(data), ids)
        out = np.zeros_like(ids)
        assert decode_gray8(data, out) is out
        np.testing.assert_array_equal(out, ids)
    assert decode_gray8(_png(ids, [0] * 12), np.zeros((3, 3), np.uint8)) is None


def test_other_filters_fall_back_to_opencv():
    """An explicit compression level makes libpng choose filters per row (Up, Paeth)."""
    ids = _labels(1, 160, 320)
    data = cv2.imencode(".png", ids, [cv2.IMWRITE_PNG_COMPRESSION, 9])[1].tobytes()
    assert decode_gray8(data) is None
    np.testing.assert_array_equal(decode_labels(None, 0, Image(data, "png")), ids)


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def test_anything_else_is_not_taken():
    data = cv2.imencode(".png", _labels(2, 8, 8))[1].tobytes()
    end = data.index(b"IEND") - 4
    bad_crc = bytearray(data)
    bad_crc[end - 1] ^= 0xFF  # last byte of IDAT's CRC
    extra = data[:end] + _chunk(b"tEXt", b"k\x00v") + data[end:]
    rgb = cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes()
    for other in (bytes(bad_crc), extra, rgb, data[:-6], b"not a png", b""):
        assert decode_gray8(other) is None


def test_undecodable_label_is_one_error(tmp_path):
    with pytest.raises(BadInputError, match="does not decode"):
        decode_labels(tmp_path / "x.mcap", 5, Image(b"\x89PNG\r\n\x1a\nbroken", "png"))


def test_a_block_of_labels_decoded_either_way(tmp_path):
    ids = [_labels(seed, 16, 24) for seed in range(3)]
    level = [[], [cv2.IMWRITE_PNG_COMPRESSION, 9], []]
    images = [
        Image(cv2.imencode(".png", i, p)[1].tobytes(), "png")
        for i, p in zip(ids, level, strict=True)
    ]
    block = decode_label_block(None, [0, 1, 2], images)
    np.testing.assert_array_equal(block, np.stack(ids))
    other = Image(cv2.imencode(".png", _labels(0, 8, 8))[1].tobytes(), "png")
    with pytest.raises(BadInputError, match="label size"):
        decode_label_block(tmp_path / "x.mcap", [0, 1], [images[1], other])


@pytest.mark.parametrize("integral", [True, False])
def test_sub_undone_as_a_running_sum_mod_256(monkeypatch, integral):
    """The integral-image path and the plain running sum (kept for images too large for
    int32 sums) agree with a row-wise cumulative sum."""
    from atn_data.view import png

    if not integral:
        monkeypatch.setattr(png, "_MAX_INTEGRAL_PIXELS", 0)
    rng = np.random.default_rng(7)
    raw = rng.integers(0, 256, (40, 97), dtype=np.uint8)  # a filter byte, then the row
    out = np.empty((40, 96), np.uint8)
    assert png._undo_sub(raw[:, 1:], out) is out
    np.testing.assert_array_equal(out, np.cumsum(raw[:, 1:].astype(np.int64), axis=1) % 256)


def test_zlib_streams_it_does_not_take():
    """A stream without its Adler-32 trailer, with a preset dictionary or not deflate is left
    to OpenCV (which then judges it), as is a stream with bytes after its end."""
    from atn_data.view import png

    body = b"\x01" + bytes(8)
    good = zlib.compress(body)
    assert png._inflate(good) == body
    with_dict = zlib.compressobj(zdict=b"abc")
    for bad in (
        good[:-4],
        good + b"x",
        with_dict.compress(body) + with_dict.flush(),
        bytes([good[0] & 0xF0 | 7]) + good[1:],
        b"",
    ):
        assert png._inflate(bad) is None


def _palette() -> tuple[bytes, np.ndarray]:
    """256 distinct colours, so a wrong index shows."""
    i = np.arange(256, dtype=np.uint8)
    colours = np.stack([i, 255 - i, i // 2 + 64 * (i % 2)], axis=1)
    return png_palette_chunk([tuple(int(v) for v in c) for c in colours]), colours


def _as_rgb(data: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]


@pytest.mark.parametrize(("h", "w"), [(160, 320), (1, 1), (33, 65)])
def test_gray8_labels_become_palette_pngs_of_the_same_pixels(h, w):
    """Any row filters (libpng's own choice at level 9 included): the IDAT bytes are copied."""
    plte, colours = _palette()
    for seed, params in ((0, []), (1, [cv2.IMWRITE_PNG_COMPRESSION, 9])):
        ids = _labels(seed, h, w)
        data = cv2.imencode(".png", ids, params)[1].tobytes()
        coloured = gray8_as_palette(data, plte)
        assert coloured is not None and coloured[25] == 3  # colour type: palette
        np.testing.assert_array_equal(_as_rgb(coloured), colours[ids])
        idat = data[data.index(b"IDAT") - 4 : data.index(b"IEND") - 4]
        assert idat in coloured


def test_palette_conversion_leaves_out_ancillary_chunks_and_refuses_the_rest():
    plte, colours = _palette()
    ids = _labels(3, 8, 8)
    data = cv2.imencode(".png", ids)[1].tobytes()
    end = data.index(b"IEND") - 4
    extra = data[:33] + _chunk(b"tEXt", b"k\x00v") + data[33:]
    coloured = gray8_as_palette(extra, plte)
    assert coloured == gray8_as_palette(data, plte) and b"tEXt" not in coloured
    np.testing.assert_array_equal(_as_rgb(coloured), colours[ids])
    bad_crc = bytearray(data)
    bad_crc[end - 1] ^= 0xFF
    critical = data[:33] + _chunk(b"ABCD", b"") + data[33:]
    no_idat = data[:33] + data[end:]
    rgb = cv2.imencode(".png", np.zeros((4, 4, 3), np.uint8))[1].tobytes()
    deep = cv2.imencode(".png", ids.astype(np.uint16))[1].tobytes()
    interlaced = bytearray(data[:33])
    interlaced[28] = 1
    interlaced = bytes(interlaced[:29]) + struct.pack(">I", zlib.crc32(interlaced[12:29]))
    for other in (bytes(bad_crc), critical, no_idat, rgb, deep, interlaced + data[33:],
                  data[:-6], b"not a png", b""):  # fmt: skip
        assert gray8_as_palette(other, plte) is None


def test_labels_it_does_not_take_are_decoded_and_written_again(tmp_path):
    """A 1-bit label (OpenCV's bilevel PNG) goes the slow way, through OpenCV's pixels; an
    undecodable one is the same error as before."""
    ids = (_labels(5, 16, 24) % 2).astype(np.uint8)
    data = cv2.imencode(".png", ids, [cv2.IMWRITE_PNG_BILEVEL, 1])[1].tobytes()
    plte, colours = _palette()
    assert gray8_as_palette(data, plte) is None
    np.testing.assert_array_equal(
        _as_rgb(encode_palette(_opencv(data), plte)), colours[_opencv(data)]
    )
    coloured = colour_label(tmp_path / "x.mcap", 0, Image(data, "png"))
    np.testing.assert_array_equal(
        _as_rgb(coloured), _as_rgb(encode_palette(_opencv(data), label_palette()))
    )
    with pytest.raises(BadInputError, match="does not decode"):
        colour_label(tmp_path / "x.mcap", 5, Image(b"\x89PNG\r\n\x1a\nbroken", "png"))
