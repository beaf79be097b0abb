"""Curation speed against its floor, measured in the same run.

The floor is what any curation of these recordings must do: read every camera frame from the
MCAP files and decode it as curate does to judge it (libjpeg's 1/8-scale greyscale decode, its
mean luma), nothing else. Curate also matches the signals to the frames, judges, splits,
balances, and copies the kept frames into shards, so its ratio to the floor says what all that
costs on top of the decode it cannot skip.

Curate runs up to three ways in the same rounds, each against the same floor: as it was before
its newer features (duplicates, quality faults, tags; `--before`, the commit their work started
from, extracted from git, as those features cannot be switched off), as it is with its default
options, and as it is with `--curate-args` on top (by default the features' options that are
off unless asked for), so one run prints the ratio without the features and with them.

    .venv/bin/python benchmarks/curate_speed.py [--clips 4] [--frames 1500] [--repeat 3]
        [--recordings DIR [--glob 'desert-*.mcap']] [--curate-args "--drop-test-twins"]
        [--before ec87961 | --before none]
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TARGET_FEATURES_RATIO = 1.3  # curate with the features on against curate without, wall
# The commit the perceptual hashes, quality faults and tags branched from: curate without them.
BEFORE_FEATURES = "ec87961"
ALL_FEATURES = "--drop-test-twins --drop-blur"  # the features' options that are off by default

SECTION_CPU = """
import os, resource
from settle import settle  # benchmarks/settle.py: the libraries' start-up threads idle first
def cpu_s():
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime
"""

FLOOR = (
    SECTION_CPU
    + """
import sys, time, json
from pathlib import Path
import cv2, numpy as np
from mcap.reader import SeekingReader
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
paths = [Path(p) for p in json.loads(sys.argv[1])]
topic = sys.argv[2]
settle()
c = cpu_s(); t = time.perf_counter(); n = 0; total = 0.0
for path in paths:
    with open(path, "rb") as f:
        for _s, _c, m in SeekingReader(f).iter_messages(topics=[topic], log_time_order=False):
            data = CompressedImage.FromString(m.data).data
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
            total += float(img.mean()); n += 1
seconds = time.perf_counter() - t
print(json.dumps({"frames": n, "seconds": seconds, "section_cpu_s": cpu_s() - c}))
"""
)

CURATE = (
    SECTION_CPU
    + """
import sys, time, json
sys.path.insert(0, sys.argv[4])
import atn_data.curate.pipeline  # polars, OpenCV, mcap: loaded before the clock starts
from cli.app import app
paths, out, extra = json.loads(sys.argv[1]), sys.argv[2], json.loads(sys.argv[3])
settle()
c = cpu_s(); t = time.perf_counter()
try:
    app(["-q", "curate", *paths, "--out", out, "--overwrite", *extra], standalone_mode=False)
except SystemExit as exc:
    if exc.code:
        raise
seconds = time.perf_counter() - t
report = json.load(open(f"{out}/report.json"))
print(json.dumps({"frames": report["totals"]["frames"], "kept": report["totals"]["kept_frames"],
                  "seconds": seconds, "section_cpu_s": cpu_s() - c}))
