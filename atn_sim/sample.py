"""The built-in sample (docs/interfaces.md, "Built-in sample"): desert training drives by six
drivers; suburb and mountain test drives by several drivers through the test roads' curves;
validation drives on other roads of the same kinds (the roads every choice of a benchmark is
made on, never the test roads); highway clips in the Comma format with a night clip and a
traffic jam, all in the Udacity simulator's or comma's format. Clips are independent and
seeded, so they are recorded in parallel worker processes and the result does not depend on
the order.

Two presets: `demo`, small enough for the main command to finish in minutes, and `benchmark`,
with twice the laps per driver, ten minutes of test driving per test track and eight Comma
clips, for tables whose rows differ by more than the seed noise.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

from atn_data.safe_write import atomic_write
from atn_sim.driver import STYLES
from atn_sim.record_comma import CommaClip, write_comma
from atn_sim.record_udacity import SAMPLE_PERIOD_S, UdacityClip, write_udacity
from atn_sim.track import make_track, stream_seed
from schemas.constants import SAMPLE_PRESET_MINUTES

TEST_TRACKS = ("suburb", "mountain")
# Validation drives use roads of these seeds past the sample's own (the test roads', which the
# closed loop also drives with small seeds); the pretraining set's roads lie far above.
VAL_ROAD_OFFSET = 500
CURVE_SEARCH_STEP_M = 20.0  # spacing of the start positions tried for a test drive


@dataclass(frozen=True)
class SamplePreset:
    """How big a sample is: minutes of driving in all, laps per desert driver, the drivers of
    each test track's and validation road's drives, Comma clips (the first in a jam, the second
    at night, the rest plain day driving), and the shares of the minutes each part gets."""

    name: str
    minutes: float
    laps_per_driver: int
    comma_clips: int
    test_styles: tuple[str, ...]
    val_styles: tuple[str, ...]
    share_desert: float
    share_test: float  # per test track, all its drives together
    share_val: float  # per test kind, on the validation road
    share_comma: float

    def __post_init__(self) -> None:
        parts = len(TEST_TRACKS)
        total = self.share_desert + parts * (self.share_test + self.share_val) + self.share_comma
        if abs(total - 1.0) > 1e-9:
            raise ValueError(f"preset {self.name}: shares sum to {total}, not 1")


PRESETS = {
    # "six people, each driving the desert track twice"; three test drivers per test track (the
    # mouse driver and two keyboard drivers), two validation drives per kind; six Comma clips
    # (four of day driving), so that a clip-wise split keeps day clips on each side.
    "demo": SamplePreset(
        "demo",
        SAMPLE_PRESET_MINUTES["demo"],
        laps_per_driver=2,
        comma_clips=6,
        test_styles=("smooth", "keyboard", "late"),
        val_styles=("smooth", "keyboard"),
        share_desert=0.48125,
        share_test=0.065625,
        share_val=0.04375,
        share_comma=0.3,
    ),
    # 24 desert laps (recoveries in each), ten minutes of test driving per test track by four
    # drivers, five minutes per kind on validation roads, six day Comma clips of about a minute
    # besides the jam and night ones.
    "benchmark": SamplePreset(
        "benchmark",
        SAMPLE_PRESET_MINUTES["benchmark"],
        laps_per_driver=4,
        comma_clips=8,
        test_styles=("smooth", "keyboard", "late", "cautious"),
        val_styles=("smooth", "nervous", "keyboard", "sporty"),
        share_desert=0.3801,
        share_test=0.1627,
        share_val=0.0814,
        share_comma=0.1317,
    ),
}
DEFAULT_PRESET = "demo"
DEFAULT_MINUTES = PRESETS[DEFAULT_PRESET].minutes


@dataclass(frozen=True)
class SamplePlan:
    """Every clip of a sample."""

    minutes: float
    seed: int
    udacity: tuple[UdacityClip, ...]
    comma: tuple[CommaClip, ...]
    preset: str = DEFAULT_PRESET

    def frames(self) -> int:
        """Expected camera frames (Udacity rows + Comma frames), for progress bars."""
        rows = sum(c.duration_s / (SAMPLE_PERIOD_S + 0.0105) for c in self.udacity)
        return int(rows + sum(c.duration_s * 20 for c in self.comma))


def _comma_name(rng: np.random.Generator, night: bool) -> str:
    """A clip name like comma's (the local time the clip starts): evening for night clips."""
    day = datetime(2016, 1, 20) + timedelta(days=int(rng.integers(0, 140)))
    hours = (20 * 3600, 23 * 3600) if night else (8 * 3600, 17 * 3600)
    t = day + timedelta(seconds=int(rng.integers(*hours)))
    return t.strftime("%Y-%m-%d--%H-%M-%S")


