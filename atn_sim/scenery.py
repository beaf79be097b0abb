"""What stands along each kind of road: the cross-section (surfaces, curbs, walls, markings),
roadside objects (trees, buildings, parked cars, pedestrians, traffic lights, rocks), and the
far silhouette on the horizon. Seeded per 200 m block, so longer roads keep their prefix.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from atn_sim.track import Track, stream_seed

BLOCK_M = 200.0

# Object kinds (codes in Objects.kind).
TREE, CONIFER, CACTUS, BOULDER, BUILDING, PARKED_CAR, PEDESTRIAN, SIGNAL = range(8)
CAR_COLOURS = ("car_red", "car_blue", "car_white", "car_black")
WALLS = ("wall_a", "wall_b", "wall_c")
SHIRTS = ("shirt_a", "shirt_b")


@dataclass(frozen=True)
class Strip:
    """A band of surface along the road between two lateral offsets (positive right of the
    reference line), each at a height above the road; `alt` alternates every `period_m / 2`."""

    a_m: float
    b_m: float
    mat: str
    alt: str | None = None
    period_m: float = 0.0
    za_m: float = 0.0
    zb_m: float = 0.0
    when: str = "always"  # always | curve | straight | wall_right | wall_left


@dataclass(frozen=True)
class Line:
    """A painted line at a lateral offset; dashed when dash_m > 0."""

    offset_m: float
    width_m: float
    mat: str
    dash_m: float = 0.0
    gap_m: float = 0.0


@dataclass
class Objects:
    """Roadside objects as parallel arrays, sorted by arc length."""

    kind: np.ndarray  # int8 codes
    s: np.ndarray  # arc length of the object's near end, m
    lat: np.ndarray  # lateral offset of its centre (buildings: of the facade), m
    size: np.ndarray  # (n, 3): length along road, width, height (meaning per kind)
    mat: np.ndarray  # int16 index into the kind's material tuple
    phase: np.ndarray  # float: traffic-light phase, walking phase, ...

    @classmethod
    def empty(cls) -> Objects:
        return cls(
            np.zeros(0, np.int8),
            np.zeros(0),
            np.zeros(0),
            np.zeros((0, 3)),
            np.zeros(0, np.int16),
            np.zeros(0),
        )


@dataclass
class Scenery:
    """Everything the renderer draws for one track besides the road plan and traffic."""

    lighting: str
    base_ground: str  # what the ground beyond the strips is made of
    strips: tuple[Strip, ...]
    lines: tuple[Line, ...]
    objects: Objects
    silhouettes: tuple[tuple[str, np.ndarray], ...]  # (material, heights in px per 0.25 deg)
    masks: dict[str, np.ndarray] = field(default_factory=dict)  # per-sample booleans for `when`
    view_m: float = 300.0
    shadows: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # s0, s1, lat0, lat1


def _silhouette(
    rng: np.random.Generator, peak_px: float, rough: float, base_px: float
) -> np.ndarray:
    """A 360-degree horizon profile (px above the horizon per 0.25 deg bin) from random sines."""
    ang = np.arange(1440) * (2 * math.pi / 1440)
    h = np.full(1440, base_px)
    for k in (1, 2, 3, 5, 8, 13, 21, 34, 55):
        amp = peak_px / (k**rough)
        h += amp * np.maximum(0.0, np.sin(k * ang + rng.uniform(0, 2 * math.pi)))
    return np.clip(h, 0.0, None)


def _masks(track: Track) -> dict[str, np.ndarray]:
    k = np.convolve(track.kappa, np.ones(60) / 60, mode="same")
    curve = np.abs(k) > 1.0 / 900.0
    # Mountain roads are cut into the slope on the inside of bends: the wall is on that side.
    side = np.sign(np.convolve(track.kappa, np.ones(301) / 301, mode="same"))
    wall_right = side >= 0
    return {
        "always": np.ones_like(curve),
        "curve": curve,
        "straight": ~curve,
        "wall_right": wall_right,
        "wall_left": ~wall_right,
    }


def _objects_in_blocks(track: Track, place) -> Objects:
    """Run `place(rng, s0, s1, out)` for every block; each block has its own seeded stream."""
    rows: list[tuple] = []
    n_blocks = int(math.ceil(track.length_m / BLOCK_M))
    for b in range(n_blocks):
        rng = np.random.default_rng(stream_seed("scenery", track.kind, track.seed, b))
        place(rng, b * BLOCK_M, min((b + 1) * BLOCK_M, track.length_m), rows)
    if not rows:
        return Objects.empty()
    rows.sort(key=lambda r: r[1])
    kind, s, lat, size, mat, phase = zip(*rows, strict=True)
    return Objects(
        np.array(kind, np.int8),
        np.array(s, float),
        np.array(lat, float),
        np.array(size, float).reshape(-1, 3),
        np.array(mat, np.int16),
        np.array(phase, float),
    )


def _clear_of_road(track: Track, s: float, lat: float, half_m: float) -> bool:
    """True when a point placed at (s, lat) keeps `half_m` from the road centre line nearby.

    On the inside of a tight bend an offset point can land on the road further along."""
    x, y, _z, psi = track.frame(s)
    px, py = x - lat * math.sin(psi), y + lat * math.cos(psi)
    i0, i1 = max(0, int(s) - 120), min(len(track.s), int(s) + 120)
    d2 = (track.x[i0:i1] - px) ** 2 + (track.y[i0:i1] - py) ** 2
    return float(d2.min()) > half_m**2


def _desert(track: Track) -> Scenery:
    lane = track.spec.lane_width_m
    w = 2 * lane  # road width; the reference line is the dashed centre line
    e = lane  # road edge
    strips = (
        Strip(-e - 0.7, -e, "curb_red", "curb_white", 4.0, when="curve"),
        Strip(e, e + 0.7, "curb_red", "curb_white", 4.0, when="curve"),
        Strip(-e - 0.7, -e, "sand_dark", when="straight"),
        Strip(e, e + 0.7, "sand_dark", when="straight"),
        Strip(-e - 14.0, -e - 0.7, "sand", "sand_dark", 12.0),
        Strip(e + 0.7, e + 16.0, "sand", "sand_dark", 12.0),
        Strip(-e, e, "asphalt", "asphalt_dark", 16.0),
    )
    lines = (
        Line(-e + 0.35, 0.15, "line_white"),
        Line(e - 0.35, 0.15, "line_white"),
        Line(0.0, 0.13, "line_yellow", 4.0, 8.0),
    )

    def place(rng, s0, s1, rows):
        for _ in range(rng.poisson(10)):
            s = rng.uniform(s0, s1)
            side = rng.choice([-1.0, 1.0])
            lat = side * rng.uniform(w / 2 + 3.0, 45.0)
            if not _clear_of_road(track, s, lat, w / 2 + 2.5):
                continue
            if rng.random() < 0.45:
                h = rng.uniform(1.5, 4.0)
                rows.append((CACTUS, s, lat, (0.5, 0.5, h), 0, rng.random()))
            else:
                r = rng.uniform(0.6, 3.5)
                rows.append((BOULDER, s, lat, (r, r, r * rng.uniform(0.5, 0.9)), 0, rng.random()))

    rng = np.random.default_rng(stream_seed("sky", track.kind, track.seed))
    sil = (("far_terrain", _silhouette(rng, 9.0, 0.6, 1.5)),)
    return Scenery(
        "desert_noon",
        "sand",
        strips,
        lines,
        _objects_in_blocks(track, place),
        sil,
        _masks(track),
        view_m=380.0,
    )


def _suburb(track: Track) -> Scenery:
    lane, park = track.spec.lane_width_m, track.spec.parking_m
    edge = lane + park  # kerb line

    def band(sgn: float, a: float, b: float, *args, **kw) -> Strip:
        lo, hi = sorted((sgn * a, sgn * b))
        return Strip(lo, hi, *args, **kw)

    strips = []
    for sgn in (-1.0, 1.0):
        strips += [
            band(sgn, edge, edge + 0.25, "kerb"),
            band(sgn, edge + 0.25, edge + 3.0, "pavement", "pavement_dark", 4.0),
            band(sgn, edge + 3.0, edge + 9.0, "grass", "grass_dark", 8.0),
        ]
        # Parking bays in block paving, one bay light and the next dark: the carriageway's
        # asphalt ends at the lane's edge line, as the desert's does. Asphalt on to the kerb
        # reads to a model trained on the desert as a road twice as wide, and it drifts.
        if park > 0:
            strips.append(band(sgn, lane, edge, "paving", "paving_dark", 10.0))
    strips.append(Strip(-lane, lane, "asphalt", "asphalt_dark", 24.0))
    lines = (
        Line(-0.12, 0.1, "line_yellow"),
        Line(0.12, 0.1, "line_yellow"),
        Line(-lane + 0.1, 0.15, "line_white"),  # lane edge; the parking strip lies beyond
        Line(lane - 0.1, 0.15, "line_white"),
    )

    def place(rng, s0, s1, rows):
        s = s0 + rng.uniform(0, 8)
        for sgn in (-1.0, 1.0):  # houses on both sides, one after another
            s = s0 + rng.uniform(0, 10)
            while s < s1:
                length = rng.uniform(10, 22)
                setback = edge + 9.0 + rng.uniform(0.0, 6.0)
                height = rng.uniform(5.0, 11.0)
                if _clear_of_road(track, s + length / 2, sgn * (setback + 4), setback - 2):
                    mat = int(rng.integers(len(WALLS)))
                    rows.append((BUILDING, s, sgn * setback, (length, 9.0, height), mat, sgn))
                s += length + rng.uniform(4, 14)
            for _ in range(rng.poisson(7)):  # street trees on the verge
                st = rng.uniform(s0, s1)
                lat = sgn * (edge + rng.uniform(3.6, 8.0))
                h = rng.uniform(2.0, 3.5)
                rows.append((TREE, st, lat, (rng.uniform(1.8, 3.2), 0.35, h), 0, rng.random()))
            for _ in range(rng.poisson(3)):  # parked cars in the parking strip
                sc = rng.uniform(s0, s1)
                lat = sgn * (lane + park / 2 + 0.1)
                mat = int(rng.integers(len(CAR_COLOURS)))
                rows.append((PARKED_CAR, sc, lat, (4.5, 1.8, 1.45), mat, sgn))
            for _ in range(rng.poisson(2.5)):  # pedestrians on the pavement
                sp = rng.uniform(s0, s1)
                lat = sgn * (edge + rng.uniform(0.8, 2.6))
                rows.append(
                    (
                        PEDESTRIAN,
                        sp,
                        lat,
                        (0.4, 0.5, rng.uniform(1.6, 1.9)),
                        int(rng.integers(len(SHIRTS))),
                        rng.random(),
                    )
                )
        if rng.random() < 0.5 and s1 - s0 > 60:  # a signal at the kerb on the right
            sl = rng.uniform(s0 + 20, s1 - 20)
            rows.append((SIGNAL, sl, edge + 0.6, (0.35, 0.35, 4.2), 0, rng.uniform(0, 40)))

    rng = np.random.default_rng(stream_seed("sky", track.kind, track.seed))
    sil = (
        ("far_buildings", _silhouette(rng, 10.0, 0.2, 3.0)),
        ("far_trees", _silhouette(rng, 6.0, 0.5, 5.0)),
    )
    return Scenery(
        "suburb_overcast",
        "grass",
        tuple(strips),
        lines,
        _objects_in_blocks(track, place),
        sil,
        _masks(track),
        view_m=300.0,
    )


def _mountain(track: Track) -> Scenery:
    lane, sh = track.spec.lane_width_m, track.spec.shoulder_m
    e = lane + sh
    strips = (
        # Inside of the bend: the road is cut into the slope, a rock face rises.
        Strip(e, e + 3.5, "rock", "rock_dark", 8.0, 0.0, 6.0, when="wall_right"),
        Strip(e + 3.5, e + 14, "grass_dark", None, 0.0, 6.0, 12.0, when="wall_right"),
        Strip(-e - 3.5, -e, "rock", "rock_dark", 8.0, 6.0, 0.0, when="wall_left"),
        Strip(-e - 14, -e - 3.5, "grass_dark", None, 0.0, 12.0, 6.0, when="wall_left"),
        # Outside of the bend: grass falling away behind a guardrail.
        Strip(e, e + 18, "grass", "grass_dark", 16.0, 0.0, -9.0, when="wall_left"),
        Strip(-e - 18, -e, "grass", "grass_dark", 16.0, -9.0, 0.0, when="wall_right"),
        Strip(e + 0.3, e + 0.3, "guardrail", None, 0.0, 0.3, 0.75, when="wall_left"),
        Strip(-e - 0.3, -e - 0.3, "guardrail", None, 0.0, 0.75, 0.3, when="wall_right"),
        Strip(-e, -lane, "gravel"),
        Strip(lane, e, "gravel"),
        Strip(-lane, lane, "asphalt", "asphalt_dark", 8.0),
    )
    lines = (
        Line(0.0, 0.14, "line_yellow"),
        Line(-lane + 0.2, 0.14, "line_white"),
        Line(lane - 0.2, 0.14, "line_white"),
    )
    masks = _masks(track)

    def place(rng, s0, s1, rows):
        for _ in range(rng.poisson(26)):
            s = rng.uniform(s0, s1)
            i = min(int(s), len(track.s) - 1)
            right_wall = bool(masks["wall_right"][i])
            sgn = rng.choice([-1.0, 1.0])
            dist = rng.uniform(e + 2.0, 40.0)
            lat = sgn * dist
            if not _clear_of_road(track, s, lat, lane + 3.0):
                continue
            on_wall = (sgn > 0) == right_wall
            # Trees stand on the terrain: up the slope on the wall side, down on the other.
            if on_wall:
                base = 6.0 if dist < e + 3.5 else 6.0 + 6.0 * min(1.0, (dist - e - 3.5) / 10.5)
            else:
                base = -9.0 * min(1.0, dist / (e + 18))
            h = rng.uniform(5.0, 11.0)
            rows.append((CONIFER, s, lat, (rng.uniform(1.6, 2.8), base, h), 0, rng.random()))

    # Long shadows of the evening sun lying across the road: darker asphalt patches.
    rng_sh = np.random.default_rng(stream_seed("shadows", track.kind, track.seed))
    n = int(track.length_m / 35)
    s0 = np.sort(rng_sh.uniform(0, track.length_m, n))
    ln = rng_sh.uniform(2.0, 9.0, n)
    side = rng_sh.random(n) < 0.5
    lat0 = np.where(side, -lane, rng_sh.uniform(-lane, 0.5, n))
    lat1 = np.where(side, rng_sh.uniform(-0.5, lane, n), lane)
    shadows = np.stack([s0, s0 + ln, lat0, lat1], axis=1)

    rng = np.random.default_rng(stream_seed("sky", track.kind, track.seed))
    sil = (
        ("far_terrain", _silhouette(rng, 26.0, 0.55, 6.0)),
        ("far_trees", _silhouette(rng, 4.0, 0.3, 3.0)),
    )
    return Scenery(
        "mountain_evening",
        "grass_dark",
        strips,
        lines,
        _objects_in_blocks(track, place),
        sil,
        masks,
        view_m=260.0,
        shadows=shadows,
    )


def _highway(track: Track, night: bool) -> Scenery:
    lane, n = track.spec.lane_width_m, track.spec.lanes_fwd
    right = n * lane
    strips = (
        Strip(right, right + 3.0, "asphalt_dark"),  # hard shoulder
        Strip(right + 3.0, right + 22.0, "grass", "grass_dark", 16.0),
        Strip(-1.3, 0.0, "asphalt_dark"),
        Strip(-1.5, -1.3, "concrete"),
        Strip(-1.5, -1.5, "concrete", None, 0.0, 0.0, 0.85),  # median barrier, its face
        Strip(-1.5, -1.2, "concrete", None, 0.0, 0.85, 0.85),
        Strip(-1.7, -1.5, "asphalt_dark"),
        Strip(-1.7 - right, -1.7, "asphalt", "asphalt_dark", 30.0),  # opposite carriageway
        Strip(-24.0 - right, -1.7 - right, "grass", "grass_dark", 16.0),
        Strip(0.0, right, "asphalt", "asphalt_dark", 30.0),
    )
    lines = [Line(0.2, 0.15, "line_yellow"), Line(right - 0.2, 0.15, "line_white")]
    lines += [Line(i * lane, 0.13, "line_white", 3.0, 9.0) for i in range(1, n)]
    lines += [Line(-1.7 - i * lane, 0.13, "line_white", 3.0, 9.0) for i in range(1, n)]

    def place(rng, s0, s1, rows):
        for _ in range(rng.poisson(9)):
            s = rng.uniform(s0, s1)
            lat = rng.choice([right + rng.uniform(8.0, 30.0), -right - rng.uniform(9.0, 30.0)])
            if not _clear_of_road(track, s, lat, right + 4):
                continue
            rows.append((TREE, s, lat, (rng.uniform(2.5, 4.0), 0.4, rng.uniform(2.5, 4.0)), 0, 0))

    rng = np.random.default_rng(stream_seed("sky", track.kind, track.seed))
    sil = (("far_trees", _silhouette(rng, 7.0, 0.4, 3.0)),)
    return Scenery(
        "highway_night" if night else "highway_day",
        "grass",
        strips,
        tuple(lines),
        _objects_in_blocks(track, place),
        sil,
        _masks(track),
        view_m=420.0,
    )


def make_scenery(track: Track, night: bool = False) -> Scenery:
    """The scenery of `track`; `night` only changes highway lighting."""
    if track.kind == "desert":
        return _desert(track)
    if track.kind == "suburb":
        return _suburb(track)
    if track.kind == "mountain":
        return _mountain(track)
    return _highway(track, night)
