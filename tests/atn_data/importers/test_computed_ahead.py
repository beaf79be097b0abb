"""`computed_ahead`: the importers' one-thread pipeline keeps order, reads its input only
`depth` items ahead, and raises the worker's error in the caller."""

from __future__ import annotations

import threading

import pytest

from atn_data.importers.common import computed_ahead


def test_results_come_in_input_order_from_another_thread():
    threads = set()

    def work(x: int) -> int:
        threads.add(threading.get_ident())
        return x * x

    assert list(computed_ahead(work, range(50), depth=3)) == [x * x for x in range(50)]
    assert threads and threading.get_ident() not in threads


def test_the_input_is_read_no_further_ahead_than_depth():
    taken = []

    def items():
        for x in range(100):
            taken.append(x)
            yield x

    out = computed_ahead(lambda x: x, items(), depth=4)
    assert next(out) == 0
    assert len(taken) == 4
    out.close()
    assert len(taken) == 4


def test_an_error_in_the_work_is_raised_to_the_caller():
    def work(x: int) -> int:
        if x == 5:
            raise ValueError("frame 5")
        return x

    got = []
    with pytest.raises(ValueError, match="frame 5"):
        for y in computed_ahead(work, range(10), depth=2):
            got.append(y)
    assert got == [0, 1, 2, 3, 4]
