"""atn_sim tracks, scenery and renderer: seeded, as the paper's tracks differ, frames that read
as roads, labels aligned with pixels."""

from __future__ import annotations

import math

import numpy as np
import pytest

import schemas
from atn_sim import Simulation, make_track
from atn_sim import palette as pal
from atn_sim import scenery as scn
from atn_sim.palette import colour_lut, material_ids
from atn_sim.track import KINDS
from tests.fixtures.seeds import seed

CLS = {c.name: c.id for c in schemas.seg_classes()}


@pytest.fixture(scope="module")
def tracks():
    return {k: make_track(k, seed(0)) for k in KINDS}


def test_same_seed_same_track_and_longer_roads_keep_their_prefix(tracks):
    again = make_track("mountain", seed(0))
    longer = make_track("mountain", seed(0), length_m=9000)
    other = make_track("mountain", seed(1))
    t = tracks["mountain"]
    assert np.array_equal(t.x, again.x) and np.array_equal(t.z, again.z)
    n = len(t.s) - 200  # the grade smoothing may differ over the last metres only
    assert longer.length_m >= 9000
    assert np.array_equal(t.kappa[:n], longer.kappa[:n])
    assert np.allclose(t.x[:n], longer.x[:n]) and np.allclose(t.z[:n], longer.z[:n])
    assert not np.allclose(t.kappa[:n], other.kappa[:n])


def test_tracks_are_long_and_built_of_straights_clothoids_and_arcs(tracks):
    for kind, t in tracks.items():
        assert t.length_m >= 3000, kind
        dk = np.abs(np.diff(t.kappa))
        assert dk.max() < 0.004, kind  # curvature changes gradually (clothoids), never jumps
        straight = np.mean(t.kappa == 0)
        arc = np.mean(np.r_[False, np.diff(t.kappa) == 0] & (t.kappa != 0))
        assert straight > 0.05 and arc > 0.1, kind


def test_paper_tracks_differ_in_curvature_grade_geometry_light_and_scenery(tracks):
    curv = {k: np.percentile(np.abs(t.kappa), 90) for k, t in tracks.items()}
    grade = {k: np.abs(t.grade).max() for k, t in tracks.items()}
    assert curv["desert"] < curv["suburb"] < curv["mountain"]
    assert curv["highway"] < curv["desert"]
    assert grade["desert"] < grade["suburb"] < grade["mountain"]
    assert grade["mountain"] > 0.05
    widths = {
        k: (t.spec.lane_width_m, t.spec.lanes_fwd + t.spec.lanes_back) for k, t in tracks.items()
    }
    assert len(set(widths.values())) == 4
    scen = {k: scn.make_scenery(t) for k, t in tracks.items()}
    assert len({s.lighting for s in scen.values()}) == 4
    kinds = {k: set(np.unique(s.objects.kind).tolist()) for k, s in scen.items()}
    assert scn.CACTUS in kinds["desert"] and scn.BUILDING not in kinds["desert"]
    assert {scn.BUILDING, scn.PEDESTRIAN, scn.PARKED_CAR, scn.SIGNAL} <= kinds["suburb"]
    assert scn.CONIFER in kinds["mountain"]
    assert scn.make_scenery(tracks["highway"], night=True).lighting == "highway_night"


def test_desert_is_mostly_gentle_with_a_few_tight_bends_taken_slower(tracks):
    """The training track mixes long gentle curves with tighter bends (radius 22-42 m) that
    ask for 5-7 road-wheel degrees, every few hundred metres, at a speed for the bend."""
    t = tracks["desert"]
    radius = 1.0 / np.maximum(np.abs(t.kappa), 1e-9)
    tight = radius < 60
    starts = np.flatnonzero(np.diff(tight.astype(int)) == 1)
    assert 4 <= len(starts) <= 10 and np.diff(starts).min() > 250
    assert np.mean(tight) < 0.08  # mostly gentle: the tight bends are a small share
    assert radius.min() < 30
    assert math.degrees(math.atan(2.67 / radius.min())) > 5.0
    assert t.speed_mps[tight].max() < 0.8 * t.spec.speed_cap_mps  # slowed for them
    # The test tracks stay harder over their length: far more road in tight curves.
    mountain = 1.0 / np.maximum(np.abs(tracks["mountain"].kappa), 1e-9)
    assert np.mean(mountain < 100) > 3 * np.mean(radius < 100)


