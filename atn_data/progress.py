"""How long work reports its progress: the one hook every stage takes.

A stage says `progress.start(description, total)` as it begins a piece of work and
`progress.advance(n)` as it gets through it; loops over batches or clips wrap their items in
`tracked`. The CLI passes a rich progress bar (`cli.common.Bar`), library callers nothing
(`NO_PROGRESS`). Code that only counts work done takes the bound `advance` (an `Advance`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from typing import Protocol, TypeVar

T = TypeVar("T")
Advance = Callable[[int], None]


class Progress(Protocol):
    """A progress display: one piece of work at a time, each with its own total."""

    def start(self, description: str, total: int | None) -> None: ...

    def advance(self, n: int) -> None: ...


class NoProgress:
    """Shows nothing."""

    def start(self, description: str, total: int | None) -> None:
        pass

    def advance(self, n: int) -> None:
        pass


NO_PROGRESS = NoProgress()


def tracked(
    items: Iterable[T], progress: Progress, description: str, total: int | None
) -> Iterator[T]:
    """The items as they are, each counted on `progress` once the caller is done with it."""
    progress.start(description, total)
    for item in items:
        yield item
        progress.advance(1)
