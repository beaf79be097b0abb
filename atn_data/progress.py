"""How long work reports its progress: the one callback shape every stage takes.

A stage hands the items it works through to `progress(items, description, total)` and iterates
over what comes back; the CLI passes a rich progress bar, library callers pass nothing
(`no_progress`). Items may be anything: batches, clips, frames.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Protocol, TypeVar

T = TypeVar("T")


class Progress(Protocol):
    """Yields `items` unchanged, showing `description` and how many of `total` are done."""

    def __call__(self, items: Iterable[T], description: str, total: int) -> Iterator[T]: ...


def no_progress(items: Iterable[T], description: str, total: int) -> Iterator[T]:
    """The items as they are, nothing shown."""
    yield from items