def plan_sample(
    minutes: float | None = None, seed: int = 0, preset: str = DEFAULT_PRESET
) -> SamplePlan:
    """The clips of a sample of about `minutes` minutes of driving in all (default: the
    preset's), laid out as `preset` says."""
    if preset not in PRESETS:
        raise ValueError(f"preset must be one of {', '.join(PRESETS)}, not {preset!r}")
    pre = PRESETS[preset]
    minutes = pre.minutes if minutes is None else minutes
    if not (minutes > 0 and math.isfinite(minutes)):
        raise ValueError(f"minutes must be a positive number, not {minutes}")
    rng = np.random.default_rng(stream_seed("sample", seed))
    total_s = minutes * 60.0
    desert = make_track("desert", seed)
    udacity: list[UdacityClip] = []
    day = datetime(2017, 3, 14, 9, 30) + timedelta(days=int(rng.integers(0, 200)))
    laps = pre.laps_per_driver
    lap_s = total_s * pre.share_desert / (len(STYLES) * laps)
    usable = desert.length_m - 600.0
    for d, style in enumerate(STYLES):
        for lap in range(laps):
            k = d * laps + lap
            start = (k * usable / (len(STYLES) * laps) + rng.uniform(0, 50)) % usable
            udacity.append(
                UdacityClip(
                    f"desert-driver{d + 1}-lap{lap + 1}",
                    "desert",
                    style.name,
                    lap_s,
                    seed=seed,
                    start_s=start,
                    started=day + timedelta(minutes=7 * k),
                )
            )
    for j, track in enumerate(TEST_TRACKS):
        later = day + timedelta(hours=3, minutes=30 * j)
        udacity += _curve_drives(
            f"{track}-test", track, seed, pre.test_styles, total_s * pre.share_test, later
        )
        udacity += _curve_drives(
            f"{track}-val",
            track,
            seed + VAL_ROAD_OFFSET,
            pre.val_styles,
            total_s * pre.share_val,
            later + timedelta(minutes=15),
        )
    clip_s = total_s * pre.share_comma / pre.comma_clips
    comma = []
    for j in range(pre.comma_clips):
        night = j == 1
        jam = (0.2 * clip_s, 0.85 * clip_s) if j == 0 else None
        comma.append(
            CommaClip(
                _comma_name(rng, night),
                clip_s,
                seed=seed + j,
                night=night,
                jam=jam,
                start_s=300.0 + 1500.0 * j,
                style=("smooth", "late", "cautious", "sporty")[j % 4],
            )
        )
    return SamplePlan(minutes, seed, tuple(udacity), tuple(comma), preset)


