"""A fast path for the one PNG kind the view decodes in bulk: 8-bit single-channel class-id
labels as OpenCV writes them (every row "None" or "Sub" filtered, no ancillary chunks).

`cv2.imdecode` spends about three times zlib's inflate on such a 160x320 label (libpng's
per-row unfiltering and set-up). Here the IDAT stream is inflated raw by zlib-ng (zlib's API,
its SIMD inflate about twice as fast as zlib's here), without zlib's Adler-32 pass over the
output (as costly as the inflate itself at this size; the chunk CRCs, checked first, already
cover every compressed byte), and "Sub" is undone through OpenCV's integral image: a row's
running sum is the difference of two rows of the 2-D one, and mod 256 only the low byte of
each sum matters. Same pixels, for about a quarter of cv2.imdecode's CPU. Anything else
returns None, and the caller decodes with OpenCV as before.

The view's default does not decode labels at all: a gray8 PNG and a palette PNG of the same
bit depth hold the same filtered, deflated bytes (one byte per pixel), so turning the header's
colour type from 0 to 3 and adding a PLTE chunk of the class colours makes the label a colour
image any PNG decoder shows, with its IDAT chunks copied untouched. No library rewrites a PNG's
header without decoding its pixels, hence the few lines here.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Iterator, Sequence

import cv2
import numpy as np
from zlib_ng import zlib_ng as zlib

SIGNATURE = b"\x89PNG\r\n\x1a\n"
_IHDR_GRAY8 = (8, 0, 0, 0, 0)  # bit depth, colour type, compression, filter, interlace
_NONE, _SUB = 0, 1
_MAX_PIXELS = 1 << 26
# cv2.integral sums into int32: 255 * pixels must not overflow it.
_MAX_INTEGRAL_PIXELS = (1 << 31) // 256


_U32 = struct.Struct(">I")


def _walk(data: bytes) -> Iterator[tuple[bytes, int, int]]:
    """(kind, start, end) of each chunk whose CRC holds, `data[start:end]` being the whole
    chunk (length, kind, body, CRC); stops at the first that does not (or is cut short)."""
    if not data.startswith(SIGNATURE):
        return
    view, size, pos = memoryview(data), len(data), len(SIGNATURE)
    while pos + 12 <= size:
        end = pos + 8 + _U32.unpack_from(data, pos)[0]
        if end + 4 > size or zlib.crc32(view[pos + 4 : end]) != _U32.unpack_from(data, end)[0]:
            return
        yield data[pos + 4 : pos + 8], pos, end + 4
        pos = end + 4


def _gray8_header(body: bytes) -> tuple[int, int] | None:
    """(width, height) of an IHDR body declaring 8-bit gray, not interlaced."""
    if len(body) != 13:
        return None
    w, h, *rest = struct.unpack(">IIBBBBB", body)
    if tuple(rest) != _IHDR_GRAY8 or not 0 < w * h <= _MAX_PIXELS:
        return None
    return w, h


def _chunks(data: bytes) -> tuple[tuple[int, int], bytes] | None:
    """(width, height) and the joined IDAT payload of a gray8 PNG with only IHDR, IDAT and
    IEND chunks whose CRCs hold; None for any other file."""
    size, idat = None, []
    for kind, start, end in _walk(data):
        body = data[start + 8 : end - 4]
        if kind == b"IHDR" and size is None:
            size = _gray8_header(body)
            if size is None:
                return None
        elif kind == b"IDAT" and size is not None:
            idat.append(body)
        elif kind == b"IEND" and size is not None and idat:
            return size, b"".join(idat)
        else:
            return None
    return None


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def palette_chunk(colours: Sequence[tuple[int, int, int]]) -> bytes:
    """A PLTE chunk: colour i is what pixel value i shows (at most 256 RGB entries)."""
    if not 0 < len(colours) <= 256:
        raise ValueError("a PNG palette holds 1 to 256 colours")
    return _chunk(b"PLTE", bytes(v for rgb in colours for v in rgb))


_IEND = _chunk(b"IEND", b"")


def gray8_as_palette(data: bytes, plte: bytes) -> bytes | None:
    """The same PNG with its pixel values read as indices into `plte` (from `palette_chunk`):
    its IDAT chunks copied as they are, ancillary chunks (gamma, text, a gray tRNS or bKGD
    that would not fit a palette image) left out. None unless it is a non-interlaced 8-bit
    gray PNG whose chunks' CRCs hold and which has no other critical chunk."""
    view, parts, seen_idat = memoryview(data), [], False
    for kind, start, end in _walk(data):
        if not parts:
            if kind != b"IHDR":
                return None
            size = _gray8_header(data[start + 8 : end - 4])
            if size is None:
                return None
            parts.append(_palette_head(size, plte))
        elif kind == b"IDAT":
            parts.append(view[start:end])
            seen_idat = True
        elif kind == b"IEND":
            if not seen_idat:
                return None
            parts.append(_IEND)
            return b"".join(parts)
        elif not kind[0] & 0x20:  # an unknown critical chunk (or a second IHDR, a PLTE)
            return None
    return None