def test_material_tables_fit_in_eight_bits_and_map_to_schema_classes():
    assert len(material_ids()) <= 256
    sim = Simulation("suburb", seed(0))
    lut = sim.renderer().class_lut
    assert set(np.unique(lut[: len(material_ids())])) <= set(CLS.values())
    assert colour_lut("desert_noon").shape == (256, 1, 3)


@pytest.fixture(scope="module")
def frames():
    """RGB + labels of a few fixed places on each track."""
    out = {}
    for kind, s0 in (("desert", 300), ("suburb", 400), ("mountain", 500), ("highway", 900)):
        sim = Simulation(kind, seed(0), start_s=s0)
        cam = "comma" if kind == "highway" else "center"
        out[kind] = (sim.render(cam), sim.render_labels(cam), sim)
    return out


def test_same_seed_gives_identical_frames_and_labels(frames):
    for kind, (rgb, lab, _sim) in frames.items():
        sim = Simulation(
            kind,
            seed(0),
            start_s={"desert": 300, "suburb": 400, "mountain": 500, "highway": 900}[kind],
        )
        cam = "comma" if kind == "highway" else "center"
        assert rgb.dtype == np.uint8 and rgb.shape == (160, 320, 3)
        assert lab.dtype == np.uint8 and lab.shape == (160, 320)
        assert sim.render(cam).tobytes() == rgb.tobytes()
        assert sim.render_labels(cam).tobytes() == lab.tobytes()


def test_frames_read_as_roads(frames):
    for kind, (_rgb, lab, _sim) in frames.items():
        top, bottom = lab[:40], lab[95:140]
        assert np.mean(top == CLS["sky"]) > 0.4, kind
        assert np.mean(bottom == CLS["road"]) > 0.35, kind
        assert np.any(lab == CLS["lane_marking"]), kind
        # On the lane centre the road is under the middle of the image.
        assert lab[130, 160] in (CLS["road"], CLS["lane_marking"]), kind


def test_labels_line_up_with_pixels(frames):
    """Colour edges of the frame sit on the label edges, not a few pixels beside them."""
    for kind, (rgb, lab, _sim) in frames.items():
        img = rgb.astype(np.int32)
        for axis in (0, 1):
            grad = np.abs(np.diff(img, axis=axis)).sum(-1)
            edge = np.diff(lab.astype(np.int32), axis=axis) != 0
            aligned = grad[edge].mean()
            for shift in (-3, 3):
                beside = grad[np.roll(edge, shift, axis=axis)].mean()
                assert aligned > 1.8 * beside, (kind, axis, shift, aligned, beside)


def test_projected_world_points_land_on_their_class(frames):
    _rgb, lab, sim = frames["desert"]
    r = sim.renderer("center")
    pose = sim.pose("center")
    tr = sim.track
    for ahead in (8.0, 20.0, 40.0):
        s = pose.s + ahead
        x, y, z, psi = tr.frame(s)
        edge_line = tr.spec.lane_width_m - 0.35  # the solid white line inside each edge
        for lat, want in ((tr.lane_center_m, "road"), (edge_line, "lane_marking")):
            X, Y = x - lat * math.sin(psi), y + lat * math.cos(psi)
            rr, yc, zc = r._to_cam(np.array([X]), np.array([Y]), np.array([z]), pose)
            u, v = r._pix(rr, yc, zc)
            got = lab[int(round(v[0])), int(round(u[0]))]
            if want == "lane_marking":  # thin: allow the neighbouring pixel
                row = lab[int(round(v[0])), int(round(u[0])) - 1 : int(round(u[0])) + 2]
                assert CLS[want] in row, (ahead, row)
            else:
                assert got == CLS[want], (ahead, got)


def _road_centroid(lab: np.ndarray, rows: slice) -> float:
    cols = np.nonzero(np.isin(lab[rows], (CLS["road"], CLS["lane_marking"])))[1]
    return float(cols.mean())


