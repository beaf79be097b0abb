"""The bag's reader gives every event in order from another process, bytes intact, its error
after the events before it; without fork the same events come from here."""

from __future__ import annotations

import os
from concurrent.futures.process import BrokenProcessPool

import pytest

from atn_data.errors import BadFieldError
from atn_data.importers import read_ahead
from atn_data.importers.read_ahead import ReadAhead

PARENT = os.getpid()


def _events(n: int, fail_at: int | None = None):
    """Raw messages of many sizes (one past a slot) and, every fourth, a (pid, bytes) item
    standing for a prepared frame."""
    for i in range(n):
        if i == fail_at:
            raise BadFieldError("/bags/drive", f"damaged at message {i}")
        if i % 4 == 3:
            yield i % 5, 1000 + i, (os.getpid(), bytes([i % 251]) * (i * 37 % 3000))
        else:
            size = 5000 if i == 10 else i * 13 % 700
            yield i % 5, 1000 + i, bytes([i % 256]) * size


def _split(item):
    pid, data = item
    return (pid, None), data


def _join(item, data):
    return item[0], data


def _expected(n: int) -> list:
    return [(i, t, item if isinstance(item, bytes) else item[1]) for i, t, item in _events(n)]


def _bare(events: list) -> list:
    return [(i, t, item if isinstance(item, bytes) else item[1]) for i, t, item in events]


def test_events_come_in_order_from_the_reader_with_their_bytes(monkeypatch):
    """Small slots and batches: events past a slot's room wait for the next slot, one larger
    than a slot comes through the pipe whole."""
    monkeypatch.setattr(read_ahead, "BATCH", 16)
    with ReadAhead(lambda: _events(200), _split, _join, slots=2, slot_bytes=4096) as ahead:
        got = list(ahead)
    assert _bare(got) == _expected(200)
    pids = {item[0] for _, _, item in got if isinstance(item, tuple)}
    assert len(pids) == 1 and pids != {PARENT}


def test_the_readers_error_comes_after_the_events_before_it(monkeypatch):
    monkeypatch.setattr(read_ahead, "BATCH", 16)
    got = []
    with ReadAhead(lambda: _events(100, fail_at=41), _split, _join, slots=2) as ahead:
        with pytest.raises(BadFieldError, match="damaged at message 41"):
            for event in ahead:
                got.append(event)
    assert _bare(got) == _expected(41)


def test_without_fork_the_same_events_are_made_here(monkeypatch):
    monkeypatch.setattr(read_ahead, "can_fork", lambda: False)
    with ReadAhead(lambda: _events(60), _split, _join) as ahead:
        got = list(ahead)
    assert _bare(got) == _expected(60)
    assert {item[0] for _, _, item in got if isinstance(item, tuple)} == {PARENT}


def _dies():
    yield 0, 1, b"x"
    os._exit(4)


def test_a_reader_that_dies_is_a_broken_pool_naming_its_exit_code():
    with ReadAhead(_dies, _split, _join) as ahead:
        with pytest.raises(BrokenProcessPool, match=r"bag reader process died \(exit code 4\)"):
            list(ahead)


def _views():
    for i in range(5):
        yield 0, i, memoryview(bytes([i]) * (100 + i))


def test_raw_messages_given_as_views_come_back_as_their_bytes():
    with ReadAhead(_views) as ahead:
        got = list(ahead)
    assert got == [(0, i, bytes([i]) * (100 + i)) for i in range(5)]
    assert all(type(item) is bytes for _, _, item in got)
