"""The segmentation pretraining set: labels are the renderer's, the roads are never the test
drives', the same seed gives the same bytes, and a file that is not a set is refused."""

from __future__ import annotations

import dataclasses
import hashlib
import zipfile

import numpy as np
import pytest

from atn_sim import segmentation_set as segset
from atn_sim.sample import plan_sample
from atn_sim.track import KINDS, make_track


def tiny_plan(seed: int = 0) -> segset.SegSetPlan:
    return segset.plan_segmentation_set(8, 2, seed, frames_per_clip=4)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    path = tmp_path_factory.mktemp("segset") / "set.zip"
    segset.write_segmentation_set(path, tiny_plan(), workers=1)
    return path


def test_labels_and_frames_are_what_the_renderer_draws(written):
    ds = segset.SegmentationSet(written)
    assert len(ds) == 8 + 2 * len(KINDS)
    assert {s["kind"] for s in ds.samples} == set(KINDS)
    for i in (0, 5, len(ds) - 1):
        clip, shot = ds.scene(i)
        prev, frame, labels = segset.render_shot(segset.clip_simulation(clip), shot, clip.camera)
        got_prev, got_frame, got_labels = ds.arrays(i)
        np.testing.assert_array_equal(got_labels, labels)  # PNG: exact
        assert labels.shape == (160, 320) and labels.dtype == np.uint8
        assert len(np.unique(labels)) >= 3  # sky or scenery, road, lane markings at least
        # JPEG at the Udacity simulator's quality: close, not exact.
        assert np.abs(got_frame.astype(int) - frame).mean() < 4.0
        assert np.abs(got_prev.astype(int) - prev).mean() < 4.0
        # The previous frame is 1/15 s earlier: the scene moved.
        assert not np.array_equal(prev, frame)


def test_labels_follow_the_material_class_table(written):
    """Each pixel's class is the class of the material the renderer drew there."""
    from atn_sim import palette

    ds = segset.SegmentationSet(written)
    clip, shot = ds.scene(3)
    sim = segset.clip_simulation(clip)
    segset.render_shot(sim, shot, clip.camera)
    materials = sim.materials(clip.camera)
    np.testing.assert_array_equal(ds.arrays(3)[2], palette.class_lut()[materials])


def test_heldout_samples_are_test_like_on_roads_of_their_own():
    plan = segset.plan_segmentation_set(200, 24, seed=3)
    held = [c for c in plan.clips if c.split == "heldout"]
    train = [c for c in plan.clips if c.split == "train"]
    assert {c.kind for c in held} == set(KINDS)
    assert all(c.camera == "center" and c.lighting == segset.NATIVE_LIGHTING[c.kind] for c in held)
    assert {c.road_seed for c in held}.isdisjoint(c.road_seed for c in train)
    # The training part varies: lightings beyond the native ones, side and comma cameras.
    assert len({c.lighting for c in train}) >= 3 and len({c.camera for c in train}) >= 3


@pytest.mark.parametrize("set_seed", [0, 1, 7])
def test_never_a_road_of_the_test_drives(set_seed):
    """The sample's suburb/mountain test drives (as its own plan makes them) and the closed
    loop's roads of sample seeds 0-19 are not among the set's roads, and no set road has the
    geometry of a test road."""
    plan = segset.plan_segmentation_set(480, 24, set_seed)
    tests = set()
    for seed in range(20):
        tests |= {(c.track, c.seed) for c in plan_sample(seed=seed).udacity if "test" in c.name}
    assert {k for k, _s in tests} == {"suburb", "mountain"}
    assert plan.roads().isdisjoint(tests)
    assert plan.roads().isdisjoint(segset.roads_of_test_drives(range(20)))
    assert min(s for _k, s in plan.roads()) >= segset.SEED_BASE
    segset.check_disjoint(plan, range(20))
    for kind, seed in sorted(tests)[:4]:
        test_road = make_track(kind, seed)
        for k, s in sorted(plan.roads())[:6]:
            if k == kind:
                road = make_track(k, s)
                assert not np.allclose(road.kappa[:1000], test_road.kappa[:1000])


def test_a_plan_with_a_test_road_is_refused():
    plan = tiny_plan()
    clips = list(plan.clips)
    clips[0] = dataclasses.replace(clips[0], kind="suburb", road_seed=0)
    bad = dataclasses.replace(plan, clips=tuple(clips))
    with pytest.raises(ValueError, match="suburb seed 0"):
        segset.check_disjoint(bad, [0])


def test_same_seed_same_bytes_whatever_the_workers(tmp_path, written):
    again = tmp_path / "again.zip"
    segset.write_segmentation_set(again, tiny_plan(), workers=2)
    assert written.read_bytes() == again.read_bytes()
    other = tmp_path / "other.zip"
    segset.write_segmentation_set(other, tiny_plan(seed=1), workers=1)
    digest = lambda p: hashlib.sha256(p.read_bytes()).hexdigest()  # noqa: E731
    assert digest(other) != digest(written)
    # Compact: stored JPEG and PNG, nothing else besides the index.
    with zipfile.ZipFile(written) as zf:
        names = zf.namelist()
        assert names[0] == segset.INDEX
        assert all(i.compress_type == zipfile.ZIP_STORED for i in zf.infolist())
        assert all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in zf.infolist())
    assert written.stat().st_size < 30_000 * len(names) / 3


def test_existing_file_and_non_sets_are_refused(tmp_path, written):
    with pytest.raises(FileExistsError):
        segset.write_segmentation_set(written, tiny_plan(), workers=1)
    text = tmp_path / "notes.zip"
    text.write_text("not a zip")
    with pytest.raises(ValueError, match="not a segmentation set"):
        segset.SegmentationSet(text)
    plain = tmp_path / "plain.zip"
    with zipfile.ZipFile(plain, "w") as zf:
        zf.writestr("index.json", '{"format": "something-else"}')
    with pytest.raises(ValueError, match="format"):
        segset.SegmentationSet(plain)
    assert not list(tmp_path.glob(".*partial*"))
