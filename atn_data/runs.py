"""Runs of consecutive windows for training batches (no torch).

Consecutive windows of a segment share all but one frame, so a batch laid out as a few runs of
consecutive windows reads, flows and encodes far fewer frames than one of scattered windows
(`WindowDataset.run_batch`). `cover` cuts an epoch's windows (each as many times as it was
drawn) into such runs, `in_order` groups an ordered list of windows, `pack` fills batches.
"""

from __future__ import annotations

import numpy as np

Run = tuple[int, int]  # (first window, number of consecutive windows)


def cover(
    counts: np.ndarray, continues: np.ndarray, run_length: int, rng: np.random.Generator
) -> list[Run]:
    """Runs of at most `run_length` consecutive windows that hold window i `counts[i]` times in
    all. Layer k holds the windows drawn at least k times; each stretch of a layer that
    `continues` (window i + 1 follows window i, `WindowDataset.continues`) is cut into runs of
    `run_length` from an offset drawn by `rng`, so the cuts move from epoch to epoch. In window
    order, layer by layer: shuffle before use."""
    if run_length < 1:
        raise ValueError("run length must be at least 1")
    counts = np.asarray(counts, np.int64)
    n = len(counts)
    if len(continues) != max(n - 1, 0):
        raise ValueError("continues must have one entry per pair of neighbouring windows")
    runs: list[Run] = []
    for k in range(1, int(counts.max(initial=0)) + 1):
        layer = counts >= k
        joined = layer[:-1] & layer[1:] & continues  # window i + 1 continues i within the layer
        on = np.flatnonzero(layer)
        starts = on[np.r_[True, ~joined][on]]  # the first window, or the one before not joined
        stops = on[np.r_[~joined, True][on]] + 1
        offsets = rng.integers(0, run_length, len(starts))
        for a, b, off in zip(starts.tolist(), stops.tolist(), offsets.tolist(), strict=True):
            cuts = [a, *range(a + off, b, run_length)] if off else list(range(a, b, run_length))
            cuts = sorted(set(cuts)) + [b]
            runs += [(s, e - s) for s, e in zip(cuts[:-1], cuts[1:], strict=True) if e > s]
    return runs


def in_order(indices: np.ndarray, continues: np.ndarray, run_length: int) -> list[Run]:
    """Windows `indices`, in their order, grouped into runs of at most `run_length`: a run goes
    on while the next index is the next window of the same segment."""
    if run_length < 1:
        raise ValueError("run length must be at least 1")
    runs: list[Run] = []
    for i in np.asarray(indices, np.int64).tolist():
        if runs:
            first, count = runs[-1]
            last = first + count - 1
            if count < run_length and i == last + 1 and continues[last]:
                runs[-1] = (first, count + 1)
                continue
        runs.append((i, 1))
    return runs


def pack(runs: list[Run], batch_size: int, limit: int | None = None) -> list[list[Run]]:
    """Batches of `batch_size` windows, runs taken in order and split where a batch is full;
    at most `limit` windows in all; the last batch may be short."""
    if batch_size < 1:
        raise ValueError("batch size must be at least 1")
    batches: list[list[Run]] = []
    current: list[Run] = []
    room, left = batch_size, (limit if limit is not None else sum(c for _, c in runs))
    for first, count in runs:
        count = min(count, left)
        while count:
            take = min(count, room)
            current.append((first, take))
            first, count, room, left = first + take, count - take, room - take, left - take
            if room == 0:
                batches.append(current)
                current, room = [], batch_size
        if left == 0:
            break
    if current:
        batches.append(current)
    return batches


def fit(
    runs: list[Run], batch_size: int, rng: np.random.Generator, limit: int | None = None
) -> list[list[Run]]:
    """Batches of `batch_size` windows from whole runs where they fit: first `limit` windows of
    `runs` in order (the last run cut), each run into the first batch under way with room for
    it, a run longer than a batch cut into batch-sized pieces first; what is left in batches
    that did not fill is packed in order (`pack`, cutting runs), the last batch maybe short;
    the batches in an order drawn by `rng`. Fewer cut runs than `pack`, so fewer frames."""
    if batch_size < 1:
        raise ValueError("batch size must be at least 1")
    left = limit if limit is not None else sum(c for _, c in runs)
    pieces: list[Run] = []
    for first, count in runs:
        count = min(count, left)
        left -= count
        pieces += [(first + a, min(batch_size, count - a)) for a in range(0, count, batch_size)]
        if left == 0:
            break
    full: list[list[Run]] = []
    open_: list[tuple[int, list[Run]]] = []  # (room, runs) of batches under way, oldest first
    leftovers: list[Run] = []
    for first, count in pieces:
        k = next((j for j, (room, _) in enumerate(open_) if room >= count), None)
        if k is None:
            open_.append((batch_size, []))
            k = len(open_) - 1
        room, batch = open_[k]
        batch.append((first, count))
        if room == count:
            full.append(batch)
            del open_[k]
        else:
            open_[k] = (room - count, batch)
        if len(open_) > 64:  # keep the search short: the oldest goes to the leftovers
            leftovers += open_.pop(0)[1]
    rest = pack(leftovers + [r for _, batch in open_ for r in batch], batch_size)
    tail = rest.pop() if rest and sum(c for _, c in rest[-1]) < batch_size else None
    batches = full + rest
    batches = [batches[k] for k in rng.permutation(len(batches)).tolist()]
    return batches + ([tail] if tail else [])


def windows_of(batch: list[Run]) -> list[int]:
    """The windows of a batch of runs, in order."""
    return [first + j for first, count in batch for j in range(count)]