@functools.lru_cache(maxsize=64)
def _palette_head(size: tuple[int, int], plte: bytes) -> bytes:
    """Signature, palette IHDR and PLTE of a (width, height) image: the same for every label
    of a recording, so made once."""
    w, h = size
    return SIGNATURE + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 3, 0, 0, 0)) + plte


def encode_palette(ids: np.ndarray, plte: bytes) -> bytes:
    """A palette PNG of uint8 (H, W) pixel values: the slow path, for labels that
    `gray8_as_palette` does not take and OpenCV decoded. Rows unfiltered, zlib level 6."""
    h, w = ids.shape
    rows = np.zeros((h, w + 1), np.uint8)
    rows[:, 1:] = ids
    idat = _chunk(b"IDAT", zlib.compress(rows.tobytes(), 6))
    return b"".join([_palette_head((w, h), plte), idat, _IEND])


def gray8_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) from a PNG's header, without decoding it; None if it is not one."""
    if len(data) < 24 or not data.startswith(SIGNATURE) or data[12:16] != b"IHDR":
        return None
    w, h = struct.unpack_from(">II", data, 16)
    return h, w


def decode_gray8(data: bytes, out: np.ndarray | None = None) -> np.ndarray | None:
    """uint8 (H, W) pixels of an OpenCV-style gray8 PNG, identical to `cv2.imdecode`'s, or None
    where this fast path does not apply (the caller then uses OpenCV). With `out` (a C-ordered
    uint8 (H, W) array) the pixels are written there, saving the caller a copy."""
    parsed = _chunks(data)
    if parsed is None:
        return None
    (w, h), payload = parsed
    if out is not None and out.shape != (h, w):
        return None
    raw = _inflate(payload)
    if raw is None or len(raw) != h * (w + 1):
        return None
    rows = np.frombuffer(raw, np.uint8).reshape(h, w + 1)
    filters = rows[:, 0]
    if not np.all(filters <= _SUB):
        return None
    if out is None:
        out = np.empty((h, w), np.uint8)
    sub = filters == _SUB
    if sub.all():  # how OpenCV writes by default
        _undo_sub(rows[:, 1:], out)
    else:
        out[:] = rows[:, 1:]
        if sub.any():
            part = np.empty((int(sub.sum()), w), np.uint8)
            out[sub] = _undo_sub(rows[sub, 1:], part)
    return out


def _inflate(payload: bytes) -> bytes | None:
    """The deflate data of a zlib stream (method 8, no preset dictionary), inflated to its end;
    the trailing Adler-32 is not recomputed (see the module's note). None if it is not one."""
    if len(payload) < 6:
        return None
    cmf, flg = payload[0], payload[1]
    if cmf & 0x0F != 8 or cmf >> 4 > 7 or (cmf << 8 | flg) % 31 or flg & 0x20:
        return None
    inflater = zlib.decompressobj(-15)
    try:
        raw = inflater.decompress(memoryview(payload)[2:])
    except zlib.error:
        return None
    if not inflater.eof or len(inflater.unused_data) != 4:
        return None
    return raw


def _undo_sub(rows: np.ndarray, out: np.ndarray) -> np.ndarray:
    """PNG's "Sub" filter undone into `out`: the running sum (mod 256) along each row. From
    OpenCV's integral image S (int32, one row and column of zeros in front), row y's running
    sum is S[y + 1, 1:] - S[y, 1:]; mod 256 that is the difference of the sums' low bytes
    (numpy's int32 -> uint8 cast keeps the low byte: C's conversion to an unsigned type)."""
    h, w = rows.shape
    if h * w > _MAX_INTEGRAL_PIXELS:
        np.cumsum(np.ascontiguousarray(rows.T), axis=0, dtype=np.uint8, out=out.T)
        return out
    low = cv2.integral(rows, sdepth=cv2.CV_32S).astype(np.uint8)
    np.subtract(low[1:, 1:], low[:-1, 1:], out=out)
    return out
