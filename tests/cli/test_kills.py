"""kill -9 at several points of import and curate, then a rerun: the rerun clears what the
killed process staged (`.NAME.partial-PID`), and nothing finished-looking was ever left."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.fixtures.sources import write_comma_clip, write_udacity_recording

# The child runs the real pipeline with a progress hook that SIGKILLs its own process at a
# chosen point: the kill lands exactly there, with no timing involved.
_CHILD = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    stage, at = sys.argv[1], int(sys.argv[2])
    def die():
        os.kill(os.getpid(), signal.SIGKILL)
    if stage == "import":
        from atn_data.importers import ImportOptions, discover, run_job
        seen = [0]
        def tick(n):
            seen[0] += n
            if seen[0] >= at:
                die()
        job = discover(Path(sys.argv[3]))[0]
        run_job(job, Path(sys.argv[4]), ImportOptions(), progress=tick)
    else:
        from atn_data.curate import CurateConfig, curate
        class Hook:
            n = 0
            stage = ""
            def start(self, description, total):
                self.stage = description
            def advance(self, n):
                self.n += n
                if self.stage == stage and self.n >= at:
                    die()
        curate([Path(sys.argv[3])], Path(sys.argv[4]), CurateConfig(min_speed_mph=0), Hook())
    """
)


def _run_killed(*args: object) -> None:
    r = subprocess.run([sys.executable, "-c", _CHILD, *map(str, args)], capture_output=True)
    assert r.returncode == -signal.SIGKILL, r.stderr.decode()


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture
def recordings(tmp_path, run_cli) -> Path:
    for lap in ("lap1", "lap2"):
        write_udacity_recording(tmp_path / "runs" / lap, rows=30)
    r = run_cli("-q", "import", tmp_path / "runs", "--out", tmp_path / "rec")
    assert r.code == 0, r.err
    return tmp_path / "rec"


@pytest.mark.parametrize(
    "stage, at", [("scanning", 1), ("writing shards", 1), ("writing shards", 40)]
)
def test_curate_killed_then_rerun_clears_its_staging(recordings, tmp_path, run_cli, stage, at):
    out = tmp_path / "shards"
    _run_killed(stage, at, recordings, out)
    assert not out.exists()
    if stage == "writing shards":
        assert [n.split("-")[0] for n in _hidden(tmp_path)] == [".shards.partial"]
    r = run_cli("-q", "curate", recordings, "--out", out, "--min-speed", "0")
    assert r.code == 0, r.err
    assert _hidden(tmp_path) == []
    assert (out / "manifest.parquet").exists()


def test_curate_killed_over_an_earlier_output_keeps_it_then_rerun_replaces(
    recordings, tmp_path, run_cli
):
    out = tmp_path / "shards"
    assert run_cli("-q", "curate", recordings, "--out", out, "--min-speed", "0").code == 0
    before = (out / "manifest.parquet").read_bytes()
    _run_killed("writing shards", 10, recordings, out)
    assert (out / "manifest.parquet").read_bytes() == before
    assert run_cli("-q", "curate", recordings, "--out", out, "--min-speed", "0").code == 0
    assert _hidden(tmp_path) == []


def test_import_killed_then_rerun_clears_the_partial_file(tmp_path, run_cli):
    write_udacity_recording(tmp_path / "runs" / "lap1", rows=30)
    out = tmp_path / "rec"
    out.mkdir()
    _run_killed("import", 10, tmp_path / "runs" / "lap1", out)
    assert [p.name.split("-")[0] for p in out.iterdir()] == [".lap1.mcap.partial"]
    r = run_cli("-q", "import", tmp_path / "runs", "--out", out)
    assert r.code == 0, r.err
    assert sorted(p.name for p in out.iterdir()) == ["lap1.mcap"]


# kill -9 in `atn-data train`: before the first checkpoint, after it, and inside the write of
# train.rrd (its partial file complete, not yet renamed). The hooks wrap the real calls.
_TRAIN_CHILD = textwrap.dedent(
    """
    import os, signal, sys
    import atn_data.safe_write as safe_write
    import atn_model.train as training
    from cli.app import main
    point = sys.argv[1]
    def die():
        os.kill(os.getpid(), signal.SIGKILL)
    run_epoch, write_json, commit = training.run_epoch, training.ckpt.write_json, safe_write.commit
    def run_epoch_hook(s, epoch, *args):
        if point == "epoch":
            die()
        return run_epoch(s, epoch, *args)
    def write_json_hook(path, data):
        write_json(path, data)
        if point == "checkpoint" and path.name == "metrics.json":
            die()
    def commit_hook(tmp, path, **kw):
        if point == "log" and path.name == "train.rrd":
            die()
        commit(tmp, path, **kw)
    training.run_epoch = run_epoch_hook
    training.ckpt.write_json = write_json_hook
    safe_write.commit = commit_hook
    sys.argv = ["atn-data", "-q", "train", *sys.argv[2:]]
    main()
    """
)
_TRAIN_ARGS = ("--model", "nvidia", "--batch-size", "4", "--samples-per-epoch", "8")


@pytest.fixture
def shards(tmp_path, run_cli) -> Path:
    write_comma_clip(tmp_path / "comma", frames=40)
    assert run_cli("-q", "import", tmp_path / "comma", "--out", tmp_path / "rec").code == 0
    r = run_cli("-q", "curate", tmp_path / "rec", "--out", tmp_path / "shards", "--min-speed", "0")
    assert r.code == 0, r.err
    return tmp_path / "shards"


@pytest.mark.slow
@pytest.mark.parametrize(
    "point, rerun", [("epoch", []), ("checkpoint", ["--resume"]), ("log", ["--resume"])]
)
def test_train_killed_then_rerun_leaves_no_partial(shards, tmp_path, run_cli, point, rerun):
    """Whatever the killed run staged (the log's complete partial file when killed before its
    rename), the rerun, or the resumed run, leaves no hidden file in the run folder."""
    run = tmp_path / "run"
    args = [shards, "--out", run, *_TRAIN_ARGS, "--epochs", "1" if point == "log" else "2"]
    r = subprocess.run([sys.executable, "-c", _TRAIN_CHILD, point, *map(str, args)])
    assert r.returncode == -signal.SIGKILL
    if point == "log":
        assert [n.split("-")[0] for n in _hidden(run)] == [".train.rrd.partial"]
    r = run_cli("-q", "train", *args, *rerun)
    assert r.code == 0, r.err
    assert _hidden(run) == []
    assert {"model.safetensors", "train.rrd"} <= {p.name for p in run.iterdir()}


def test_a_helper_killed_mid_import_is_one_line_and_no_output(tmp_path, run_cli, monkeypatch):
    """The tub's image worker killed from outside (as the OOM killer does): one error line
    naming the process and its signal, exit 1, and no recording left behind."""
    from atn_data.importers import donkey
    from tests.fixtures.donkey_tub import write_donkey_tub

    write_donkey_tub(tmp_path / "tub", records=300)
    importer, read = os.getpid(), donkey._read_images

    def killed(tub, names):  # the worker dies; the import reads on while it waits for it
        if os.getpid() == importer:
            return read(tub, names)
        os.kill(os.getpid(), signal.SIGKILL)

    monkeypatch.setattr(donkey, "_read_images", killed)
    r = run_cli("-q", "import", tmp_path / "tub", "--out", tmp_path / "rec")
    assert r.code == 1
    assert r.err.count("\n") == 1 and "image worker process died (exit code -9)" in r.err
    assert not (tmp_path / "rec").exists() or not any((tmp_path / "rec").iterdir())
