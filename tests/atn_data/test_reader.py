"""JSON payloads decode to what json.loads gives, to the bit, whichever decoder took them."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from atn_data.reader import PayloadError, decode_object
from tests.fixtures.seeds import seed


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return struct.pack("<d", a) == struct.pack("<d", b) or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def test_numbers_decode_to_json_loads_values_bit_for_bit():
    rng = np.random.default_rng(seed(0))
    finite = rng.integers(0, 2**64, 20000, dtype=np.uint64).view(np.float64)
    values = [float(v) for v in finite if math.isfinite(v)]
    values += [float(v) for v in rng.normal(0, 30, 5000)] + [0.0, -0.0, 5e-324, 1.5e308]
    for i in range(0, len(values), 500):
        data = json.dumps({f"k{j}": v for j, v in enumerate(values[i : i + 500])}).encode()
        assert _same(decode_object(data), json.loads(data))
    for text in ("1e5", "-1.5E-7", "123456789012345678901234567890", "-0", "true", "null"):
        data = b'{"v": ' + text.encode() + b', "s": "a\\u00e9\\ud800"}'
        assert _same(decode_object(data), json.loads(data))


def test_what_only_json_loads_takes_is_taken_as_before():
    """NaN, Infinity and numbers beyond a double are not JSON, but json.loads reads them."""
    got = decode_object(b'{"a": NaN, "b": -Infinity, "c": 1e400}')
    assert math.isnan(got["a"]) and got["b"] == -math.inf and got["c"] == math.inf


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (b'{"frame":"r\xf6ad"}', r"not UTF-8 \(byte 0xf6 at 11\)"),
        (b'{"a": 1,}', r"not JSON \(Expecting property name enclosed in double quotes at 8\)"),
        (b"[1.0, 2.0]", "a JSON list, not an object"),
        (b"", r"not JSON \(Expecting value at 0\)"),
    ],
)
def test_bad_payloads_are_named_as_json_loads_names_them(data, message):
    with pytest.raises(PayloadError, match=message):
        decode_object(data)
