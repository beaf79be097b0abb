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
"""

from __future__ import annotations

import struct

import cv2
import numpy as np
from zlib_ng import zlib_ng as zlib

SIGNATURE = b"\x89PNG\r\n\x1a\n"
_IHDR_GRAY8 = (8, 0, 0, 0, 0)  # bit depth, colour type, compression, filter, interlace
_NONE, _SUB = 0, 1
_MAX_PIXELS = 1 << 26
# cv2.integral sums into int32: 255 * pixels must not overflow it.
_MAX_INTEGRAL_PIXELS = (1 << 31) // 256


def _chunks(data: bytes) -> tuple[tuple[int, int], bytes] | None:
    """(width, height) and the joined IDAT payload of a gray8 PNG with only IHDR, IDAT and
    IEND chunks whose CRCs hold; None for any other file."""
    if not data.startswith(SIGNATURE):
        return None
    pos, size, idat = len(SIGNATURE), None, []
    while pos + 12 <= len(data):
        (n,) = struct.unpack_from(">I", data, pos)
        kind = data[pos + 4 : pos + 8]
        end = pos + 8 + n
        if end + 4 > len(data):
            return None
        (crc,) = struct.unpack_from(">I", data, end)
        if zlib.crc32(data[pos + 4 : end]) != crc:
            return None
        body = data[pos + 8 : end]
        if kind == b"IHDR" and size is None and n == 13:
            w, h, *rest = struct.unpack(">IIBBBBB", body)
            if tuple(rest) != _IHDR_GRAY8 or not 0 < w * h <= _MAX_PIXELS:
                return None
            size = (w, h)
        elif kind == b"IDAT" and size is not None:
            idat.append(body)
        elif kind == b"IEND" and size is not None and idat:
            return size, b"".join(idat)
        else:
            return None
        pos = end + 4
    return None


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
