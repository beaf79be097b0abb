"""A segmentation pretraining set rendered by the built-in simulator: the stand-in for the public
benchmark sets the paper pretrains SegNet on before fine-tuning it on driving data ("Implementation
Detail").

Varied where the sample is not: every kind of road (desert, suburb, mountain, highway), many road
seeds, each road under any of the renderer's lightings (noon, overcast, evening, highway day,
night), seen from the Udacity cameras (center, left, right) and comma's, with traffic (and highway
jams), and the car placed off the lane centre and turned a little, as drifting cars see the road.

Never the test drives themselves: the sample's test drives (`atn_sim.sample`: suburb-test-1 and
mountain-test-1) and the closed loop (`atn_sim.closed_loop`) drive the roads `make_track(kind,
seed)` of the seed the user gave, a small number; every road here has a seed of at least
`SEED_BASE`, derived from the set's own seed, and `check_disjoint` compares the planned roads
against the test drives `plan_sample` makes for any sample seeds named. Held-out frames come from
roads of their own seeds, so a score on them is a score on unseen roads.

A sample is two frames 1/15 s apart (the Udacity recording rate; the later one carries the
labels), so the dense flow the ATN's backbone takes can be computed from it. Stored compactly in
one zip file (ZIP_STORED: JPEG and PNG compress no further): `index.json` first (format, plan,
class table, every sample's scene), then per sample `NNNNNN-prev.jpg`, `NNNNNN.jpg` (JPEG at the
Udacity simulator's quality, as the training recordings hold them) and `NNNNNN-labels.png` (class
ids of `schemas.seg_classes()`, exactly the renderer's). Fixed member times and attributes: the
same seed and sizes give the same bytes. Written clip by clip while worker processes render the
next ones, so memory stays bounded whatever the size.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import zipfile
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

import schemas
from atn_data.safe_write import atomic_path
from atn_sim.palette import LIGHTING
from atn_sim.record_udacity import SAMPLE_PERIOD_S, UNITY_JPEG_QUALITY
from atn_sim.simulation import Simulation
from atn_sim.track import KINDS, SPECS, stream_seed
from schemas.constants import SEGMENTATION_SET_FRAMES, SEGMENTATION_SET_HELDOUT_PER_KIND

FORMAT = "atn-data-segset/1"
INDEX = "index.json"
# Every road of the set has a seed >= SEED_BASE; the sample, closed loop and benchmark drive
# the seed the user passes (0 by default). Each set seed owns SEEDS_PER_SET road seeds.
SEED_BASE = 1_000_000
SEEDS_PER_SET = 10_000
NATIVE_LIGHTING = {
    "desert": "desert_noon",
    "suburb": "suburb_overcast",
    "mountain": "mountain_evening",
    "highway": "highway_day",
}
# Share of the training frames per kind of road.
KIND_SHARE = {"desert": 0.2, "suburb": 0.3, "mountain": 0.3, "highway": 0.2}
CAMERA_SHARE = {"center": 0.55, "left": 0.15, "right": 0.15, "comma": 0.15}
NATIVE_LIGHT_P = 0.5  # otherwise any of the renderer's lightings, night included
JAM_P = 0.25  # highway clips in a traffic jam
FRAMES_PER_CLIP = 24
LATERAL_SD_M, LATERAL_MAX_M = 0.45, 1.3
HEADING_SD_DEG, HEADING_MAX_DEG = 3.0, 8.0
ROAD_M = 3200.0  # generated road length (the highway's minimum is longer)
SAMPLE_MEMBERS = ("prev.jpg", "jpg", "labels.png")


@dataclass(frozen=True)
class Shot:
    """Where the car stands for one sample: arc length, offset from the lane centre (m, right
    positive), heading against the road (deg, right positive), clock (s), speed (m/s)."""

    s_m: float
    lateral_m: float
    heading_deg: float
    time_s: float
    speed_mps: float


@dataclass(frozen=True)
class SegClip:
    """One road under one light through one camera: the samples taken along it."""

    index: int
    split: str  # train | heldout
    kind: str
    road_seed: int
    lighting: str
    camera: str
    jam: bool
    shots: tuple[Shot, ...]


@dataclass(frozen=True)
class SegSetPlan:
    seed: int
    frames: int
    heldout_per_kind: int
    clips: tuple[SegClip, ...]

    def __len__(self) -> int:
        return sum(len(c.shots) for c in self.clips)

    def roads(self) -> set[tuple[str, int]]:
        """(kind, seed) of every road the set renders."""
        return {(c.kind, c.road_seed) for c in self.clips}


def _pick(rng: np.random.Generator, shares: dict[str, float]) -> str:
    names = list(shares)
    p = np.asarray([shares[n] for n in names], float)
    return names[int(rng.choice(len(names), p=p / p.sum()))]


def _shots(rng: np.random.Generator, kind: str, n: int, jam: bool) -> tuple[Shot, ...]:
    spec = SPECS[kind]
    length = max(ROAD_M, spec.min_length_m)
    s = np.sort(rng.uniform(40.0, length - 500.0, n))
    lat = np.clip(rng.normal(0.0, LATERAL_SD_M, n), -LATERAL_MAX_M, LATERAL_MAX_M)
    head = np.clip(rng.normal(0.0, HEADING_SD_DEG, n), -HEADING_MAX_DEG, HEADING_MAX_DEG)
    t = rng.uniform(0.0, 900.0, n)
    speed = rng.uniform(2.0, 5.0, n) if jam else rng.uniform(0.6, 1.0, n) * spec.speed_cap_mps
    return tuple(
        Shot(
            round(float(a), 3), round(float(b), 3), round(float(c), 3), round(float(d), 3), float(e)
        )
        for a, b, c, d, e in zip(s, lat, head, t, np.round(speed, 3), strict=True)
    )


def plan_segmentation_set(
    frames: int = SEGMENTATION_SET_FRAMES,
    heldout_per_kind: int = SEGMENTATION_SET_HELDOUT_PER_KIND,
    seed: int = 0,
    frames_per_clip: int = FRAMES_PER_CLIP,
) -> SegSetPlan:
    """The clips of a set of `frames` training samples plus `heldout_per_kind` held-out samples
    of each kind of road (native lighting, centre camera: scenery like the sample's drives, on
    roads of their own)."""
    if frames < 1 or heldout_per_kind < 0 or frames_per_clip < 1:
        raise ValueError("frames and frames per clip must be >= 1, held-out frames >= 0")
    if not 0 <= seed < (2**31 - SEED_BASE) // SEEDS_PER_SET:
        raise ValueError(f"seed must be in 0..{(2**31 - SEED_BASE) // SEEDS_PER_SET - 1}")
    rng = np.random.default_rng(stream_seed("segmentation-set", seed))
    next_seed = SEED_BASE + seed * SEEDS_PER_SET
    clips: list[SegClip] = []

    def add(split: str, kind: str, lighting: str, camera: str, n: int, jam: bool) -> None:
        nonlocal next_seed
        shots = _shots(rng, kind, n, jam)
        clips.append(SegClip(len(clips), split, kind, next_seed, lighting, camera, jam, shots))
        next_seed += 1

    lightings = sorted(LIGHTING)
    left = frames
    while left > 0:
        n = min(frames_per_clip, left)
        kind = _pick(rng, KIND_SHARE)
        native = rng.random() < NATIVE_LIGHT_P
        lighting = NATIVE_LIGHTING[kind] if native else lightings[int(rng.integers(len(lightings)))]
        camera = _pick(rng, CAMERA_SHARE)
        jam = kind == "highway" and rng.random() < JAM_P
        add("train", kind, lighting, camera, n, jam)
        left -= n
    for kind in KINDS:
        left = heldout_per_kind
        while left > 0:
            n = min(frames_per_clip, left)
            add("heldout", kind, NATIVE_LIGHTING[kind], "center", n, False)
            left -= n
    assert next_seed <= SEED_BASE + (seed + 1) * SEEDS_PER_SET, "too many clips for one set seed"
    return SegSetPlan(seed, frames, heldout_per_kind, tuple(clips))


# -- disjointness from the test drives --------------------------------------------------------


def roads_of_test_drives(sample_seeds: Iterable[int]) -> set[tuple[str, int]]:
    """(kind, seed) of the roads the sample's test drives of `sample_seeds` use (from the
    sample's own plan) and of the closed-loop drives evaluation makes with those seeds."""
    from atn_sim.sample import plan_sample

    roads: set[tuple[str, int]] = set()
    for seed in sample_seeds:
        plan = plan_sample(seed=int(seed))
        roads |= {(c.track, c.seed) for c in plan.udacity if c.track != "desert"}
        roads |= {(kind, int(seed)) for kind in ("desert", "suburb", "mountain")}
    return roads


