"""Materials and lighting. The renderer draws material ids into one 8-bit image; two lookup
tables turn it into the RGB frame (colour per material under the track's light) and the label
image (segmentation class per material), so camera and labels are aligned by construction.

Materials that stretch into the distance come in fog bands (their colour fades into the haze
with distance, or into darkness beyond the headlights at night); a band is one material id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

import schemas

GROUND_BANDS_M = (12.0, 25.0, 45.0, 75.0, 120.0)  # upper edges of distance bands 0..4; 5 beyond
N_GROUND_BANDS = len(GROUND_BANDS_M) + 1
N_OBJECT_BANDS = 3
OBJECT_BAND_M = (30.0, 70.0)


@dataclass(frozen=True)
class Material:
    """A surface: its segmentation class, its colour in white light, and how it is lit."""

    name: str
    cls: str
    rgb: tuple[int, int, int]
    bands: int = N_GROUND_BANDS  # 1 = no fog (sky, emissive lights)
    emissive: bool = False


# Sky gradient levels use the "band" slot as height above the horizon (0 = at the horizon).
MATERIALS: tuple[Material, ...] = (
    Material("void", "other", (0, 0, 0), 1),
    Material("sky", "sky", (0, 0, 0), 16),
    Material("far_terrain", "other", (120, 110, 100), 1),
    Material("far_trees", "tree", (60, 80, 50), 1),
    Material("far_buildings", "building", (120, 120, 125), 1),
    Material("sand", "other", (214, 180, 128)),
    Material("sand_dark", "other", (196, 160, 110)),
    Material("grass", "other", (96, 128, 60)),
    Material("grass_dark", "other", (82, 112, 52)),
    Material("gravel", "other", (140, 132, 118)),
    Material("rock", "other", (118, 108, 98)),
    Material("rock_dark", "other", (92, 84, 78)),
    Material("asphalt", "road", (92, 92, 96)),
    Material("asphalt_dark", "road", (80, 80, 84)),
    Material("asphalt_shadow", "road", (52, 52, 58)),
    Material("concrete", "other", (170, 168, 160)),
    Material("curb_red", "pavement", (190, 40, 36)),
    Material("curb_white", "pavement", (225, 225, 220)),
    Material("kerb", "pavement", (175, 172, 165)),
    Material("pavement", "pavement", (160, 156, 150)),
    Material("pavement_dark", "pavement", (142, 138, 133)),
    Material("line_white", "lane_marking", (235, 235, 230)),
    Material("line_yellow", "lane_marking", (230, 190, 40)),
    Material("wall_a", "building", (200, 170, 140), N_OBJECT_BANDS),
    Material("wall_b", "building", (170, 150, 150), N_OBJECT_BANDS),
    Material("wall_c", "building", (215, 210, 195), N_OBJECT_BANDS),
    Material("wall_side", "building", (120, 110, 105), N_OBJECT_BANDS),
    Material("window", "building", (60, 75, 95), N_OBJECT_BANDS),
    Material("roof", "building", (110, 60, 50), N_OBJECT_BANDS),
    Material("crown", "tree", (58, 100, 40), N_OBJECT_BANDS),
    Material("crown_light", "tree", (86, 132, 52), N_OBJECT_BANDS),
    Material("conifer", "tree", (36, 74, 42), N_OBJECT_BANDS),
    Material("trunk", "tree", (90, 64, 40), N_OBJECT_BANDS),
    Material("cactus", "tree", (80, 130, 70), N_OBJECT_BANDS),
    Material("boulder", "other", (150, 120, 90), N_OBJECT_BANDS),
    Material("car_red", "vehicle", (170, 30, 30), N_OBJECT_BANDS),
    Material("car_blue", "vehicle", (40, 60, 150), N_OBJECT_BANDS),
    Material("car_white", "vehicle", (215, 215, 215), N_OBJECT_BANDS),
    Material("car_black", "vehicle", (35, 35, 40), N_OBJECT_BANDS),
    Material("car_side", "vehicle", (70, 70, 75), N_OBJECT_BANDS),
    Material("glass", "vehicle", (30, 40, 50), N_OBJECT_BANDS),
    Material("tyre", "vehicle", (20, 20, 20), N_OBJECT_BANDS),
    Material("shirt_a", "pedestrian", (180, 40, 40), N_OBJECT_BANDS),
    Material("shirt_b", "pedestrian", (40, 90, 170), N_OBJECT_BANDS),
    Material("trousers", "pedestrian", (40, 40, 60), N_OBJECT_BANDS),
    Material("skin", "pedestrian", (200, 160, 130), N_OBJECT_BANDS),
    Material("pole", "other", (80, 80, 80), N_OBJECT_BANDS),
    Material("guardrail", "other", (185, 188, 190), N_OBJECT_BANDS),
    Material("signal_box", "traffic_light", (30, 30, 30), N_OBJECT_BANDS),
    Material("lamp_red", "traffic_light", (255, 40, 30), 1, True),
    Material("lamp_amber", "traffic_light", (255, 180, 30), 1, True),
    Material("lamp_green", "traffic_light", (40, 255, 120), 1, True),
    Material("tail_light", "vehicle", (255, 30, 20), 1, True),
    Material("head_light", "vehicle", (255, 250, 225), 1, True),
    Material("hood", "other", (40, 42, 48), 1),
    # Appended, so that every earlier material keeps its id (and recorded frames their bytes).
    Material("paving", "road", (150, 142, 132)),
    Material("paving_dark", "road", (132, 125, 117)),
)


@cache
def material_ids() -> dict[tuple[str, int], int]:
    """(material name, band) -> 8-bit id; ids assigned in table order."""
    out: dict[tuple[str, int], int] = {}
    for m in MATERIALS:
        for b in range(m.bands):
            out[(m.name, b)] = len(out)
    assert len(out) <= 256, "material ids must fit in 8 bits"
    return out


def mid(name: str, band: int = 0) -> int:
    """Id of material `name` in `band` (clamped to the bands it has)."""
    m = _by_name()[name]
    return material_ids()[(name, min(band, m.bands - 1))]


@cache
def _by_name() -> dict[str, Material]:
    return {m.name: m for m in MATERIALS}


def ground_band(distance_m: np.ndarray | float) -> np.ndarray:
    """Fog band of a surface point at `distance_m`."""
    return np.searchsorted(np.asarray(GROUND_BANDS_M), distance_m)


def object_band(distance_m: float) -> int:
    return 0 if distance_m < OBJECT_BAND_M[0] else (1 if distance_m < OBJECT_BAND_M[1] else 2)


@dataclass(frozen=True)
class Lighting:
    """How a track is lit: sun colour and strength, sky gradient, haze, night headlights."""

    name: str
    sun: tuple[float, float, float]  # multiplies material colours
    sky_horizon: tuple[int, int, int]
    sky_zenith: tuple[int, int, int]
    haze: tuple[int, int, int]
    visibility_m: float  # distance at which surfaces are ~63% haze
    far_gain: float = 1.0  # brightness of the far silhouettes relative to the haze mix
    night: bool = False
    headlight_m: float = 45.0  # at night: distance where headlit surfaces fall to ~1/e


LIGHTING: dict[str, Lighting] = {
    "desert_noon": Lighting(
        "desert_noon", (1.12, 1.06, 0.96), (205, 222, 235), (70, 130, 205), (225, 220, 210), 900
    ),
    "suburb_overcast": Lighting(
        "suburb_overcast", (0.86, 0.9, 0.95), (200, 205, 212), (130, 145, 165), (190, 195, 200), 520
    ),
    # A low sun, warm but not so orange that the white edge lines turn the yellow of the
    # centre line (under (0.95, 0.72, 0.55) a model trained on the desert mistakes one for
    # the other).
    "mountain_evening": Lighting(
        "mountain_evening",
        (1.0, 0.86, 0.74),
        (245, 200, 150),
        (70, 100, 160),
        (185, 175, 170),
        600,
        0.85,
    ),
    "highway_day": Lighting(
        "highway_day", (1.0, 1.0, 1.0), (190, 210, 228), (90, 140, 200), (200, 210, 220), 1200
    ),
    "highway_night": Lighting(
        "highway_night",
        (0.9, 0.9, 1.0),
        (16, 19, 30),
        (4, 5, 10),
        (10, 12, 18),
        150,
        0.3,
        True,
        30.0,
    ),
}

_BAND_CENTRES_M = (7.0, 18.0, 35.0, 60.0, 95.0, 170.0)
_OBJECT_CENTRES_M = (18.0, 50.0, 110.0)


def _lit(m: Material, band: int, light: Lighting) -> tuple[float, float, float]:
    """Colour of material `m` in fog `band` under `light`."""
    if m.emissive:
        return m.rgb
    if m.name == "sky":  # gradient from the horizon (band 0) to the zenith (last band)
        a = (band / (m.bands - 1)) ** 0.8
        pairs = zip(light.sky_horizon, light.sky_zenith, strict=True)
        return tuple(h + (z - h) * a for h, z in pairs)
    if m.name.startswith("far_"):
        col = [c * s * light.far_gain for c, s in zip(m.rgb, light.sun, strict=True)]
        mix = 0.55 if not light.night else 0.2
        return tuple(c + (h - c) * mix for c, h in zip(col, light.haze, strict=True))
    if m.name == "hood":
        return tuple(c * (0.2 if light.night else 1.0) for c in m.rgb)
    d = (_OBJECT_CENTRES_M if m.bands == N_OBJECT_BANDS else _BAND_CENTRES_M)[band]
    col = [c * s for c, s in zip(m.rgb, light.sun, strict=True)]
    if light.night:
        gain = 0.03 + 0.75 * math.exp(-d / light.headlight_m)
        if m.cls == "lane_marking":
            gain *= 1.35  # retro-reflective paint
        col = [c * gain for c in col]
    fog = 1.0 - math.exp(-d / light.visibility_m)
    return tuple(c + (h - c) * fog for c, h in zip(col, light.haze, strict=True))


@cache
def colour_lut(lighting: str) -> np.ndarray:
    """256x1x3 uint8 table for cv2.LUT: material id -> RGB under `lighting`."""
    light = LIGHTING[lighting]
    lut = np.zeros((256, 1, 3), np.uint8)
    by_name = _by_name()
    for (name, band), i in material_ids().items():
        rgb = _lit(by_name[name], band, light)
        lut[i, 0] = np.clip(np.round(rgb), 0, 255).astype(np.uint8)
    return lut


@cache
def class_lut() -> np.ndarray:
    """256 uint8 table: material id -> class id of `schemas.seg_classes()`."""
    names = {c.name: c.id for c in schemas.seg_classes()}
    lut = np.zeros(256, np.uint8)
    by_name = _by_name()
    for (name, _band), i in material_ids().items():
        lut[i] = names[by_name[name].cls]
    return lut
