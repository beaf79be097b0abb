"""Paired bootstrap intervals of one row's figure against another's, over the seeds and the test
drives of an ablation: whether a lead shown by the means survives resampling what they were
measured on.

Paired: each resample draws seeds and test drives once and scores both rows on the same draw,
so what the two rows share (a hard drive, a lucky seed) cancels in their ratio or difference.
The seeds and the drives are crossed, not nested (every seed's models drive the same test
drives), so one draw of drives serves every seed of a resample, as the pigeonhole bootstrap
resamples the rows and the columns of a crossed design.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

RESAMPLES = 2000
GENERATOR_SEED = 0  # fixed: the same inputs give the same interval, to the byte
LEVEL = 0.95
_CHUNK = 250  # resamples scored at once: memory stays bounded whatever the number of drives


@dataclass(frozen=True)
class Drives:
    """One row's test split in one seed, drive by drive (a clip: the smallest whole drive):
    the squared-error sum and the frames scored, from which any pooled RMSE follows."""

    clips: tuple[str, ...]
    frames: np.ndarray
    squared_error_deg2: np.ndarray

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Drives:
        return cls(
            tuple(data["clips"]),
            np.asarray(data["frames"], np.float64),
            np.asarray(data["squared_error_deg2"], np.float64),
        )


def drives_of(per_clip: dict[str, dict[str, Any]]) -> dict[str, list]:
    """A report's per-clip metrics as table.json keeps them: each clip with scored frames, its
    frame count and squared-error sum (RMSE squared times frames: the report's own figures)."""
    clips, frames, sse = [], [], []
    for clip in sorted(per_clip):
        m = per_clip[clip]
        n, rmse = m.get("frames"), m.get("rmse_deg")
        if not n or rmse is None:
            continue
        clips.append(clip)
        frames.append(int(n))
        sse.append(float(rmse) ** 2 * int(n))
    return {"clips": clips, "frames": frames, "squared_error_deg2": sse}


@dataclass(frozen=True)
class Interval:
    """A bootstrap interval and what it was drawn over (drives None: seeds only)."""

    low: float
    high: float
    seeds: int
    drives: int | None
    resamples: int
    level: float = LEVEL

    def to_dict(self) -> dict[str, Any]:
        return {
            "low": self.low,
            "high": self.high,
            "level": self.level,
            "seeds": self.seeds,
            "drives": self.drives,
            "resamples": self.resamples,
        }

    def over(self) -> str:
        """What was resampled, in words."""
        drives = f"{self.drives} drive{'s' * (self.drives != 1)}" if self.drives else ""
        if not drives:
            return f"over {self.seeds} seeds"
        if self.seeds == 1:
            return f"over {drives} of one seed (drives only)"
        return f"over {self.seeds} seeds x {drives}"


class NoInterval(ValueError):
    """The figures do not allow an interval; the message says why, for the table."""


def _stack(per_seed: Sequence[Drives], clips: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Seeds by drives, matched by clip (each row's own frames: a longer window scores fewer)."""
    for d in per_seed:
        if d.clips != clips:
            raise NoInterval("no interval: the rows or seeds were scored on different test drives")
    sse = np.stack([d.squared_error_deg2 for d in per_seed])
    return sse, np.stack([d.frames for d in per_seed])


def _mean_rmse(
    sse: np.ndarray, n: np.ndarray, seeds: np.ndarray, weights: np.ndarray
) -> np.ndarray:
    """Per resample: the RMSE pooled over its drives (weights: each drive's draws) in each of
    its seeds, averaged over those seeds as the table's mean is."""
    pooled = np.sqrt((weights[:, None, :] * sse).sum(-1) / (weights[:, None, :] * n).sum(-1))
    return np.take_along_axis(pooled, seeds, axis=1).mean(axis=1)


def _percentiles(stats: np.ndarray, resamples: int, seeds: int, drives: int | None) -> Interval:
    tail = 100 * (1 - LEVEL) / 2
    low, high = np.percentile(stats, [tail, 100 - tail])
    return Interval(float(low), float(high), seeds, drives, resamples)


def rmse_ratio(
    a: Sequence[Drives],
    b: Sequence[Drives],
    resamples: int = RESAMPLES,
    seed: int = GENERATOR_SEED,
) -> Interval:
    """Interval of test RMSE a / b (both the mean over seeds of the RMSE pooled over drives),
    a[i] and b[i] the two rows' drives in seed i."""
    if not a or len(a) != len(b):
        raise ValueError("need both rows' drives for every seed")
    clips = a[0].clips
    if not clips:
        raise NoInterval("no interval: no scored test drives")
    sa, na = _stack(a, clips)
    sb, nb = _stack(b, clips)
    n_seeds, n_drives = sa.shape
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples)
    for lo in range(0, resamples, _CHUNK):
        r = min(_CHUNK, resamples - lo)
        seeds = rng.integers(0, n_seeds, (r, n_seeds))
        drives = rng.integers(0, n_drives, (r, n_drives))
        weights = np.zeros((r, n_drives))
        np.add.at(weights, (np.arange(r)[:, None], drives), 1.0)
        stats[lo : lo + r] = _mean_rmse(sa, na, seeds, weights) / _mean_rmse(sb, nb, seeds, weights)
    return _percentiles(stats, resamples, n_seeds, n_drives)


def difference(
    a: Sequence[float | None],
    b: Sequence[float | None],
    resamples: int = RESAMPLES,
    seed: int = GENERATOR_SEED,
) -> Interval:
    """Interval of mean(a) - mean(b) over seeds, a[i] and b[i] the two rows' figures in seed i
    (a closed-loop run per track and seed: the seed is the only unit to resample)."""
    if not a or len(a) != len(b):
        raise ValueError("need both rows' figures for every seed")
    if any(v is None for v in (*a, *b)):
        raise NoInterval("no interval: a seed lacks the figure")
    if len(a) < 2:
        raise NoInterval("no interval: one closed-loop run per track in one seed")
    diff = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    rng = np.random.default_rng(seed)
    stats = np.empty(resamples)
    for lo in range(0, resamples, _CHUNK):
        r = min(_CHUNK, resamples - lo)
        stats[lo : lo + r] = diff[rng.integers(0, len(diff), (r, len(diff)))].mean(axis=1)
    return _percentiles(stats, resamples, len(diff), None)


def verdict(interval: Interval, references: Sequence[float]) -> str:
    """Where the interval lies against each reference value (a target, parity)."""
    words = []
    for v in dict.fromkeys(references):
        where = "below" if interval.high < v else "above" if interval.low > v else "includes"
        words.append(f"{where} {v:g}")
    return ", ".join(words)
