"""Procedural, seeded roads: curvature built from straights, clothoids and arcs, elevation from
smoothed random grades, sampled every metre so lookups are array indexing.

A road is generated piece by piece from one seeded stream, so a longer road of the same kind
and seed starts with exactly the same geometry as a shorter one (a 10 km closed loop and a
3 km sample share their first 3 km).
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field

import numpy as np

from schemas.constants import MPH_TO_MPS

KINDS = ("desert", "suburb", "mountain", "highway")
DS_M = 1.0  # sample spacing of the centre line


@dataclass(frozen=True)
class RoadSpec:
    """Everything that makes one kind of road: plan curvature, grades, cross-section, speeds."""

    kind: str
    min_length_m: float
    radius_m: tuple[float, float]  # arc radius range
    arc_m: tuple[float, float]  # arc length range
    clothoid_m: tuple[float, float]  # transition length range
    straight_m: tuple[float, float]
    straight_prob: float  # chance of a straight between two curves
    grade_max: float  # largest sustained grade (rise over run)
    grade_len_m: tuple[float, float]  # length of one grade stretch
    lane_width_m: float
    lanes_fwd: int  # lanes in the driving direction, right of the reference line
    lanes_back: int  # oncoming lanes, left of the reference line
    ego_lane: int  # 0 = the forward lane next to the reference line
    parking_m: float  # parking strip beyond the outer lanes (0 = none)
    shoulder_m: float  # paved or gravel shoulder beyond the parking strip
    speed_cap_mps: float
    lat_accel_mps2: float  # comfortable lateral acceleration for the speed profile
    heading_span_deg: float  # the road keeps within this of its mean direction (no loops)
    # Now and then a tighter bend among the curves (0 = never): radius, arc, transition.
    tight_prob: float = 0.0
    tight_radius_m: tuple[float, float] = (0.0, 0.0)
    tight_arc_m: tuple[float, float] = (0.0, 0.0)
    tight_clothoid_m: tuple[float, float] = (0.0, 0.0)
    tight_gap_m: tuple[float, float] = (0.0, math.inf)  # least and most road between two


def _spec(kind: str, **kw) -> RoadSpec:
    return RoadSpec(kind=kind, **kw)


SPECS: dict[str, RoadSpec] = {
    # Training track: a wide two-lane road through sand, almost flat; mostly gentle curves,
    # and every 300-600 m a tighter bend (22-42 m: 4-7 road-wheel degrees held, taken
    # slower) where keyboard drivers tap up to 10-15 degrees, as on the Udacity desert track.
    "desert": _spec(
        "desert",
        min_length_m=3200,
        radius_m=(200, 550),
        arc_m=(25, 100),
        clothoid_m=(20, 50),
        straight_m=(30, 120),
        straight_prob=0.45,
        grade_max=0.015,
        grade_len_m=(200, 500),
        lane_width_m=4.2,
        lanes_fwd=1,
        lanes_back=1,
        ego_lane=0,
        parking_m=0.0,
        shoulder_m=1.2,
        speed_cap_mps=30 * MPH_TO_MPS,
        lat_accel_mps2=2.2,
        heading_span_deg=110,
        tight_prob=0.2,
        tight_radius_m=(22, 42),
        tight_arc_m=(5, 25),
        tight_clothoid_m=(14, 24),
        tight_gap_m=(300.0, 600.0),
    ),
    # Test track: two lanes with parking strips, residential bends (50-150 m, sharper and
    # far more of them than the desert's), small hills.
    "suburb": _spec(
        "suburb",
        min_length_m=3200,
        radius_m=(50, 150),
        arc_m=(40, 160),
        clothoid_m=(25, 60),
        straight_m=(50, 220),
        straight_prob=0.6,
        grade_max=0.035,
        grade_len_m=(120, 300),
        lane_width_m=4.0,
        lanes_fwd=1,
        lanes_back=1,
        ego_lane=0,
        parking_m=2.3,
        shoulder_m=0.0,
        speed_cap_mps=30 * MPH_TO_MPS,
        lat_accel_mps2=2.2,
        heading_span_deg=120,
    ),
    # Test track: narrow two-lane road, tight alternating curves, long steep grades.
    "mountain": _spec(
        "mountain",
        min_length_m=3200,
        radius_m=(40, 120),
        arc_m=(30, 110),
        clothoid_m=(20, 45),
        straight_m=(20, 110),
        straight_prob=0.35,
        grade_max=0.075,
        grade_len_m=(250, 600),
        lane_width_m=3.9,
        lanes_fwd=1,
        lanes_back=1,
        ego_lane=0,
        parking_m=0.0,
        shoulder_m=0.8,
        speed_cap_mps=30 * MPH_TO_MPS,
        lat_accel_mps2=2.6,
        heading_span_deg=150,
    ),
    # Comma-like: three lanes each way, highway speeds, curves like the Bay Area freeways
    # comma's clips were driven on (I-280: radii down to a few hundred metres), so a clip of a
    # minute holds a bend or two and the steering wheel moves by several degrees.
    "highway": _spec(
        "highway",
        min_length_m=6000,
        radius_m=(300, 1000),
        arc_m=(150, 450),
        clothoid_m=(80, 180),
        straight_m=(100, 500),
        straight_prob=0.35,
        grade_max=0.02,
        grade_len_m=(400, 900),
        lane_width_m=3.7,
        lanes_fwd=3,
        lanes_back=0,
        ego_lane=1,
        parking_m=0.0,
        shoulder_m=3.0,
        speed_cap_mps=33.0,
        lat_accel_mps2=1.6,
        heading_span_deg=80,
    ),
}


def stream_seed(*parts: object) -> int:
    """A stable 32-bit seed from names and numbers (Python's hash() is salted per process)."""
    return zlib.crc32("/".join(str(p) for p in parts).encode())


@dataclass
class Track:
    """A sampled road: centre-line arrays every DS_M metres plus the spec it was made from."""

    spec: RoadSpec
    seed: int
    s: np.ndarray  # arc length, m
    x: np.ndarray  # plan position, m (y points to the right of x: positive turns are right)
    y: np.ndarray
    z: np.ndarray  # elevation, m
    psi: np.ndarray  # plan heading, rad, positive turning right
    kappa: np.ndarray  # curvature, 1/m, positive bending right
    grade: np.ndarray  # dz/ds
    speed_mps: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.speed_mps is None:
            self.speed_mps = speed_profile(self.kappa, self.spec)
        # Plain-float copies: scalar lookups in the physics loop are faster and give floats.
        self._lists = (self.x.tolist(), self.y.tolist(), self.z.tolist(), self.psi.tolist())
        self._scalar = {
            "grade": self.grade.tolist(),
            "speed": self.speed_mps.tolist(),
            "kappa": self.kappa.tolist(),
            "z": self.z.tolist(),
        }

    @property
    def kind(self) -> str:
        return self.spec.kind

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    @property
    def lane_center_m(self) -> float:
        """Offset of the ego lane's centre from the reference line, positive right."""
        return (self.spec.ego_lane + 0.5) * self.spec.lane_width_m

    def index(self, s: float) -> tuple[int, float]:
        """Sample index below `s` and the fraction towards the next one (s clamped)."""
        f = min(max(s / DS_M, 0.0), len(self.s) - 1.000001)
        i = int(f)
        return i, f - i

    def frame(self, s: float) -> tuple[float, float, float, float]:
        """Centre-line point and heading at `s`: (x, y, z, psi), linear between samples."""
        i, a = self.index(s)
        b = 1.0 - a
        x, y, z, psi = self._lists
        return (
            b * x[i] + a * x[i + 1],
            b * y[i] + a * y[i + 1],
            b * z[i] + a * z[i + 1],
            b * psi[i] + a * psi[i + 1],
        )

    def value(self, name: str, s: float) -> float:
        """Linear interpolation at `s` of one of the per-sample signals: grade, speed, kappa, z."""
        i, a = self.index(s)
        arr = self._scalar[name]
        return (1.0 - a) * arr[i] + a * arr[i + 1]

    def frames(self, s: np.ndarray) -> tuple[np.ndarray, ...]:
        """Vectorised `frame`: x, y, z, psi at every s."""
        f = np.clip(s / DS_M, 0.0, len(self.s) - 1.000001)
        i = f.astype(np.int64)
        a = f - i
        b = 1.0 - a
        return (
            b * self.x[i] + a * self.x[i + 1],
            b * self.y[i] + a * self.y[i + 1],
            b * self.z[i] + a * self.z[i + 1],
            b * self.psi[i] + a * self.psi[i + 1],
        )

    def locate(self, px: float, py: float, s_hint: float) -> tuple[float, float]:
        """Arc length and signed lateral offset (positive right) of a plan point near s_hint."""
        s = s_hint
        for _ in range(3):
            x, y, _z, psi = self.frame(s)
            c, sn = math.cos(psi), math.sin(psi)
            along = (px - x) * c + (py - y) * sn
            s = min(max(s + along, 0.0), self.length_m)
            if abs(along) < 1e-4:
                break
        x, y, _z, psi = self.frame(s)
        lateral = -(px - x) * math.sin(psi) + (py - y) * math.cos(psi)
        return s, lateral


def speed_profile(kappa: np.ndarray, spec: RoadSpec, decel_mps2: float = 1.2) -> np.ndarray:
    """Target speed along the road: capped, slow enough for each curve, braking in advance."""
    v = np.minimum(
        spec.speed_cap_mps, np.sqrt(spec.lat_accel_mps2 / np.maximum(np.abs(kappa), 1e-6))
    )
    # Backward pass: reach each curve's speed with a gentle deceleration (v^2 = v0^2 + 2 a d).
    out = v.copy()
    for i in range(len(out) - 2, -1, -1):
        out[i] = min(out[i], math.sqrt(out[i + 1] ** 2 + 2 * decel_mps2 * DS_M))
    # Forward pass: accelerate out of curves no harder than 1.5 m/s^2.
    for i in range(1, len(out)):
        out[i] = min(out[i], math.sqrt(out[i - 1] ** 2 + 2 * 1.5 * DS_M))
    return out


def _curvature(spec: RoadSpec, rng: np.random.Generator, length_m: float) -> np.ndarray:
    """Piecewise-linear curvature: straight, clothoid in, arc, clothoid out, repeated."""
    pieces: list[np.ndarray] = [np.zeros(int(80 / DS_M))]  # start on a straight
    total = len(pieces[0])
    heading = 0.0
    limit = math.radians(spec.heading_span_deg)
    last_tight = 0.0
    while total * DS_M < length_m:
        if rng.random() < spec.straight_prob:
            n = int(rng.uniform(*spec.straight_m) / DS_M)
            pieces.append(np.zeros(n))
            total += n
        # Roads without tight bends draw nothing for them: their geometry stays as it was.
        tight = spec.tight_prob > 0 and rng.random() < spec.tight_prob
        since = total * DS_M - last_tight
        tight = (tight and since >= spec.tight_gap_m[0]) or since > spec.tight_gap_m[1]
        if tight:
            last_tight = total * DS_M
        radius = rng.uniform(*(spec.tight_radius_m if tight else spec.radius_m))
        arc = rng.uniform(*(spec.tight_arc_m if tight else spec.arc_m))
        trans = rng.uniform(*(spec.tight_clothoid_m if tight else spec.clothoid_m))
        turn = (arc + trans) / radius  # heading change of the curve
        sign = 1.0 if rng.random() < 0.5 else -1.0
        if abs(heading + sign * turn) > limit:  # keep the road progressing: no loops, no crossings
            sign = -sign
        if abs(heading + sign * turn) > limit:
            arc = max(0.0, (limit - abs(heading)) * radius - trans) * 0.9
            turn = (arc + trans) / radius
            sign = -math.copysign(1.0, heading) if heading else sign
        k = sign / radius
        nt, na = max(int(trans / DS_M), 1), int(arc / DS_M)
        ramp_in = np.linspace(0.0, k, nt, endpoint=False)
        ramp_out = np.linspace(k, 0.0, nt, endpoint=False)
        curve = np.concatenate([ramp_in, np.full(na, k), ramp_out])
        heading += float(curve.sum()) * DS_M
        pieces.append(curve)
        total += len(curve)
    return np.concatenate(pieces)


def _grades(spec: RoadSpec, rng: np.random.Generator, n: int) -> np.ndarray:
    """Sustained climbs and descents with smooth vertical curves between them."""
    out = np.zeros(n)
    i = int(120 / DS_M)  # flat start
    while i < n:
        length = int(rng.uniform(*spec.grade_len_m) / DS_M)
        out[i : i + length] = rng.uniform(-spec.grade_max, spec.grade_max)
        i += length
    width = int(80 / DS_M)  # vertical curve length
    kernel = np.hanning(width)
    kernel /= kernel.sum()
    return np.convolve(out, kernel, mode="same")


def make_track(kind: str, seed: int = 0, length_m: float | None = None) -> Track:
    """The road of `kind` for `seed`, at least `length_m` long (default: the kind's minimum)."""
    if kind not in SPECS:
        raise ValueError(f"unknown track {kind!r}; choose one of {', '.join(KINDS)}")
    spec = SPECS[kind]
    length = max(spec.min_length_m, float(length_m or 0.0))
    # Separate streams so the grade profile does not shift when the plan gets longer.
    plan_rng = np.random.default_rng(stream_seed("plan", kind, seed))
    kappa = _curvature(spec, plan_rng, length + 400.0)
    grade_rng = np.random.default_rng(stream_seed("grade", kind, seed))
    grade = _grades(spec, grade_rng, len(kappa))
    psi = np.concatenate([[0.0], np.cumsum((kappa[:-1] + kappa[1:]) * 0.5 * DS_M)])
    # Trapezoid integration of heading to position: mean heading over each step.
    mid = (psi[:-1] + psi[1:]) * 0.5
    x = np.concatenate([[0.0], np.cumsum(np.cos(mid) * DS_M)])
    y = np.concatenate([[0.0], np.cumsum(np.sin(mid) * DS_M)])
    z = np.concatenate([[0.0], np.cumsum((grade[:-1] + grade[1:]) * 0.5 * DS_M)])
    s = np.arange(len(kappa)) * DS_M
    return Track(spec, seed, s, x, y, z, psi, kappa, grade)
