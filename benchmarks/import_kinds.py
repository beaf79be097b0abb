"""Import speed and peak memory of each newer source kind (comma2k19, Udacity Challenge 2
bags, DonkeyCar tubs) against its decode floor, measured in the same run.

The floor is what any importer of that kind must do, nothing else: comma2k19, decode the
HEVC stream with PyAV, resize to 320x160 and JPEG-encode each frame; a bag, read and
deserialize its camera and steering messages with rosbags; a tub, parse its catalog lines, read
every image file and decode it at 1/8 scale (corrupt images must be found). Imports also hash
their sources for the provenance; the floors do not. Every run is a process of its own, so its
peak RSS is its own; each kind is imported at two clip lengths to show that memory stays flat
in the length of a clip.

    .venv/bin/python benchmarks/import_kinds.py [--frames 300] [--kinds comma2k19,bag,donkey]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# VmHWM, the process's own peak: getrusage's ru_maxrss keeps the forking parent's across exec.
_PEAK = """
def peak_rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
"""

_IMPORT = (
    _PEAK
    + """
import json, sys, time
from pathlib import Path
from atn_data.importers import ImportOptions, discover, run_job
(job,) = discover(Path(sys.argv[1]))
t = time.perf_counter()
r = run_job(job, Path(sys.argv[2]), ImportOptions(), overwrite=True)
dt = time.perf_counter() - t
print(json.dumps({"frames": r.frames, "seconds": dt, "rss_mb": peak_rss_mb()}))
"""
)

_FLOORS = {
    "comma2k19": """
import av, cv2
c = av.open(str(src / "video.hevc"), format="hevc")
c.streams.video[0].thread_type = "AUTO"
for f in c.decode(video=0):
    small = cv2.resize(f.to_ndarray(format="bgr24"), (320, 160), interpolation=cv2.INTER_AREA)
    cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 95])
    n += 1
""",
    "bag": """
from rosbags.highlevel import AnyReader
with AnyReader([src]) as r:
    conns = [c for c in r.connections if "camera" in c.topic or "steering" in c.topic]
    for conn, _, raw in r.messages(connections=conns):
        r.deserialize(raw, conn.msgtype)
        n += conn.topic.startswith("/center_camera")
""",
    "donkey": """
import json as j
import cv2, numpy as np
for cat in sorted(src.glob("catalog_*.catalog")):
    for line in open(cat, "rb"):
        rec = j.loads(line)
        data = (src / "images" / rec["cam/image_array"]).read_bytes()
        cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
        n += 1
""",
}
_FLOOR = (
    _PEAK.replace("{", "{{").replace("}", "}}")
    + """
import json, sys, time
from pathlib import Path
src = Path(sys.argv[1]); n = 0
t = time.perf_counter()
{body}
dt = time.perf_counter() - t
print(json.dumps({{"frames": n, "seconds": dt, "rss_mb": peak_rss_mb()}}))
"""
)


def _run(code: str, *args: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, check=True
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def make(kind: str, root: Path, frames: int) -> Path:
    """A source of `kind` holding `frames` front-camera frames, written as the real tool does."""
    sys.path.insert(0, str(ROOT))
    if kind == "comma2k19":
        from tests.fixtures.comma2k19 import write_segment

        return write_segment(root, frames=frames)
    if kind == "bag":
        from tests.fixtures.ros_bags import CAMERA_HZ, write_udacity_bag

        root.mkdir(parents=True, exist_ok=True)
        write_udacity_bag(root / "HMB_1.bag", seconds=frames / CAMERA_HZ)
        return root / "HMB_1.bag"
    from tests.fixtures.donkey_tub import write_donkey_tub

    write_donkey_tub(root / "tub", records=frames, size=(120, 160))
    return root / "tub"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames of the shorter clip")
    ap.add_argument("--kinds", default="comma2k19,bag,donkey")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(f"load average {load:.1f} on {os.cpu_count()} CPUs; frames/s and peak RSS per process")
    print(f"{'kind':10} {'frames':>7} {'import/s':>9} {'floor/s':>8} {'ratio':>6} {'RSS MB':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        for kind in args.kinds.split(","):
            rss = []
            for frames in (args.frames, 2 * args.frames):
                src = make(kind, Path(tmp) / f"{kind}-{frames}", frames)
                imp = _run(_IMPORT, str(src), str(Path(tmp) / "out"))
                floor = _run(_FLOOR.format(body=_FLOORS[kind]), str(src))
                a, b = imp["frames"] / imp["seconds"], floor["frames"] / floor["seconds"]
                rss.append(imp["rss_mb"])
                print(
                    f"{kind:10} {imp['frames']:7d} {a:9.1f} {b:8.1f} {a / b:6.2f} "
                    f"{imp['rss_mb']:7.0f}  (floor RSS {floor['rss_mb']:.0f} MB)"
                )
            print(f"{kind:10} peak RSS x{rss[1] / rss[0]:.2f} for twice the clip length")


if __name__ == "__main__":
    main()