def _curve_drives(
    prefix: str,
    track: str,
    road_seed: int,
    styles: tuple[str, ...],
    total_s: float,
    started: datetime,
) -> list[UdacityClip]:
    """One drive per style on road `road_seed`, `total_s` seconds in all, each on its own
    stretch of road chosen for its curves: a test drive on a straight measures only how well a
    model steers straight on, which the constant predictor does best."""
    each_s = total_s / len(styles)
    span_m = each_s * float(np.mean(make_track(track, road_seed).speed_mps)) + 50.0
    road = make_track(track, road_seed, length_m=2.0 * len(styles) * span_m + 400.0)
    starts = _curviest_starts(road.kappa, span_m, len(styles))
    return [
        UdacityClip(
            f"{prefix}-{k + 1}",
            track,
            style,
            each_s,
            seed=road_seed,
            start_s=start,
            started=started + timedelta(minutes=4 * k),
        )
        for k, (style, start) in enumerate(zip(styles, starts, strict=True))
    ]


def _curviest_starts(kappa: np.ndarray, span_m: float, n: int) -> list[float]:
    """Start positions (m) of `n` stretches of `span_m` that do not overlap, most curved first
    (mean |curvature|), taken from the start of the road on; a road too short for them all is
    driven on from where the last stretch ends, as a longer road continues the same way."""
    window = max(1, int(round(span_m)))
    steps = max(1, int(CURVE_SEARCH_STEP_M))
    usable = len(kappa) - window
    if usable <= 0:
        return [i * span_m for i in range(n)]
    cum = np.concatenate([[0.0], np.cumsum(np.abs(kappa))])
    cand = np.arange(50, usable, steps)
    if cand.size == 0:
        cand = np.array([0])
    score = cum[cand + window] - cum[cand]
    chosen: list[int] = []
    for i in np.argsort(-score, kind="stable").tolist():
        c = int(cand[i])
        if all(abs(c - o) >= window for o in chosen):
            chosen.append(c)
        if len(chosen) == n:
            break
    end = max(chosen) + window if chosen else 0
    while len(chosen) < n:
        chosen.append(end)
        end += window
    return [float(c) for c in chosen]


def _run(job: tuple[str, object], out: str) -> tuple[str, int]:
    kind, clip = job
    if kind == "udacity":
        folder = write_udacity(Path(out) / "udacity", clip)  # type: ignore[arg-type]
        with open(folder / "driving_log.csv", encoding="utf-8") as f:
            return clip.name, sum(1 for _ in f)  # type: ignore[attr-defined]
    write_comma(Path(out) / "comma", clip)  # type: ignore[arg-type]
    return clip.name, int(round(clip.duration_s * 20))  # type: ignore[attr-defined]


def write_sample(
    out: str | Path,
    minutes: float | None = None,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
    preset: str = DEFAULT_PRESET,
) -> SamplePlan:
    """Write the sample under `out` (udacity/<clip>/, comma/{camera,log}/<clip>.h5 and a
    sample.json listing the plan). Refuses a folder that already holds a sample."""
    out = Path(out).resolve()
    for sub in ("udacity", "comma"):
        if (out / sub).exists():
            raise FileExistsError(f"{out / sub} already exists")
    plan = plan_sample(minutes, seed, preset)
    (out / "udacity").mkdir(parents=True)
    (out / "comma").mkdir()
    # Longest first, so the two workers finish together.
    jobs = [("comma", c) for c in plan.comma] + [("udacity", c) for c in plan.udacity]
    jobs.sort(key=lambda j: -j[1].duration_s * (3.0 if j[0] == "udacity" else 1.0))
    workers = workers or min(len(jobs), os.cpu_count() or 1)
    if workers <= 1:
        for job in jobs:
            _name, n = _run(job, str(out))
            if progress:
                progress(n)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futs = [pool.submit(_run, job, str(out)) for job in jobs]
            for fut in as_completed(futs):
                _name, n = fut.result()
                if progress:
                    progress(n)
    manifest = {
        "preset": plan.preset,
        "minutes": plan.minutes,
        "seed": seed,
        "udacity": [{**asdict(c), "started": c.started.isoformat()} for c in plan.udacity],
        "comma": [asdict(c) for c in plan.comma],
    }
    text = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    atomic_write(out / "sample.json", text.encode("utf-8"))
    return plan