def check_disjoint(plan: SegSetPlan, sample_seeds: Iterable[int]) -> None:
    """Raise ValueError when the set would render a road a test drive of `sample_seeds` uses."""
    shared = plan.roads() & roads_of_test_drives(sample_seeds)
    if shared:
        names = ", ".join(f"{k} seed {s}" for k, s in sorted(shared))
        raise ValueError(f"the set would render the test drives' roads: {names}")


# -- rendering --------------------------------------------------------------------------------


def clip_simulation(clip: SegClip) -> Simulation:
    """The simulation a clip is rendered from: its road, traffic, lighting; no resets."""
    sim = Simulation(clip.kind, clip.road_seed, length_m=ROAD_M, auto_reset=False)
    if clip.lighting not in LIGHTING:
        raise ValueError(f"unknown lighting {clip.lighting!r}")
    sim.scenery = dataclasses.replace(sim.scenery, lighting=clip.lighting)
    if sim.traffic is not None:
        sim.traffic.jam = clip.jam
    return sim


def render_shot(
    sim: Simulation, shot: Shot, camera: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(previous frame, frame, labels of the frame): the car put at the shot's pose and clock,
    rendered, then driven straight on for one Udacity sample period and rendered again."""
    sim.reset(shot.s_m, shot.speed_mps)
    car = sim.car
    psi = car.psi
    car.x -= shot.lateral_m * math.sin(psi)
    car.y += shot.lateral_m * math.cos(psi)
    car.psi = psi + math.radians(shot.heading_deg)
    sim.time_s = shot.time_s
    prev = sim.render(camera)
    sim.step(0.0, sim.cruise_throttle(), SAMPLE_PERIOD_S)
    return prev, sim.render(camera), sim.render_labels(camera)


def _jpeg(rgb: np.ndarray) -> bytes:
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, UNITY_JPEG_QUALITY])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def _png(labels: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", labels, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def render_clip(clip: SegClip) -> list[tuple[bytes, bytes, bytes]]:
    """Encoded (previous frame, frame, labels) of every shot of `clip`."""
    sim = clip_simulation(clip)
    out = []
    for shot in clip.shots:
        prev, frame, labels = render_shot(sim, shot, clip.camera)
        out.append((_jpeg(prev), _jpeg(frame), _png(labels)))
    return out


# -- the file ---------------------------------------------------------------------------------


def member(i: int, part: str) -> str:
    """Zip member name of part `part` (one of SAMPLE_MEMBERS) of sample `i`."""
    return f"{i:06d}-{part}" if part != "jpg" else f"{i:06d}.jpg"


def _index(plan: SegSetPlan) -> dict:
    samples = []
    for clip in plan.clips:
        scene = {k: v for k, v in asdict(clip).items() if k not in ("shots", "index")}
        for shot in clip.shots:
            samples.append({"clip": clip.index, **scene, **asdict(shot)})
    return {
        "format": FORMAT,
        "seed": plan.seed,
        "frames": plan.frames,
        "heldout_per_kind": plan.heldout_per_kind,
        "sample_period_s": SAMPLE_PERIOD_S,
        "jpeg_quality": UNITY_JPEG_QUALITY,
        "classes": [c.name for c in schemas.seg_classes()],
        "samples": samples,
    }


def _entry(name: str) -> zipfile.ZipInfo:
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_STORED
    info.external_attr = 0o644 << 16
    info.create_system = 3  # unix, whatever the machine
    return info


def _rendered(plan: SegSetPlan, workers: int) -> Iterator[list[tuple[bytes, bytes, bytes]]]:
    """Each clip's encoded samples in plan order, at most 2 x workers clips in flight."""
    if workers <= 1:
        for clip in plan.clips:
            yield render_clip(clip)
        return
    with ProcessPoolExecutor(max_workers=workers) as pool:
        pending: list[Future] = []
        clips = iter(plan.clips)
        for clip in clips:
            pending.append(pool.submit(render_clip, clip))
            if len(pending) >= 2 * workers:
                break
        while pending:
            done = pending.pop(0).result()
            nxt = next(clips, None)
            if nxt is not None:
                pending.append(pool.submit(render_clip, nxt))
            yield done


def write_segmentation_set(
    path: str | Path,
    plan: SegSetPlan,
    workers: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Render `plan` into the zip file `path` (written under a hidden temporary name, fsynced
    and renamed when complete). Refuses a path that exists."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} already exists")
    workers = workers or min(2, os.cpu_count() or 1)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED) as zf:
        index = json.dumps(_index(plan), indent=1, sort_keys=True) + "\n"
        zf.writestr(_entry(INDEX), index.encode())
        i = 0
        for encoded in _rendered(plan, workers):
            for parts in encoded:
                for part, data in zip(SAMPLE_MEMBERS, parts, strict=True):
                    zf.writestr(_entry(member(i, part)), data)
                i += 1
            if progress is not None:
                progress(len(encoded))
    return path


