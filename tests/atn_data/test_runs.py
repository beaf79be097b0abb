"""Runs of consecutive windows for training batches (atn_data.runs): an epoch's windows covered
exactly (each as often as drawn), runs never longer than asked nor across a segment break,
cuts that move with the seed, batches filled in order."""

from __future__ import annotations

import numpy as np
import pytest

from atn_data import runs


def _windows(layout):
    return sorted(runs.windows_of([r for batch in layout for r in batch]))


def _continues(n: int, breaks: tuple[int, ...]) -> np.ndarray:
    out = np.ones(max(n - 1, 0), bool)
    out[list(breaks)] = False  # window b + 1 does not follow window b
    return out


@pytest.mark.parametrize("run_length", [1, 3, 8])
def test_cover_holds_every_window_as_often_as_drawn(run_length):
    rng = np.random.default_rng(0)
    n = 200
    counts = rng.choice([0, 1, 1, 1, 2, 5, 10], size=n)
    cont = _continues(n, (30, 31, 99, 150))
    cut = runs.cover(counts, cont, run_length, np.random.default_rng(1))
    got = np.bincount(runs.windows_of(cut), minlength=n)
    assert np.array_equal(got, counts)
    for first, count in cut:
        assert 1 <= count <= run_length
        assert cont[first : first + count - 1].all()  # consecutive windows of one segment
    dense = runs.cover(np.ones(n, np.int64), cont, run_length, np.random.default_rng(2))
    assert len(dense) <= n / run_length + 2 * 5  # full runs but for one cut-off start a stretch


def test_cover_is_deterministic_and_its_cuts_move_with_the_draw():
    counts = np.ones(100, np.int64)
    cont = _continues(100, ())
    a = runs.cover(counts, cont, 8, np.random.default_rng(5))
    assert a == runs.cover(counts, cont, 8, np.random.default_rng(5))
    others = {tuple(runs.cover(counts, cont, 8, np.random.default_rng(s))) for s in range(6)}
    assert len(others) > 1


def test_cover_refuses_bad_arguments():
    with pytest.raises(ValueError, match="run length"):
        runs.cover(np.ones(3), _continues(3, ()), 0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="continues"):
        runs.cover(np.ones(3), np.ones(5, bool), 2, np.random.default_rng(0))
    assert runs.cover(np.zeros(0, np.int64), np.zeros(0, bool), 4, np.random.default_rng(0)) == []


def test_in_order_groups_consecutive_windows_only():
    cont = _continues(12, (5,))
    got = runs.in_order(np.array([0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 3]), cont, 4)
    assert got == [(0, 4), (4, 2), (6, 2), (9, 2), (3, 1)]  # 5 -> 6 crosses the break


def test_pack_fills_batches_in_order_and_splits_runs():
    cut = [(0, 5), (10, 2), (20, 7)]
    batches = runs.pack(cut, 4)
    assert [sum(c for _, c in b) for b in batches] == [4, 4, 4, 2]
    assert runs.windows_of([r for b in batches for r in b]) == runs.windows_of(cut)
    assert batches[0] == [(0, 4)] and batches[1] == [(4, 1), (10, 2), (20, 1)]
    limited = runs.pack(cut, 4, limit=6)
    assert runs.windows_of([r for b in limited for r in b]) == [0, 1, 2, 3, 4, 10]
    with pytest.raises(ValueError, match="batch size"):
        runs.pack(cut, 0)


def test_fit_keeps_runs_whole_where_they_fit():
    rng = np.random.default_rng(3)
    lengths = rng.choice([1, 2, 3, 8, 8, 8, 8, 8], size=120)
    firsts = np.cumsum(np.r_[0, lengths[:-1] + 5])
    cut = [(int(f), int(c)) for f, c in zip(firsts, lengths, strict=True)]
    batches = runs.fit(cut, 16, np.random.default_rng(0))
    sizes = [sum(c for _, c in b) for b in batches]
    assert all(s == 16 for s in sizes[:-1]) and 0 < sizes[-1] <= 16
    assert sorted(runs.windows_of([r for b in batches for r in b])) == sorted(runs.windows_of(cut))
    pieces = sum(len(b) for b in batches)
    assert pieces < sum(len(b) for b in runs.pack(cut, 16))  # fewer runs cut at batch ends
    assert pieces <= len(cut) + len(batches) // 4
    assert batches == runs.fit(cut, 16, np.random.default_rng(0))
    limited = runs.fit(cut, 16, np.random.default_rng(0), limit=40)
    got = sorted(runs.windows_of([r for b in limited for r in b]))
    assert got == sorted(runs.windows_of(cut)[:40])  # the first 40 windows of the runs given
