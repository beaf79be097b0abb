"""What determinism covers: data outputs (import, curate) are the same bytes on any machine.
The pipeline runs twice in separate processes that differ in everything but the inputs (folder,
worker count, thread count, time zone, locale); both give the same bytes, and those bytes are
the ones the fixture's own content dictates: the Udacity JPEGs pass through untouched into the
recording and the shards, and every source file's digest (blake3) in the provenance is the
file's."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import blake3
import polars as pl
import pytest

from atn_data.curate import read_manifest
from atn_data.layout import CAMERA_FRONT
from atn_data.reader import RecordingReader
from tests.fixtures.sources import COMMA_CLIP, write_comma_clip, write_udacity_recording

ATN = [sys.executable, "-c", "from cli.app import main; main()"]


def _sources(root: Path) -> Path:
    write_comma_clip(root / "comma", frames=60)
    write_udacity_recording(root / "udacity" / "run1", rows=40, form="sample")
    return root


def _pipeline(root: Path, workers: int, env: dict[str, str]) -> Path:
    src = _sources(root / "src")
    run_env = {**os.environ, **env}
    imp = [*ATN, "-q", "import", str(src / "comma"), str(src / "udacity" / "run1")]
    subprocess.run(
        [*imp, "--out", str(root / "rec"), "--workers", str(workers)],
        check=True,
        env=run_env,
        cwd=root,
        capture_output=True,
        timeout=300,
    )
    # Steering frames are curated apart: Comma's wheel angle, Udacity's road-wheel angle.
    for kind, rec in (("comma", f"{COMMA_CLIP}.mcap"), ("udacity", "run1.mcap")):
        cur = [*ATN, "-q", "curate", str(root / "rec" / rec), "--out", str(root / f"shards-{kind}")]
        cur += ["--min-speed", "0", "--split-by", "time", "--test-fraction", "0.3"]
        subprocess.run(
            [*cur, "--shard-frames", "25"], check=True, env=run_env, cwd=root, capture_output=True
        )
    return root


def _digests(root: Path) -> dict[str, str]:
    """sha256 of every data output; report.json and summary.txt quote the paths as given."""
    files = sorted((root / "rec").glob("*.mcap"))
    files += sorted(
        p for kind in ("comma", "udacity") for p in (root / f"shards-{kind}").rglob("*")
    )
    skip = {"report.json", "summary.txt"}
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in files
        if p.is_file() and p.name not in skip
    }


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _b3(path: Path) -> str:
    return blake3.blake3(path.read_bytes()).hexdigest()


def _tree_b3(folder: Path) -> str:
    """An image folder's provenance digest: blake3 over each file's name and content blake3."""
    h = blake3.blake3()
    for p in sorted(folder.iterdir()):
        h.update(p.name.encode() + b"\0" + blake3.blake3(p.read_bytes()).digest())
    return h.hexdigest()


@pytest.fixture(scope="module")
def pipelines(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("determinism")
    a = _pipeline(base / "a", 1, {"OMP_NUM_THREADS": "1", "TZ": "UTC", "LC_ALL": "C"})
    b = _pipeline(
        base / "elsewhere" / "b",
        2,
        {"OMP_NUM_THREADS": "2", "TZ": "Asia/Kolkata", "LC_ALL": "C.UTF-8"},
    )
    return a, b


def test_data_outputs_are_the_same_bytes_whatever_the_process(pipelines):
    da, db = _digests(pipelines[0]), _digests(pipelines[1])
    assert len(da) >= 4 and da == db


def test_the_bytes_are_the_ones_the_fixture_content_dictates(pipelines):
    root = pipelines[1]
    src = root / "src"
    jpegs = sorted((src / "udacity" / "run1" / "IMG").glob("center_*.jpg"))
    want = [_sha(p) for p in jpegs]
    rec = root / "rec" / "run1.mcap"
    with RecordingReader(rec) as r:
        got = [hashlib.sha256(m.value.data).hexdigest() for m in r.messages([CAMERA_FRONT])]
        prov = r.provenance()
    assert got == want  # JPEGs pass through untouched, in time order
    run1 = src / "udacity" / "run1"
    assert {e["name"]: e["blake3"] for e in prov.source_files} == {
        "driving_log.csv": _b3(run1 / "driving_log.csv"),
        "IMG/": _tree_b3(run1 / "IMG"),
    }
    comma = root / "rec" / f"{COMMA_CLIP}.mcap"
    with RecordingReader(comma) as r:
        comma_prov = r.provenance()
    assert comma_prov.source_files and all(
        e["blake3"] == _b3(src / "comma" / e["name"]) for e in comma_prov.source_files
    )
    # The shards hold the same JPEG bytes at the offsets the manifest records.
    shards = root / "shards-udacity"
    m = read_manifest(shards).filter(pl.col("clip") == prov.clip_id)
    shard_bytes = []
    for row in m.sort("log_time_ns").iter_rows(named=True):
        with open(shards / row["shard"], "rb") as f:
            f.seek(row["frame_offset"])
            shard_bytes.append(hashlib.sha256(f.read(row["frame_length"])).hexdigest())
    assert shard_bytes and set(shard_bytes) <= set(want)
    assert shard_bytes == [h for h in want if h in set(shard_bytes)]
