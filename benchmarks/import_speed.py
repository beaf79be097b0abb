"""Import speed of a Comma-format clip against its floor, measured in the same run.

The floor is what any importer must do: read the frames from the HDF5 file and JPEG-encode them
with OpenCV, nothing else. Each side runs in its own process so its peak RSS is its own; the
import also runs on a clip half as long to show that memory is flat in clip length. For
comparison, not as targets: the floor with X mapped as the import maps it, the floor's work in
two halves run side by side (on a shared VM two busy processes may each run slower than one
alone), the output's write and the sources' hash on their own.

    .venv/bin/python benchmarks/import_speed.py [--frames 5000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np

TARGET_RATIO = 1.2  # wall, near idle on 2 cores: the import's work splits over both
TARGET_CPU_RATIO = 1.2  # import's CPU per frame against the floor's
HERE = str(Path(__file__).resolve().parent)
RSS_LIMIT_MB = 500


def _scene(i: int) -> np.ndarray:
    """A road-like frame with texture, so JPEG costs what it costs on camera frames."""
    rng = np.random.default_rng(i // 50)
    h, w = 160, 320
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    sky = np.stack([110 + 60 * (1 - y / 80), 150 + 40 * (1 - y / 80), 220 - 20 * y / 80], -1)
    ground = np.stack([90 + 30 * y / h, 85 + 25 * y / h, 80 + 20 * y / h], -1)
    img = np.where((y < 70)[..., None], sky, ground)
    centre = w / 2 + 40 * np.sin(i / 80) * (1 - (y - 70) / 90)
    road = (y >= 70) & (np.abs(x - centre) < (y - 70) * 1.6 + 4)
    img[road] = (60, 60, 65)
    lane = (y >= 70) & (np.abs(x - centre) < 1.5) & ((y + i) % 20 < 10)
    img[lane] = (230, 230, 230)
    img += rng.normal(0, 6, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_clip(root: Path, frames: int) -> Path:
    """A Comma research clip pair: X at 20 Hz, a 100 Hz log with float cam1_ptr."""
    (root / "camera").mkdir(parents=True)
    (root / "log").mkdir()
    name = "2016-02-02--10-16-58"
    with h5py.File(root / "camera" / f"{name}.h5", "w") as f:
        x = f.create_dataset("X", (frames, 3, 160, 320), dtype=np.uint8)
        for a in range(0, frames, 250):
            b = min(a + 250, frames)
            x[a:b] = np.stack([_scene(i).transpose(2, 0, 1) for i in range(a, b)])
    write_log(root / "log" / f"{name}.h5", frames)
    return root


def write_log(path: Path, frames: int, clip: int = 0) -> None:
    """The clip's 100 Hz log (five rows a frame); `clip` shifts its start by an hour and its
    steering's phase, so clips of one set differ."""
    rows = frames * 5
    with h5py.File(path, "w") as f:
        f["times"] = 1454407018.0 + 3600 * clip + np.arange(rows) / 100
        f["cam1_ptr"] = (np.arange(rows) // 5).astype(np.float64)
        f["steering_angle"] = np.round(50 * np.sin(np.arange(rows) / 400 + clip)) * 10
        f["speed"] = np.full(rows, 27.0)
        f["speed_abs"] = np.full(rows, 27.0)
        f["car_accel"] = np.zeros(rows)
        f["gas"] = np.full(rows, 0.1)
        f["brake"] = np.zeros(rows)


# CPU of the timed section, read the same way in both children: getrusage of the process
# (RUSAGE_SELF: all its threads, the import's hashing thread too) plus its reaped children
# (RUSAGE_CHILDREN: the import's encode workers, which run_job's pool joins before it
# returns). `children_left` checks that: it reaps any child that ended and says whether one
# still runs (whose CPU RUSAGE_CHILDREN would miss).
SECTION_CPU = """
import os, resource
def cpu_s():
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime
def sys_s():
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_stime + c.ru_stime
def children_left():
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return False  # no child at all: every one was reaped, its CPU is counted
        if pid == 0:
            return True
"""

FLOOR = (
    SECTION_CPU
    + """
import sys, time, h5py, cv2, json, mmap
import numpy as np
sys.path.insert(0, sys.argv[2])
from memory import peak_rss_mb
from settle import settle
path, mapped = sys.argv[1], sys.argv[3] == "mapped"
part, parts = map(int, (sys.argv[4] if len(sys.argv) > 4 else "0/1").split("/"))
def slices(f, X):  # X 128 frames at a time: read by h5py, or views of a map of the file
    lo, hi = X.shape[0] * part // parts, X.shape[0] * (part + 1) // parts  # this part's frames
    for a in range(lo, hi, 128):
        b = min(a + 128, hi)
        if not mapped:
            yield X[a:b]
            continue
        size = X[0].nbytes
        start = X.id.get_offset() + a * size
        lo = start - start % mmap.ALLOCATIONGRANULARITY
        m = mmap.mmap(f.fileno(), start - lo + (b - a) * size, access=mmap.ACCESS_READ, offset=lo)
        yield np.frombuffer(m, np.uint8, (b - a) * size, start - lo).reshape(b - a, *X.shape[1:])
settle()  # the libraries' start-up threads idle first (settle.py)
c = cpu_s(); k = sys_s(); t = time.perf_counter(); n = 0
with h5py.File(path, "r") as h5, open(path, "rb") as f:
    X = h5["X"]
    for chunk in slices(f, X):
        for img in chunk:
            bgr = cv2.merge((img[2], img[1], img[0]))  # the fastest CHW RGB -> HWC BGR
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95]); n += 1
        del img, chunk
seconds = time.perf_counter() - t; left = children_left(); section_cpu = cpu_s() - c
print(json.dumps({"frames": n, "seconds": seconds, "rss_mb": peak_rss_mb(), "section_cpu_s":
                  section_cpu, "section_sys_s": sys_s() - k, "children_left": left}))
"""
)

IMPORT = (
    SECTION_CPU
    + """
import sys, time, json
from pathlib import Path
sys.path.insert(0, sys.argv[3])
from memory import peak_rss_mb
from settle import settle
from atn_data.importers import ImportOptions, discover, run_job
(job,) = discover(Path(sys.argv[1]))
settle()  # the libraries' start-up threads idle first (settle.py)
c = cpu_s(); k = sys_s(); t = time.perf_counter()
r = run_job(job, Path(sys.argv[2]), ImportOptions(), overwrite=True)
seconds = time.perf_counter() - t; left = children_left(); section_cpu = cpu_s() - c
workers_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024  # forked, no exec
print(json.dumps({"frames": r.frames, "seconds": seconds, "rss_mb": peak_rss_mb(),
                  "workers_mb": workers_mb, "section_cpu_s": section_cpu,
                  "section_sys_s": sys_s() - k, "children_left": left}))
"""
)

# Not part of the floor: writing the import's output, as many bytes in 4 MiB writes to a new
# file and an fsync, so that the kernel's share of the import's CPU (page cache, writeback;
# on a VM whose new guest pages fault on the host, about ten times a bare machine's) can be
# told apart from the import's own. Each round writes its own file, kept to the end: pages
# freed just before a write are reused warm, which would flatter whichever side came next.
WRITE = (
    SECTION_CPU
    + """
import sys, time, json
path, size = sys.argv[1], int(sys.argv[2]); block = bytes(range(256)) * 16384
c = cpu_s(); k = sys_s(); t = time.perf_counter()
with open(path, "wb", buffering=0) as f:
    for a in range(0, size, len(block)):
        f.write(block[: min(len(block), size - a)])
    os.fsync(f.fileno())
seconds = time.perf_counter() - t; section_cpu = cpu_s() - c
print(json.dumps({"seconds": seconds, "rss_mb": 0, "section_cpu_s": section_cpu,
                  "section_sys_s": sys_s() - k, "children_left": False}))
"""
)


# Not part of the floor either: the provenance's digests, BLAKE3 of the clip's two files, made
# by the import's own call (`source_file_entries`, mapped, as its worker makes it), so that the
# share of the import's CPU that hashing its sources takes can be told apart from the rest.
HASH = (
    SECTION_CPU
    + """
import sys, time, json
from pathlib import Path
sys.path.insert(0, sys.argv[2])
from settle import settle
from atn_data.importers.common import source_file_entries
paths = [Path(p) for p in sys.argv[1].split(",")]
settle()
c = cpu_s(); k = sys_s(); t = time.perf_counter()
source_file_entries(paths, 2, True)
seconds = time.perf_counter() - t; section_cpu = cpu_s() - c
print(json.dumps({"seconds": seconds, "rss_mb": 0, "section_cpu_s": section_cpu,
                  "section_sys_s": sys_s() - k, "children_left": False}))
"""
)

# Where each side's CPU goes, from one more run of each, instrumented (not timed): the floor's
# read and encode (CPU of the process around each), the import's stages by the function that
# does them, in the process that runs it (the workers' stages written to files, one per
# process, which the parent sums): the log reader and planner, the writer (payloads,
# MCAP records, the file) and its finish, in the import's process; the frames' read, merge and
# JPEG encode and the source hash in the encode workers; what is left in either (pool start,
# IPC, provenance, exit) by difference with the whole.
STAGED_FLOOR = """
import sys, json, resource, h5py, cv2
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
stages = {"read X (h5py)": 0.0, "merge planes + JPEG encode": 0.0}; n = 0
sys.path.insert(0, sys.argv[2])
from settle import settle
settle()  # else the spin of OpenCV's OpenBLAS thread after `import cv2` counts in the stages
start = cpu()
with h5py.File(sys.argv[1], "r") as h5:
    X = h5["X"]
    for a in range(0, X.shape[0], 128):
        c = cpu(); chunk = X[a:a + 128]; stages["read X (h5py)"] += cpu() - c
        for img in chunk:
            c = cpu(); bgr = cv2.merge((img[2], img[1], img[0]))
            cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
            stages["merge planes + JPEG encode"] += cpu() - c; n += 1
        del img, chunk  # as the timed floor: the next block may reuse this one's memory
stages["loop and rest"] = cpu() - start - sum(stages.values())
print(json.dumps({"frames": n, "stages": stages, "rss_mb": 0}))
"""

STAGED_IMPORT = """
import os, sys, json, resource
from pathlib import Path
import atn_data.importers.comma as comma
import atn_data.importers.common as common
import atn_data.layout as layout
from atn_data.importers import ImportOptions, discover, run_job
TALLY = Path(sys.argv[3])
def cpu(who=resource.RUSAGE_SELF):
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime
def thread_cpu():
    r = resource.getrusage(resource.RUSAGE_THREAD)
    return r.ru_utime + r.ru_stime
main = {}
def in_main(name, fn):
    def timed(*a, **k):
        c = thread_cpu()
        try:
            return fn(*a, **k)
        finally:
            main[name] = main.get(name, 0.0) + thread_cpu() - c
    return timed
tally = {}
def in_worker(name, fn, report=True):
    def timed(*a, **k):
        c = cpu()
        try:
            return fn(*a, **k)
        finally:
            tally[name] = tally.get(name, 0.0) + cpu() - c
            if report:  # this worker's totals so far, after the task, outside its timing
                (TALLY / str(os.getpid())).write_text(json.dumps(tally))
    timed.__module__, timed.__qualname__ = fn.__module__, fn.__qualname__  # pickled by name
    return timed
comma.encode_frames = in_worker("encode_frames", comma.encode_frames)
comma.encode_planes = in_worker("merge planes + JPEG encode", comma.encode_planes, False)
common.source_file_entries = in_worker("hash sources (BLAKE3)", common.source_file_entries)
comma.source_file_entries = common.source_file_entries
comma._plan_block = in_main("read log + plan blocks", comma._plan_block)
comma._write_block = in_main("write records (payloads, MCAP, file)", comma._write_block)
layout.RecordingWriter.__exit__ = in_main("finish MCAP + fsync", layout.RecordingWriter.__exit__)
(job,) = discover(Path(sys.argv[1]))
sys.path.insert(0, sys.argv[4])
from settle import settle
settle()  # as the floor's: the libraries' start-up threads idle first
c, w = cpu(), cpu(resource.RUSAGE_CHILDREN)
r = run_job(job, Path(sys.argv[2]), ImportOptions(), overwrite=True)
own, workers = cpu() - c, cpu(resource.RUSAGE_CHILDREN) - w
print(json.dumps({"frames": r.frames, "main": main, "own": own, "workers": workers,
                  "rss_mb": 0}))
"""


def _staged(cam: Path, clip: Path, out: Path, tmp: Path) -> tuple[dict, dict]:
    """Per-stage CPU seconds of one instrumented run of each side (see STAGED_FLOOR)."""
    floor = _run_measured(STAGED_FLOOR, str(cam), HERE)
    tally = tmp / "tally"
    tally.mkdir()
    imp = _run_measured(STAGED_IMPORT, str(clip), str(out), str(tally), HERE)
    done: dict[str, float] = {}
    for path in tally.iterdir():  # one file per worker: its stages' totals
        for name, seconds in json.loads(path.read_text()).items():
            done[name] = done.get(name, 0.0) + seconds
    encode = done.pop("merge planes + JPEG encode", 0.0)
    stages = {"main: " + k: v for k, v in imp["main"].items()}
    stages["main: rest (pool start, IPC threads, provenance)"] = imp["own"] - sum(
        imp["main"].values()
    )
    stages["workers: read X (mapped) + slot copy"] = done.pop("encode_frames", 0.0) - encode
    stages["workers: merge planes + JPEG encode"] = encode
    for name, seconds in done.items():
        stages["workers: " + name] = seconds
    stages["workers: rest (IPC, pickling, exit)"] = imp["workers"] - sum(
        v for k, v in stages.items() if k.startswith("workers: ")
    )
    return (
        {"frames": floor["frames"], "stages": floor["stages"]},
        {"frames": imp["frames"], "stages": stages},
    )


def _print_stages(floor: dict, imp: dict) -> None:
    """Each side's stages in us of CPU per frame, and the totals' ratio."""
    print("where the CPU goes (one more run of each, instrumented; us of CPU per frame):")
    for name, side in (("floor", floor), ("import", imp)):
        total = sum(side["stages"].values()) / side["frames"] * 1e6
        print(f"  {name} {total:.0f} us in all")
        for stage, seconds in side["stages"].items():
            print(f"    {stage:52s} {seconds / side['frames'] * 1e6:7.1f}")
    ratio = sum(imp["stages"].values()) / imp["frames"]
    ratio /= sum(floor["stages"].values()) / floor["frames"]
    print(f"  import/floor, instrumented: {ratio:.2f}x")


def _run_side_by_side(code: str, *args: str) -> dict:
    """`code` twice at once, each on its half of the frames (its last argument `0/2`, `1/2`):
    the floor's work split over two processes, as the import splits its encoding over two
    workers, so that both pay what running two processes at once costs on this machine."""
    procs = [_start(code, *args, f"{k}/2") for k in range(2)]
    results = [_finish(proc) for proc in procs]
    return {
        "frames": sum(r["frames"] for r in results),
        "seconds": max(r["seconds"] for r in results),
        "section_cpu_s": sum(r["section_cpu_s"] for r in results),
    }


def _run_measured(code: str, *args: str) -> dict:
    """Run `code` in a fresh interpreter; its JSON line plus its own peak RSS (wait4)."""
    return _finish(_start(code, *args))


def _start(code: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> dict:
    """A started child's JSON line, its peak RSS and its CPU (wait4), once it has exited."""
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"benchmark child exited {proc.returncode}")
    result = json.loads(out.strip().splitlines()[-1])
    result["peak_rss_mb"] = result.pop("rss_mb")  # VmHWM: ru_maxrss counts the parent
    result["cpu_s"] = usage.ru_utime + usage.ru_stime
    return result


def _median_run(runs: list[dict]) -> dict:
    """One side's runs as one: median times and CPU, the highest peak RSS."""
    out = dict(runs[0])
    for key in ("seconds", "section_cpu_s", "section_sys_s", "cpu_s"):
        out[key] = statistics.median(r[key] for r in runs)
    for key in ("peak_rss_mb", "workers_mb"):
        if key in out:
            out[key] = max(r[key] for r in runs)
    out["children_left"] = any(r["children_left"] for r in runs)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5000)
    parser.add_argument(
        "--repeat", type=int, default=3, help="runs of each side, alternately (medians count)"
    )
    args = parser.parse_args()
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        long_clip = make_clip(tmp / "long", args.frames)
        short_clip = make_clip(tmp / "short", args.frames // 2)
        os.sync()  # the clips' pages written back now, not by the kernel while either side runs
        cam = next((long_clip / "camera").glob("*.h5"))
        sources = ",".join(str(next((long_clip / d).glob("*.h5"))) for d in ("camera", "log"))
        floors, mapped_floors, imports, writes, hashes, pairs = [], [], [], [], [], []
        size = 0
        for k in range(args.repeat):
            floors.append(_run_measured(FLOOR, str(cam), HERE, "h5py"))
            mapped_floors.append(_run_measured(FLOOR, str(cam), HERE, "mapped"))
            hashes.append(_run_measured(HASH, sources, HERE))
            pairs.append(_run_side_by_side(FLOOR, str(cam), HERE, "mapped"))
            if size:
                writes.append(_run_measured(WRITE, str(tmp / f"write{k}.bin"), str(size)))
            imports.append(_run_measured(IMPORT, str(long_clip), str(tmp / "out"), HERE))
            size = sum(p.stat().st_size for p in (tmp / "out").glob("*.mcap"))
        writes.append(_run_measured(WRITE, str(tmp / "write.bin"), str(size)))
        short = _run_measured(IMPORT, str(short_clip), str(tmp / "out_short"), HERE)
        staged = _staged(cam, long_clip, tmp / "out_staged", tmp)
        out_mb = sum(p.stat().st_size for p in (tmp / "out").glob("*.mcap")) / 2**20
    floor, imp, write = _median_run(floors), _median_run(imports), _median_run(writes)
    hashed = _median_run(hashes)
    mapped_floor = _median_run(mapped_floors)
    round_ratios = [  # in the order run: the machine's drift shows
        (i["section_cpu_s"] / i["frames"]) / (f["section_cpu_s"] / f["frames"])
        for f, i in zip(floors, imports, strict=True)
    ]
    fps_floor = floor["frames"] / floor["seconds"]
    fps_import = imp["frames"] / imp["seconds"]
    ratio = fps_import / fps_floor
    print(f"clip: {args.frames} frames, 160x320 RGB, 100 Hz log; output {out_mb:.0f} MB")
    print(
        f"each side run {args.repeat} times, alternately; medians below (the timed-section CPU "
        f"ratio of each round: {', '.join(f'{r:.2f}x' for r in round_ratios)})"
    )
    per_frame = [  # which side moved from round to round
        f"{f['section_cpu_s'] / f['frames'] * 1e6:.0f}/{i['section_cpu_s'] / i['frames'] * 1e6:.0f}"
        for f, i in zip(floors, imports, strict=True)
    ]
    print(f"CPU us a frame of each round, floor/import: {', '.join(per_frame)}")
    print(
        f"floor  (h5py read + cv2 JPEG q95): {fps_floor:8.1f} frames/s  "
        f"peak RSS {floor['peak_rss_mb']:.0f} MB"
    )
    print(
        f"import (atn-data, 1 clip)        : {fps_import:8.1f} frames/s  "
        f"peak RSS {imp['peak_rss_mb']:.0f} MB"
    )
    print(
        f"import's encode workers (forked, pages shared with it): peak RSS "
        f"{imp['workers_mb']:.0f} MB each at most"
    )
    for name, side in (("floor", floor), ("import", imp)):
        if side["children_left"]:
            raise SystemExit(f"{name}: a child still ran after the timed section, CPU uncounted")
    sec_floor, sec_import = (r["section_cpu_s"] / r["frames"] * 1e6 for r in (floor, imp))
    sys_floor, sys_import = (r["section_sys_s"] / r["frames"] * 1e6 for r in (floor, imp))
    write_us = write["section_cpu_s"] / imp["frames"] * 1e6
    all_floor, all_import = (r["cpu_s"] / r["frames"] * 1e6 for r in (floor, imp))
    print(
        f"CPU time per frame over the timed section (the one the wall clock times: after each "
        f"child's imports, up to the end of its work; the import's 2 encode workers included, "
        f"joined when run_job returns): floor {sec_floor:.0f} us, import {sec_import:.0f} us "
        "(the import also hashes its sources and writes 15 log messages per frame); of it "
        f"in the kernel: floor {sys_floor:.0f} us, import {sys_import:.0f} us"
    )
    print(
        f"writing the output's {out_mb:.0f} MB to a new file and fsync (not in the floor): "
        f"{write_us:.0f} us of CPU per frame, {1e6 * write['section_sys_s'] / imp['frames']:.0f}"
        f" us of it in the kernel; import/(floor + that write) = "
        f"{sec_import / (sec_floor + write_us):.2f}x (for comparison only, not the target)"
    )
    hash_us = hashed["section_cpu_s"] / imp["frames"] * 1e6
    print(
        f"BLAKE3 of the clip's camera and log files, as the import's worker makes the "
        f"provenance's digests (not in the floor): {hash_us:.0f} us of CPU per frame; "
        f"import/(floor + that hash) = {sec_import / (sec_floor + hash_us):.2f}x (for comparison "
        "only, not the target)"
    )
    pair_each = [r["section_cpu_s"] / r["frames"] * 1e6 for r in pairs]
    pair_us = statistics.median(pair_each)
    pair_fps = statistics.median(r["frames"] / r["seconds"] for r in pairs)
    print(
        f"floor (mapped) in two halves side by side, as the import's two workers run: "
        f"{pair_us:.0f} us of CPU per frame (round by round: "
        f"{', '.join(f'{us:.0f}' for us in pair_each)}), "
        f"{pair_fps:.0f} frames/s; import/that = {sec_import / pair_us:.2f}x CPU, "
        f"{fps_import / pair_fps:.2f}x frames/s (for comparison only, not the target)"
    )
    mapped_us = mapped_floor["section_cpu_s"] / mapped_floor["frames"] * 1e6
    print(
        f"floor with X read through a memory map, as the import's workers read it, instead of "
        f"h5py: {mapped_us:.0f} us of CPU per frame; import/that = {sec_import / mapped_us:.2f}x"
        " (for comparison only, not the target)"
    )
    print(
        f"CPU time per frame of the whole process (wait4, interpreter start-up and imports "
        f"too): floor {all_floor:.0f} us, import {all_import:.0f} us; outside the timed "
        f"section (start-up, imports, exit) floor {floor['cpu_s'] - floor['section_cpu_s']:.2f}"
        f" s, import {imp['cpu_s'] - imp['section_cpu_s']:.2f} s, once per process whatever "
        f"the clip's length (this clip: {args.frames} frames; a Comma clip: 40k-100k)"
    )
    print(
        f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after, on "
        f"{os.cpu_count()} cores (wall ratios are noisy)"
    )
    print(
        f"import of a clip half as long    : peak RSS {short['peak_rss_mb']:.0f} MB "
        f"(long/short {imp['peak_rss_mb'] / short['peak_rss_mb']:.2f}x)"
    )
    _print_stages(*staged)
    print(
        f"ratio import/floor = {ratio:.2f}x (target >= {TARGET_RATIO}x): "
        f"{'PASS' if ratio >= TARGET_RATIO else 'FAIL'}"
    )
    cpu_ratio = sec_import / sec_floor
    cpu_ok = cpu_ratio <= TARGET_CPU_RATIO
    print(
        f"CPU per frame import/floor = {cpu_ratio:.2f}x over the timed section, as the wall "
        f"ratio (target <= {TARGET_CPU_RATIO}x): {'PASS' if cpu_ok else 'FAIL'}"
    )
    print(
        f"CPU per frame import/floor = {all_import / all_floor:.2f}x over the whole process "
        "(start-up included)"
    )
    rss_ok = imp["peak_rss_mb"] < RSS_LIMIT_MB
    print(
        f"peak RSS {imp['peak_rss_mb']:.0f} MB (target < {RSS_LIMIT_MB} MB): "
        f"{'PASS' if rss_ok else 'FAIL'}"
    )


if __name__ == "__main__":
    main()