"""
)


def _scene(i: int, clip: int) -> np.ndarray:
    """A road in perspective that curves and drifts, with noise: JPEG costs what camera frames
    cost, and no two frames are alike."""
    rng = np.random.default_rng(1000 * clip + i // 30)
    h, w = 160, 320
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.where((y < 60)[..., None], np.float32(170), np.float32(95)) * np.ones(3, np.float32)
    centre = w / 2 + 50 * np.sin(i / 90 + clip) * (1 - (y - 60) / 100)
    road = (y >= 60) & (np.abs(x - centre) < (y - 60) * 1.5 + 4)
    img[road] = (60, 60, 65)
    lane = (y >= 60) & (np.abs(x - centre) < 1.5) & ((y + i) % 20 < 10)
    img[lane] = (230, 230, 230)
    img += rng.normal(0, 6, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def make_recordings(root: Path, clips: int, frames: int) -> list[Path]:
    """Udacity-like recordings as the importer writes them: 15 Hz JPEG frames, road-wheel
    steering, kinematics and controls per frame; one stretch of each clip slow (a jam)."""
    sys.path.insert(0, str(ROOT))
    from atn_data.layout import CAMERA_FRONT, Provenance, RecordingWriter

    paths = []
    for c in range(clips):
        path = root / f"desert-driver{c + 1}-lap1.mcap"
        prov = Provenance(source_format="udacity", clip_id=path.stem)
        with RecordingWriter(path, prov) as w:
            for i in range(frames):
                t = 1_700_000_000_000_000_000 + c * 10**12 + round(i * 1e9 / 15)
                ok, jpg = cv2.imencode(
                    ".jpg", _scene(i, c)[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90]
                )
                w.image(CAMERA_FRONT, t, jpg.tobytes(), "jpeg")
                w.steering(t, 8.0 * np.sin(i / 40 + c), "road_wheel")
                speed = 2.0 if frames // 3 <= i < frames // 3 + 120 else 12.0
                w.kinematics(
                    t,
                    speed_mps=speed,
                    accel_mps2=0.0,
                    heading_deg=0.0,
                    curb_distance_m=0.5,
                    yaw_rate_dps=0.0,
                )
                w.controls(t, throttle=0.3, brake=0.0)
        paths.append(path)
    return paths


def _run(code: str, *args: str, root: Path = ROOT) -> dict:
    proc = subprocess.run(
        [sys.executable, "-c", code, *args],
        stdout=subprocess.PIPE,
        text=True,
        cwd=root,
        env={**os.environ, "PYTHONPATH": os.pathsep.join((str(root), str(HERE)))},
    )
    if proc.returncode != 0:
        raise SystemExit(f"benchmark child exited {proc.returncode}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def extract_revision(rev: str, dest: Path) -> str:
    """The repository's tree at `rev` written under `dest` (git archive); its short hash."""
    try:
        short = subprocess.run(
            ["git", "rev-parse", "--short", f"{rev}^{{commit}}"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        archive = subprocess.run(
            ["git", "archive", "--format=tar", short], cwd=ROOT, capture_output=True, check=True
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        why = (getattr(exc, "stderr", None) or str(exc)).strip()
        raise SystemExit(
            f"--before {rev}: not a commit of this checkout ({why!s:.200}); "
            "--before none leaves it out"
        ) from exc
    dest.mkdir()
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return short


def _median(runs: list[dict]) -> dict:
    out = dict(runs[0])
    for key in ("seconds", "section_cpu_s"):
        out[key] = statistics.median(r[key] for r in runs)
    return out


def processor() -> str:
    """The processor's model name, as lscpu gives it."""
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown processor"
    for line in text.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown processor"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=4)
    parser.add_argument("--frames", type=int, default=1500, help="frames per made clip")
    parser.add_argument("--repeat", type=int, default=3, help="alternating runs of each side")
    parser.add_argument(
        "--recordings", type=Path, help="curate these .mcap files (a folder) instead of made ones"
    )
    parser.add_argument(
        "--glob", default="*.mcap", help="which files of --recordings (one steering frame)"
    )
    parser.add_argument(
        "--curate-args",
        default=ALL_FEATURES,
        help="`atn-data curate` options of the third way, quoted as one string ('' for none)",
    )
    parser.add_argument(
        "--before",
        default=BEFORE_FEATURES,
        help="curate as of this commit too, the features' absence ('none' to skip)",
    )
    args = parser.parse_args()
    sys.path.insert(0, str(HERE))
    from machine_speed import python_loop_ms

    extra = shlex.split(args.curate_args)
    before = None if args.before.lower() == "none" else args.before
    probe_before, load_before = python_loop_ms(), os.getloadavg()[0]
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if before:
            before = extract_revision(before, tmp / "before")
        if args.recordings:
            paths = sorted(args.recordings.glob(args.glob))
        else:
            (tmp / "rec").mkdir()
            paths = make_recordings(tmp / "rec", args.clips, args.frames)
        os.sync()
        names = json.dumps([str(p) for p in paths])
        floors, old, plain, featured = [], [], [], []
        for k in range(args.repeat):
            floors.append(_run(FLOOR, names, "/camera/front"))
            if before:
                code = str(tmp / "before")
                old.append(
                    _run(CURATE, names, str(tmp / f"old{k}"), "[]", code, root=tmp / "before")
                )
            plain.append(_run(CURATE, names, str(tmp / f"plain{k}"), "[]", str(ROOT)))
            if extra:
                featured.append(
                    _run(CURATE, names, str(tmp / f"feat{k}"), json.dumps(extra), str(ROOT))
                )
    floor, cur = _median(floors), _median(plain)
    print(f"processor: {processor()}, {os.cpu_count()} cores; started {started}")
    print(
        f"recordings: {len(paths)}, {floor['frames']} frames"
        + ("" if args.recordings else f" (made: {args.clips} clips x {args.frames}, 15 Hz)")
    )
    print(f"each side run {args.repeat} times, alternately; medians below")

    def line(name: str, side: dict) -> None:
        fps = side["frames"] / side["seconds"]
        us = side["section_cpu_s"] / side["frames"] * 1e6
        wall = (side["seconds"] / side["frames"]) / (floor["seconds"] / floor["frames"])
        cpu = (side["section_cpu_s"] / side["frames"]) / (floor["section_cpu_s"] / floor["frames"])
        against = (
            f"; against the floor: wall {wall:.2f}x, CPU {cpu:.2f}x" if side is not floor else ""
        )
        print(f"{name:<52}: {fps:8.1f} frames/s, CPU {us:6.0f} us a frame{against}")

    def growth(name: str, side: dict, base: dict, judged: bool) -> None:
        wall, cpu = side["seconds"] / base["seconds"], side["section_cpu_s"] / base["section_cpu_s"]
        verdict = ""
        if judged:
            ok = wall <= TARGET_FEATURES_RATIO
            verdict = f" (target <= {TARGET_FEATURES_RATIO}x wall): {'PASS' if ok else 'FAIL'}"
        print(f"{name}: wall {wall:.2f}x, CPU {cpu:.2f}x{verdict}")

    line("floor (read frames + 1/8-scale greyscale decode)", floor)
    if before:
        line(f"curate before the features ({before}, kept {_median(old)['kept']})", _median(old))
    line(f"curate now, default options (kept {cur['kept']})", cur)
    if extra:
        feat = _median(featured)
        line(f"curate now {args.curate_args} (kept {feat['kept']})", feat)
    if before:
        growth("now against before the features, default options", cur, _median(old), not extra)
        if extra:
            growth(f"now {args.curate_args} against before the features", feat, _median(old), True)
    elif extra:
        growth(f"now {args.curate_args} against now's default options", feat, cur, True)
    print(
        f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after; speed probe "
        f"{probe_before:.0f} ms before, {python_loop_ms():.0f} ms after (machine_speed.py)"
    )


if __name__ == "__main__":
    main()
