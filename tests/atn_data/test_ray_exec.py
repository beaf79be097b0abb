"""`--executor ray` (atn_data.ray_exec): import and curate on a local Ray instance give the same
bytes as the local path, whatever order the tasks finish in; a bad input is one line and the
others finish; shards cut apart are cut where one writer cuts them; no Ray is one line, exit 2.

Paths are given relative to the current folder, as a user types them: the tasks get them
absolute and the errors and reports must still quote them as given."""

from __future__ import annotations

import hashlib
import logging
import os
import sys
from pathlib import Path

import pytest
import ray

from atn_data import ray_exec
from atn_data.curate import shards as shards_mod
from atn_data.curate.config import CurateConfig
from atn_data.curate.filters import filter_clip
from atn_data.curate.scan import scan_recording
from atn_data.curate.shards import ShardWriter, kept_sizes, shard_bounds
from atn_data.errors import NotARecordingError
from atn_data.importers import ImportOptions, discover_all, run_job
from tests.fixtures.recordings import Phase, write_no_camera, write_udacity
from tests.fixtures.sources import write_comma_clip, write_udacity_recording


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance of 2 CPUs for this module (ray_session uses it as it is), shut
    down when the module ends. Its workers' output is not sent to this process: Ray's thread
    that prints it writes into sys.stderr, which the test running at the time captures as its
    own (and which dies on the test that hides `ray`)."""
    ray.init(
        num_cpus=2, include_dashboard=False, logging_level=logging.WARNING, log_to_driver=False
    )
    yield
    ray.shutdown()


def _in_reverse(refs):
    """ray_exec.finished with the tasks answering last first: the order must not matter."""
    values = ray.get(list(refs))
    for i in reversed(range(len(values))):
        yield i, values[i]


def _digests(folder: Path) -> dict[str, str]:
    """sha256 of every file under `folder`, hidden ones too (a partial file would show)."""
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _errors(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("error:")]


def test_import_on_ray_gives_the_local_bytes_in_any_finish_order(
    tmp_path, run_cli, local_ray, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    write_comma_clip(Path("src/comma"), name="2016-01-30--11-24-51", frames=12)
    write_comma_clip(Path("src/comma"), name="2016-02-02--10-16-58", frames=8)
    write_udacity_recording(Path("src/runs/lap1"), rows=6)
    write_udacity_recording(Path("src/runs/lap2"), rows=5, form="sample")
    Path("src/runs/empty").mkdir(parents=True)
    Path("src/runs/empty/driving_log.csv").write_text("")
    args = ["-q", "import", "src/comma", "src/runs"]
    runs = {
        "local": run_cli(*args, "--out", "local", "--workers", "2"),
        "ray": run_cli(*args, "--out", "ray", "--executor", "ray"),
    }
    monkeypatch.setattr(ray_exec, "finished", _in_reverse)
    runs["reversed"] = run_cli(*args, "--out", "reversed", "--executor", "ray")
    for name, r in runs.items():
        assert r.code == 2, (name, r.err)  # the empty log is one line; the others import
        assert _errors(r.err) == ["error: src/runs/empty/driving_log.csv: empty CSV"], name
    local = _digests(tmp_path / "local")
    assert sorted(local) == [
        "2016-01-30--11-24-51.mcap",
        "2016-02-02--10-16-58.mcap",
        "lap1.mcap",
        "lap2.mcap",
    ]
    assert _digests(tmp_path / "ray") == local
    assert _digests(tmp_path / "reversed") == local
    # the same summary, in clip order
    assert runs["ray"].out.replace("in ray/", "in local/") == runs["local"].out


def _recordings(root: Path) -> None:
    """Two clips of three cameras and labels, one with a night stretch, and one unusable."""
    write_udacity(root / "desert-1.mcap", "desert-1", [Phase(3, steer_wave_deg=8)])
    write_udacity(
        root / "desert-2.mcap",
        "desert-2",
        [Phase(2, steer_wave_deg=12), Phase(2, luma=20), Phase(1.5, steer_deg=3)],
        sides_missing=frozenset({4, 5}),
    )
    write_no_camera(root / "broken.mcap")


def test_curate_on_ray_gives_the_local_bytes_in_any_finish_order(
    tmp_path, run_cli, local_ray, monkeypatch
):
    monkeypatch.chdir(tmp_path)
    _recordings(Path("rec"))
    args = ["-q", "curate", "rec", "--min-speed", "0", "--min-segment-s", "1"]
    args += ["--split-by", "time", "--test-fraction", "0.3", "--shard-frames", "9"]
    runs = {
        "local": run_cli(*args, "--out", "local"),
        "ray": run_cli(*args, "--out", "ray", "--executor", "ray"),
    }
    monkeypatch.setattr(ray_exec, "finished", _in_reverse)
    runs["reversed"] = run_cli(*args, "--out", "reversed", "--executor", "ray")
    for name, r in runs.items():
        assert r.code == 2, (name, r.err)
        (line,) = _errors(r.err)
        assert line.startswith("error: rec/broken.mcap: "), name
    local = _digests(tmp_path / "local")
    assert len([n for n in local if n.startswith("shard-")]) >= 5  # several shards per clip
    assert {"manifest.parquet", "report.json", "summary.txt"} <= set(local)
    assert b'"night"' in (tmp_path / "local" / "report.json").read_bytes()
    assert _digests(tmp_path / "ray") == local
    assert _digests(tmp_path / "reversed") == local
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging left


def test_shards_planned_apart_are_cut_where_one_writer_cuts_them(tmp_path, monkeypatch):
    """The byte bound (1 GiB) made small: the plan from payload sizes alone must close each
    shard where write_clip closes it, frame bound and byte bound alike."""
    path = write_udacity(tmp_path / "a.mcap", "a", [Phase(4, steer_wave_deg=8)])
    scan = scan_recording(path)
    keep = filter_clip(scan, CurateConfig(min_speed_mph=0)).keep
    sizes = kept_sizes(scan, keep)
    monkeypatch.setattr(shards_mod, "SHARD_MAX_BYTES", int(sizes[:5].sum()))
    written = ShardWriter(tmp_path / "out", 8, {})
    (tmp_path / "out").mkdir()
    written.write_clip(scan, keep)
    bounds = shard_bounds(sizes, 8)
    assert [b - a for a, b in bounds] == written.frame_counts
    assert len(bounds) > -(-int(keep.sum()) // 8)  # the byte bound did cut
    assert bounds[0][0] == 0 and bounds[-1][1] == keep.sum()
    assert all(a == b for (_, a), (b, _) in zip(bounds, bounds[1:], strict=False))


def test_kept_sizes_are_the_payload_bytes_write_clip_counts(tmp_path, monkeypatch):
    """Camera plus side cameras and label (where a frame has them), from the message index;
    the same when the index cannot be used and the recording is streamed instead."""
    path = write_udacity(
        tmp_path / "a.mcap", "a", [Phase(2, steer_wave_deg=8)], sides_missing=frozenset({3})
    )
    scan = scan_recording(path)
    keep = filter_clip(scan, CurateConfig(min_speed_mph=0)).keep
    keep[::3] = False
    read = [
        len(p) + sum(len(a) for a in aux.values() if a is not None)
        for _k, p, aux in shards_mod._kept_payloads(scan, keep)
    ]
    assert kept_sizes(scan, keep).tolist() == read
    assert len(set(read)) > 1 and len(read) == keep.sum()

    def unusable(path, topic):
        raise NotARecordingError(path, "compressed chunks")

    monkeypatch.setattr(shards_mod, "message_locations", unusable)
    assert kept_sizes(scan, keep).tolist() == read


def test_no_ray_installed_is_one_line_exit_2(tmp_path, run_cli, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    write_udacity_recording(tmp_path / "runs" / "lap1", rows=3)
    r = run_cli("import", tmp_path / "runs", "--out", tmp_path / "rec", "--executor", "ray")
    assert r.code == 2 and "Traceback" not in r.err
    assert r.err.strip().splitlines() == [f"error: {ray_exec.INSTALL_HINT}"]
    assert not (tmp_path / "rec").exists()
    r = run_cli("curate", tmp_path / "runs", "--out", tmp_path / "s", "--executor", "ray")
    assert r.code == 2 and r.err.strip().splitlines() == [f"error: {ray_exec.INSTALL_HINT}"]
    r = run_cli("import", tmp_path / "runs", "--out", tmp_path / "rec", "--ray-address", "x:1")
    assert r.code == 2 and "--executor ray" in r.err


def test_a_cluster_address_that_does_not_answer_is_one_line_in_seconds(tmp_path, run_cli):
    """Ray itself retries such an address for minutes; the check refuses it before any work."""
    write_udacity_recording(tmp_path / "runs" / "lap1", rows=3)
    out = tmp_path / "rec"
    args = ["import", tmp_path / "runs", "--out", out, "--executor", "ray"]
    r = run_cli(*args, "--ray-address", "127.0.0.1:9")  # the discard port: nothing listens
    assert r.code == 2
    assert r.err.strip().splitlines() == [
        "error: no Ray cluster answers at 127.0.0.1:9 (Connection refused)"
    ]
    assert not out.exists()


class _DiesOnce(ImportOptions):
    """Import options whose first use for the provenance (after every frame is written, the
    recording still open under its temporary name) kills the worker process, as a node lost
    mid-task would; the marker file makes the retry live."""

    marker: str = ""

    def as_parameters(self, own: tuple[str, ...] = ()) -> dict[str, object]:
        if not os.path.exists(self.marker):
            Path(self.marker).touch()
            os._exit(1)
        return ImportOptions.as_parameters(self, own)


def test_a_worker_lost_mid_write_is_retried_and_leaves_no_partial_file(tmp_path, local_ray):
    write_udacity_recording(tmp_path / "runs" / "lap1", rows=6)
    (job,) = discover_all([tmp_path / "runs"]).jobs
    run_job(job, tmp_path / "local", ImportOptions())
    dies = _DiesOnce()
    object.__setattr__(dies, "marker", str(tmp_path / "died"))
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers lack tests/
    try:
        (result,) = ray_exec.import_jobs([job], tmp_path / "ray", dies, False)
    finally:
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert (tmp_path / "died").exists()  # the first attempt did die
    assert result.frames == 6 and result.output == tmp_path / "ray" / "lap1.mcap"
    assert _digests(tmp_path / "ray") == _digests(tmp_path / "local")  # nothing else left
