"""What every part of a view shares: the options, the column logger, and what is known of each
clip (its camera frame times, so any message can be placed on the frame timeline)."""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr

from atn_data.errors import AtnDataError
from atn_data.layout import IMAGE_TOPICS, JSON_TOPICS
from atn_data.progress import NO_PROGRESS, Advance, Progress
from atn_data.view.columns import ColumnLogger

KNOWN_TOPICS = (*IMAGE_TOPICS, *JSON_TOPICS)


class ViewOptionError(AtnDataError):
    """A view option that cannot be used (unknown topic, empty time range)."""


@dataclass(frozen=True)
class ViewOptions:
    """What to log. Times are seconds from the start of each recording; `max_frames` counts
    camera frames per recording."""

    topics: tuple[str, ...] | None = None
    start_s: float | None = None
    end_s: float | None = None
    max_frames: int | None = None
    flow: bool = False
    class_ids: bool = False  # labels as class ids (SegmentationImage), not colour PNGs

    def __post_init__(self) -> None:
        if self.topics is not None:
            unknown = sorted(set(self.topics) - set(KNOWN_TOPICS))
            if unknown:
                raise ViewOptionError(
                    f"unknown topic(s) {', '.join(unknown)}; known: {', '.join(KNOWN_TOPICS)}"
                )
        for name in ("start_s", "end_s"):
            value = getattr(self, name)
            if value is not None and (not math.isfinite(value) or value < 0):
                raise ViewOptionError(f"--{name[:-2]} must be a non-negative number of seconds")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ViewOptionError("--end must be after --start")
        if self.max_frames is not None and self.max_frames < 1:
            raise ViewOptionError("--max-frames must be at least 1")

    def selected(self, topics: Iterable[str]) -> list[str]:
        """The topics of a recording to log."""
        wanted = set(KNOWN_TOPICS) if self.topics is None else set(self.topics)
        return sorted(t for t in topics if t in wanted)


@dataclass
class ClipIndex:
    """A clip's time origin, camera frame times and the [start, end) window being logged."""

    clip_id: str
    root: str
    start_ns: int
    camera_times: list[int] | None
    window: tuple[int | None, int | None] = (None, None)
    source: str = ""  # the file or folder the frame times come from
    # Flow of the previous camera frame carries over from one file of the clip to the next
    # (a clip's shards): set by the recording logger.
    flow: Any = field(default=None, repr=False)
    last_frame_ns: int | None = None

    def frame_of(self, t_ns: int) -> int | None:
        """Index of the camera frame at or before `t_ns` (0 before the first)."""
        if not self.camera_times:
            return None
        return max(bisect.bisect_right(self.camera_times, t_ns) - 1, 0)


def time_window(
    options: ViewOptions, start_ns: int, camera_times: np.ndarray | None
) -> tuple[int | None, int | None]:
    """[start, end) in log time selected by --start/--end/--max-frames for one recording."""
    lo = None if options.start_s is None else start_ns + round(options.start_s * 1e9)
    hi = None if options.end_s is None else start_ns + round(options.end_s * 1e9)
    if options.max_frames is not None and camera_times is not None and len(camera_times):
        first = 0 if lo is None else int(np.searchsorted(camera_times, lo, side="left"))
        stop = first + options.max_frames
        if stop < len(camera_times):
            cut = int(camera_times[stop])
            hi = cut if hi is None else min(hi, cut)
    return lo, hi


@dataclass
class ViewContext:
    """The state of one view session."""

    rec: rr.RecordingStream
    options: ViewOptions = field(default_factory=ViewOptions)
    progress: Progress = NO_PROGRESS
    logger: ColumnLogger = field(init=False)
    clips: dict[str, ClipIndex] = field(default_factory=dict)
    _static: set[str] = field(default_factory=set)

    def __post_init__(self) -> None:
        self.logger = ColumnLogger(self.rec)

    def static_once(self, entity: str, make: Callable[[], rr.AsComponents]) -> None:
        """Log styling or context data for an entity once per session (`make` builds it only
        then: building an archetype costs more than logging a row)."""
        if entity not in self._static:
            self._static.add(entity)
            self.rec.log(entity, make(), static=True)

    def advance(self, description: str, total: int) -> Advance:
        """Start showing a piece of work; what to call as it gets done."""
        self.progress.start(description, total)
        return self.progress.advance
