"""The built-in sample (docs/interfaces.md, "Built-in sample"): desert training drives by six
drivers, suburb and mountain test drives in the Udacity simulator's format, and highway clips
in the Comma format with a night clip and a traffic jam. Clips are independent and seeded, so
they are recorded in parallel worker processes and the result does not depend on the order.

Two presets: `demo`, small enough for the main command to finish in minutes, and `benchmark`,
three times the driving (twice the laps per driver, longer test drives, eight Comma clips), for
tables whose rows differ by more than the seed noise.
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

# Shares of the driving minutes: desert training drives, each test track, the Comma clips.
SHARE_DESERT, SHARE_TEST, SHARE_COMMA = 0.65, 0.0625, 0.225


@dataclass(frozen=True)
class SamplePreset:
    """How big a sample is: minutes of driving in all, laps per desert driver, Comma clips
    (the first in a jam, the second at night, the rest plain day driving)."""

    name: str
    minutes: float
    laps_per_driver: int
    comma_clips: int


PRESETS = {
    # "six people, each driving the desert track twice"; four Comma clips, so that a clip-wise
    # split keeps a day clip on each side.
    "demo": SamplePreset("demo", SAMPLE_PRESET_MINUTES["demo"], 2, 4),
    # Three times the driving: 24 desert laps (recoveries in each), test drives of about
    # 2 minutes a track, six day Comma clips of about a minute besides the jam and night ones.
    "benchmark": SamplePreset("benchmark", SAMPLE_PRESET_MINUTES["benchmark"], 4, 8),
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
    lap_s = total_s * SHARE_DESERT / (len(STYLES) * laps)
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
    test_s = total_s * SHARE_TEST
    for j, track in enumerate(("suburb", "mountain")):
        udacity.append(
            UdacityClip(
                f"{track}-test-1",
                track,
                "smooth",
                test_s,
                seed=seed,
                start_s=100.0,
                started=day + timedelta(hours=3, minutes=10 * j),
            )
        )
    clip_s = total_s * SHARE_COMMA / pre.comma_clips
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