def _far_road_centroid(lab: np.ndarray, rows: int = 8) -> float:
    """Centroid of the road in the `rows` highest image rows that show road (a crest or a
    building may hide the road near the horizon)."""
    road = np.isin(lab, (CLS["road"], CLS["lane_marking"])).any(axis=1)
    top = int(np.flatnonzero(road)[0])
    return _road_centroid(lab, slice(top, top + rows))


def test_bends_show_in_the_frame():
    """Entering a right bend the far road lies right of the near road, and vice versa."""
    t = make_track("suburb", seed(0))
    for sign in (1, -1):
        peak = int(np.argmax(sign * t.kappa))
        begin = int(np.flatnonzero(sign * t.kappa[:peak] <= 0)[-1])  # where the clothoid starts
        # Halfway into the bend's clothoid: the road ahead curves its way whatever came before.
        sim = Simulation("suburb", seed(0), start_s=float(begin + peak) / 2, traffic=False)
        lab = sim.render_labels()
        near, far = _road_centroid(lab, slice(120, 140)), _far_road_centroid(lab)
        assert (far - near) * sign > 8, (begin, near, far)


def test_side_cameras_are_offset_sideways(frames):
    sim = frames["desert"][2]
    centre = _road_centroid(sim.render_labels("center"), slice(110, 135))
    left = _road_centroid(sim.render_labels("left"), slice(110, 135))
    right = _road_centroid(sim.render_labels("right"), slice(110, 135))
    assert left > centre + 5 and right < centre - 5


def test_night_is_dark_and_a_jam_is_full_of_cars():
    day = Simulation("highway", seed(0), start_s=900)
    night = Simulation("highway", seed(0), start_s=900, night=True)
    assert night.render("comma").mean() < 0.5 * day.render("comma").mean()
    day.traffic.jam = True
    day.car.speed_mps = 2.0
    assert np.mean(day.render_labels("comma") == CLS["vehicle"]) > 0.06


def test_suburb_asphalt_ends_at_the_lane_edge_line_and_bays_are_paved(frames):
    """Beyond the suburb's white edge line lie parking bays in block paving, not more asphalt
    (asphalt on to the kerb reads to a desert-trained model as a road twice as wide); the
    bays still count as road for segmentation, and the parked cars stand on them."""
    _rgb, lab, sim = frames["suburb"]
    r, pose, tr = sim.renderer("center"), sim.pose("center"), sim.track
    mats = sim.materials("center")
    asphalt = {pal.mid(n, b) for n in ("asphalt", "asphalt_dark") for b in range(6)}
    paving = {pal.mid(n, b) for n in ("paving", "paving_dark") for b in range(6)}
    lane, edge = tr.spec.lane_width_m, tr.spec.lane_width_m + tr.spec.parking_m
    x, y, z, psi = tr.frame(pose.s + 12.0)
    for lat, want in ((lane / 2, asphalt), (-lane / 2, asphalt), ((lane + edge) / 2, paving)):
        X, Y = x - lat * math.sin(psi), y + lat * math.cos(psi)
        u, v = r._pix(*r._to_cam(np.array([X]), np.array([Y]), np.array([z]), pose))
        row, col = int(round(v[0])), int(round(u[0]))
        assert int(mats[row, col]) in want, (lat, mats[row, col])
        assert lab[row, col] == CLS["road"], lat
    parked = sim.scenery.objects.lat[sim.scenery.objects.kind == scn.PARKED_CAR]
    assert len(parked) and np.all((np.abs(parked) > lane) & (np.abs(parked) < edge))


@pytest.mark.parametrize("lighting", ["suburb_overcast", "mountain_evening"])
def test_test_lights_keep_the_edge_line_white_and_the_centre_line_yellow(lighting):
    """Under each test track's light the white edge line still looks more like the desert's
    white line than its yellow one (a low orange sun that turned it yellow made a model trained
    on the desert take one line for the other)."""
    desert, test = colour_lut("desert_noon").astype(float), colour_lut(lighting).astype(float)
    white, yellow = pal.mid("line_white"), pal.mid("line_yellow")
    for own, other in ((white, yellow), (yellow, white)):
        near = np.linalg.norm(test[own, 0] - desert[own, 0])
        assert near < np.linalg.norm(test[own, 0] - desert[other, 0]), (lighting, own)
