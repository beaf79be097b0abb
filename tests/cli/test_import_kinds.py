"""Each source kind through the existing commands: import -> curate -> one training step, the
output opened by `rerun mcap convert`; `import` on any folder tree of them; `info` names the
kind."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.fixtures.comma2k19 import write_segment
from tests.fixtures.donkey_tub import write_donkey_tub
from tests.fixtures.ros_bags import write_udacity_bag

RERUN = Path(sys.executable).parent / "rerun"
TRAIN_ONE_STEP = ["--model", "nvidia", "--epochs", "1", "--batch-size", "4"]
TRAIN_ONE_STEP += ["--samples-per-epoch", "4", "--no-augment"]


def _import_and_curate(run_cli, src: Path, tmp: Path) -> tuple[Path, Path]:
    rec, shards = tmp / "rec", tmp / "shards"
    r = run_cli("-q", "import", src, "--out", rec)
    assert r.code == 0, r.err
    r = run_cli("-q", "curate", rec, "--out", shards, "--min-speed", "0")
    assert r.code == 0, r.err
    assert (shards / "manifest.parquet").exists()
    return rec, shards


def _train_one_step(run_cli, shards: Path, tmp: Path) -> None:
    r = run_cli("-q", "train", shards, "--out", tmp / "run", *TRAIN_ONE_STEP)
    assert r.code == 0, r.err
    assert (tmp / "run" / "model.safetensors").exists()


def _rerun_converts(mcap: Path, tmp: Path) -> str:
    rrd = tmp / f"{mcap.stem}.rrd"
    subprocess.run([RERUN, "mcap", "convert", mcap, "-o", rrd], check=True, capture_output=True)
    printed = subprocess.run([RERUN, "rrd", "print", rrd], capture_output=True, text=True)
    return printed.stdout


def _donkey(tmp: Path) -> Path:
    src = tmp / "src"
    write_donkey_tub(src / "tub_1_21-04-23", records=36, speed=True, deleted=(3,))
    return src / "tub_1_21-04-23"


def test_donkey_imports_curates_and_opens_in_rerun(tmp_path, run_cli):
    rec, _ = _import_and_curate(run_cli, _donkey(tmp_path), tmp_path)
    printed = _rerun_converts(rec / "tub_1_21-04-23.mcap", tmp_path)
    front = [line for line in printed.splitlines() if "- /camera/front -" in line]
    assert any("EncodedImage:blob" in line and "with 35 rows" in line for line in front)
    r = run_cli("info", rec)
    assert "source: donkey, DonkeyCar tub v2" in r.out


@pytest.mark.slow
def test_donkey_trains_one_step(tmp_path, run_cli):
    _, shards = _import_and_curate(run_cli, _donkey(tmp_path), tmp_path)
    _train_one_step(run_cli, shards, tmp_path)


def _bag(tmp: Path) -> Path:
    bag = tmp / "src" / "HMB_1.bag"
    bag.parent.mkdir(parents=True)
    write_udacity_bag(bag, seconds=2.0)
    return bag


def test_udacity_bag_imports_curates_and_opens_in_rerun(tmp_path, run_cli):
    rec, shards = _import_and_curate(run_cli, _bag(tmp_path), tmp_path)
    printed = _rerun_converts(rec / "HMB_1.mcap", tmp_path)
    for cam in ("front", "left", "right"):
        rows = [line for line in printed.splitlines() if f"- /camera/{cam} -" in line]
        assert any("EncodedImage:blob" in line and "with 40 rows" in line for line in rows)
    assert "source: udacity-bag, Udacity Challenge 2 ROS1 bag" in run_cli("info", rec).out
    summary = (shards / "summary.txt").read_text()
    assert "steering frame steering_wheel" in summary and "kept 40 of 40" in summary


@pytest.mark.slow
def test_udacity_bag_trains_one_step(tmp_path, run_cli):
    _, shards = _import_and_curate(run_cli, _bag(tmp_path), tmp_path)
    _train_one_step(run_cli, shards, tmp_path)


C2K19 = "b0c9d2329ad1606b_2018-08-02--08-34-47--40"


def test_comma2k19_imports_curates_and_opens_in_rerun(tmp_path, run_cli):
    seg = write_segment(tmp_path / "src", frames=30)
    rec, shards = _import_and_curate(run_cli, seg, tmp_path)
    printed = _rerun_converts(rec / f"{C2K19}.mcap", tmp_path)
    front = [line for line in printed.splitlines() if "- /camera/front -" in line]
    assert any("EncodedImage:blob" in line and "with 30 rows" in line for line in front)
    assert "source: comma2k19, comma2k19 segment" in run_cli("info", rec).out
    summary = (shards / "summary.txt").read_text()
    assert "steering frame steering_wheel" in summary and "kept 30 of 30" in summary


@pytest.mark.slow
def test_comma2k19_trains_one_step(tmp_path, run_cli):
    seg = write_segment(tmp_path / "src", frames=30)
    _, shards = _import_and_curate(run_cli, seg, tmp_path)
    _train_one_step(run_cli, shards, tmp_path)


def _tree(tmp: Path, run_cli) -> Path:
    """A tree as people keep one: the built-in sample's own output folder (comma/ root and
    udacity/<clip>/ two levels down), a comma2k19 chunk, tubs under date folders (both called
    `data`), Challenge 2 bags, notes and old outputs."""
    root = tmp / "data"
    r = run_cli("-q", "sample", "--out", root / "sample", "--minutes", "0.05", "--workers", "1")
    assert r.code == 0, r.err
    write_segment(root / "comma2k19" / "Chunk_1", frames=4, size=(320, 240))
    write_donkey_tub(root / "donkey" / "2021-04-23" / "data", records=6)
    write_donkey_tub(root / "donkey" / "2021-04-24" / "data", records=6)
    (root / "bags").mkdir()
    write_udacity_bag(root / "bags" / "HMB_1.bag", seconds=0.5)
    (root / "README.txt").write_text("my driving data\n")
    (root / "old").mkdir()
    (root / "old" / "lap.mcap").write_bytes(b"\x89MCAP0\r\n")
    (root / ".cache").mkdir()
    return root


def test_a_tree_of_every_kind_and_the_sample_imports_every_recording(tmp_path, run_cli):
    root = _tree(tmp_path, run_cli)
    sample_udacity = sorted(p.name for p in (root / "sample" / "udacity").iterdir())
    sample_comma = sorted(p.stem for p in (root / "sample" / "comma" / "camera").glob("*.h5"))
    out = tmp_path / "rec"
    r = run_cli("-q", "import", root, "--out", out)
    assert r.code == 0, r.err
    names = sorted(p.name for p in out.iterdir())
    expected = [C2K19, "2021-04-23-data", "2021-04-24-data", "HMB_1"]
    expected += sample_udacity + sample_comma
    assert names == sorted(f"{n}.mcap" for n in expected)
    kinds = f"{len(sample_comma)} comma, 1 comma2k19, 2 donkey, {len(sample_udacity)} udacity"
    assert f"found: {kinds}, 1 udacity-bag" in r.out
    assert "skipped 1 MCAP files" in r.out and "hidden folders" in r.out
    assert "files of no known recording kind (e.g." in r.out  # README.txt, sample.json
    r = run_cli("-q", "import", root, "--out", out)
    assert r.code == 0 and r.out.count("up to date") == len(expected)


def test_a_tree_with_one_broken_recording_imports_the_rest(tmp_path, run_cli):
    root = _tree(tmp_path, run_cli)
    (root / "donkey" / "2021-04-24" / "data" / "manifest.json").write_text("[]\n")
    out = tmp_path / "rec"
    r = run_cli("import", root, "--out", out)
    assert r.code == 2
    errors = [line for line in r.err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "2021-04-24/data/manifest.json: 1 lines" in errors[0]
    assert (out / "2021-04-23-data.mcap").exists() and (out / "HMB_1.mcap").exists()
    assert not (out / "2021-04-24-data.mcap").exists()


def test_a_tree_with_no_recording_is_one_line(tmp_path, run_cli):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("x")
    r = run_cli("import", tmp_path / "notes", "--out", tmp_path / "rec")
    assert r.code == 2 and "no recording of a known kind" in r.err
    assert not (tmp_path / "rec").exists()