class SegmentationSet:
    """A set written by `write_segmentation_set`, read sample by sample.

    >>> ds = SegmentationSet("segset.zip")
    >>> prev, frame, labels = ds.arrays(ds.indices("heldout")[0])   # RGB, RGB, class ids
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._zip = zipfile.ZipFile(self.path)
            index = json.loads(self._zip.read(INDEX))
        except (OSError, zipfile.BadZipFile) as exc:
            raise ValueError(f"not a segmentation set ({exc})") from exc
        except KeyError as exc:
            raise ValueError(f"not a segmentation set (no {INDEX})") from exc
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"{INDEX} is not valid JSON ({exc})") from exc
        if not isinstance(index, dict) or index.get("format") != FORMAT:
            raise ValueError(f"not a segmentation set of this tool (format {FORMAT} expected)")
        if index.get("classes") != [c.name for c in schemas.seg_classes()]:
            raise ValueError("its class table differs from this tool's")
        self.index = index
        self.samples: list[dict] = index["samples"]
        names = set(self._zip.namelist())
        missing = [member(i, p) for i in range(len(self.samples)) for p in SAMPLE_MEMBERS]
        missing = [m for m in missing if m not in names]
        if missing:
            raise ValueError(f"{len(missing)} sample files missing (first: {missing[0]})")

    def __len__(self) -> int:
        return len(self.samples)

    def indices(self, split: str | None = None, kind: str | None = None) -> list[int]:
        return [
            i
            for i, s in enumerate(self.samples)
            if (split is None or s["split"] == split) and (kind is None or s["kind"] == kind)
        ]

    def roads(self) -> set[tuple[str, int]]:
        return {(s["kind"], int(s["road_seed"])) for s in self.samples}

    def scene(self, i: int) -> tuple[SegClip, Shot]:
        """Sample `i`'s clip (with this one shot) and shot, to render it again."""
        s = self.samples[i]
        shot = Shot(*(s[f.name] for f in dataclasses.fields(Shot)))
        clip = SegClip(
            s["clip"], s["split"], s["kind"], s["road_seed"], s["lighting"], s["camera"],
            s["jam"], (shot,),
        )  # fmt: skip
        return clip, shot

    def encoded(self, i: int) -> tuple[bytes, bytes, bytes]:
        return tuple(self._zip.read(member(i, p)) for p in SAMPLE_MEMBERS)  # type: ignore[return-value]

    def arrays(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decoded previous frame and frame (uint8 RGB (H, W, 3)) and labels (uint8 (H, W))."""
        prev_b, frame_b, lab_b = self.encoded(i)
        prev = _decode(prev_b, cv2.IMREAD_COLOR_RGB, i)
        frame = _decode(frame_b, cv2.IMREAD_COLOR_RGB, i)
        labels = _decode(lab_b, cv2.IMREAD_UNCHANGED, i)
        return prev, frame, labels

    def close(self) -> None:
        self._zip.close()

    def __getstate__(self) -> dict:
        return {"path": self.path}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["path"])


def _decode(data: bytes, flags: int, i: int) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None:
        raise ValueError(f"sample {i} does not decode")
    return img
