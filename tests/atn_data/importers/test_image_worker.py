"""The image worker answers each batch in order, in its own process, and fails loudly."""

from __future__ import annotations

import os
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from atn_data.errors import BadInputError
from atn_data.importers import image_worker
from atn_data.importers.image_worker import ImageWorker, answered


def _read(names: list[object]) -> list[image_worker.Item]:
    """Bytes named by each name's number (its size), tagged with the reading process's pid;
    a name that is not a number is a skipped record."""
    out: list[image_worker.Item] = []
    for name in names:
        if isinstance(name, int):
            out.append((bytes([name % 251]) * name, "jpeg", f"{os.getpid()}:{name}"))
        else:
            out.append(f"not a number: {name!r}")
    return out


def _batches(n: int) -> list[tuple[list[int], list[object]]]:
    batches = []
    for k in range(n):
        names: list[object] = [k * 7 + i * 300 for i in range(5)] + [f"x{k}"]
        batches.append((names, names))
    return batches


def test_answers_come_in_order_from_another_process():
    """Eight batches through three slots: each answer is the batch's own, read elsewhere,
    with images past a slot's room sent whole."""
    with ImageWorker(_read, slots=3, slot_bytes=1500) as worker:
        got = list(answered(worker, iter(_batches(8)), own=0))
    assert [batch for batch, _ in got] == [b for b, _ in _batches(8)]
    for batch, items in got:
        assert items[:-1] == [
            (bytes([n % 251]) * n, "jpeg", items[i][2]) for i, n in enumerate(batch[:-1])
        ]
        assert items[-1] == f"not a number: {batch[-1]!r}"
        pids = {item[2].split(":")[0] for item in items[:-1]}
        assert len(pids) == 1 and pids != {str(os.getpid())}


PARENT = os.getpid()


def _slow_there(names):
    """`_read`, slowly where it is not the test's own process."""
    if os.getpid() != PARENT:
        time.sleep(0.05)
    return _read(names)


def test_while_the_worker_is_slow_this_process_reads_batches_in_order():
    with ImageWorker(_slow_there, slots=2) as worker:
        got = list(answered(worker, iter(_batches(12)), own=2))
    assert [batch for batch, _ in got] == [b for b, _ in _batches(12)]
    for batch, items in got:  # the same answers, whichever process read them (the tags aside)
        assert [i[:2] if isinstance(i, tuple) else i for i in items] == [
            i[:2] if isinstance(i, tuple) else i for i in _read(batch)
        ]
    readers = [items[0][2].split(":")[0] for _, items in got]
    assert str(PARENT) in readers and {r for r in readers if r != str(PARENT)}


def _closing_here_or_there():
    raise BadInputError("/tub/images", f"looked at in {os.getpid()}")


def test_the_closing_task_runs_in_the_worker_and_its_error_is_raised_at_closed():
    with ImageWorker(_read, closing=_closing_here_or_there) as worker:
        list(answered(worker, iter(_batches(2))))
        worker.close_soon()
        with pytest.raises(BadInputError, match="looked at in") as info:
            worker.closed()
    assert f"in {PARENT}" not in str(info.value)


def test_without_a_closing_task_closed_does_nothing():
    with ImageWorker(_read) as worker:
        list(answered(worker, iter(_batches(1))))
        worker.close_soon()
        worker.closed()


def _refuse(names):
    raise BadInputError("/tub/images", f"refused {len(names)}")


def test_an_error_in_the_worker_is_raised_where_the_answer_is_taken():
    with ImageWorker(_refuse) as worker:
        worker.submit([1, 2])
        with pytest.raises(BadInputError, match="refused 2") as info:
            worker.answer()
    assert str(info.value.path) == "/tub/images"


def _die(names):
    os._exit(3)


def test_a_worker_that_dies_is_a_broken_pool_naming_its_exit_code():
    with ImageWorker(_die) as worker:
        worker.submit([1])
        with pytest.raises(BrokenProcessPool, match=r"image worker process died \(exit code 3\)"):
            worker.answer()


def test_without_fork_the_batches_are_read_here(monkeypatch):
    monkeypatch.setattr(image_worker, "can_fork", lambda: False)
    with ImageWorker(_read) as worker:
        got = list(answered(worker, iter(_batches(4))))
    assert all(item[2].startswith(f"{os.getpid()}:") for _, items in got for item in items[:-1])
