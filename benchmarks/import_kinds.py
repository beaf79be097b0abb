"""Import speed, CPU per frame and peak memory of each source kind besides the Comma format
(comma2k19, Udacity Challenge 2 bags, DonkeyCar tubs, ROS 2 bags, LeRobot v3 episodes) and of
the LeRobot export, each against its floor, measured in the same run at a size users have.

Each floor is what any tool of that kind must do, nothing else. comma2k19: decode the HEVC
stream with PyAV, resize to 320x160, JPEG-encode. bag: read and deserialize its camera,
steering and IMU messages with rosbags. donkey: parse the catalog lines, read every image.
ros2: read and deserialize the roles' messages with rosbags, JPEG-encode the raw camera's
frames (the layout keeps JPEG). Where JPEGs pass through untouched (bag, donkey, ros2), the
floor decodes each front frame at 1/8 scale, as the import must to find corrupt ones. lerobot:
decode every camera's frames with PyAV, read the parquet, resize to 320x160, JPEG-encode.
export: read each frame's JPEG from the shards, decode it, encode every camera with PyAV at
the export's codec and settings. Imports also hash their sources for the provenance and write
MCAP; the floors do not. For the kinds whose messages pass through (bag, donkey, ros2) a peer
runs too, for comparison and not as the target: the floor plus writing every message it read,
as it read it, with the mcap library's stock Writer. For every import but the tub's (which
hashes each image as it reads it), the CPU of the provenance's hash (the format's
`source_files`) is measured too, and the import's CPU shown against the floor's plus that (not
a target either). Every run is a process of its own (its peak RSS its own); each kind runs at
half its size and at its size, to show that memory stays flat in a clip's length.

Default sizes (front frames) and the sizes real ones have: a comma2k19 segment is 1,200 (60 s
at 20 Hz); a Challenge 2 bag 4,400 (HMB_1) to 15,000 (HMB_6), 33,808 all bags together, here
6,000 (the fixture holds a bag in memory while writing it); a DonkeyCar tub thousands, here
5,000; a ROS 2 drive a few minutes at 10 Hz, here 3,000; a LeRobot episode hundreds to a few
thousand frames, here 1,500 (three cameras); an export, a curated set of thousands, here 3,000.

    .venv/bin/python benchmarks/import_kinds.py [--kinds comma2k19,bag,donkey,ros2,lerobot,export]
        [--frames N] [--sizes bag=2000,ros2=600] [--repeat 1]

The last lines say PASS or FAIL for each kind: wall frames/s at least 0.9x the floor's, CPU per
frame at most 1.3x, peak RSS at most 1.1x at twice the length. On a shared machine the ratios
move with what else runs and with the machine's own drift: `--repeat N` runs N rounds (the
import, the floor and any peer back to back, the first side turning each round) and judges
the median of the rounds' ratios; the absolute columns are each side's medians, the last two
the rounds' range of the ratios to the floor.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_WALL, TARGET_CPU = 0.9, 1.3  # wall frames/s at least, CPU per frame at most, x floor
TARGET_RSS_GROWTH = 1.1  # peak RSS at the full length against half of it, at most
SIZES = {
    "comma2k19": 1200,
    "bag": 6000,
    "donkey": 5000,
    "ros2": 3000,
    "lerobot": 1500,
    "export": 3000,
}

# The process's own peak (VmHWM: getrusage's ru_maxrss keeps the forking parent's across
# exec) and the CPU of the timed section: every thread of the process plus its reaped
# children (encode workers), with a check that none still runs.
_PRELUDE = """
import json, os, resource, sys, time
from pathlib import Path
from settle import settle
def peak_rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
def cpu_s():
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime
def children_left():
    while True:
        try:
            pid, _ = os.waitpid(-1, os.WNOHANG)
        except ChildProcessError:
            return False
        if pid == 0:
            return True
def report(n, t0, c0):
    dt, cpu, left = time.perf_counter() - t0, cpu_s() - c0, children_left()
    print(json.dumps({"frames": n, "seconds": dt, "cpu_s": cpu, "rss_mb": peak_rss_mb(),
                      "children_left": left}))
"""

_IMPORT = (
    _PRELUDE
    + """
from atn_data.importers import ImportOptions, discover, run_job
exec(sys.argv[3])  # the floor's libraries, loaded before the clock on both sides
(job,) = discover(Path(sys.argv[1]))
settle()  # the libraries' start-up threads idle first (benchmarks/settle.py)
c0 = cpu_s(); t0 = time.perf_counter()
r = run_job(job, Path(sys.argv[2]), ImportOptions(), overwrite=True)
report(r.frames, t0, c0)
"""
)

# Not a floor's work either: the provenance's digests of the source's files, made by the
# format's own `source_files` (BLAKE3, read through a buffer, as the bag and ROS 2 imports hash
# in their thread), to tell the share of the import's CPU that hashing takes. Not for the tub:
# its import hashes each image as it reads it, where `source_files` would read them again.
_HASHED = ("comma2k19", "bag", "ros2", "lerobot")
_HASH = (
    _PRELUDE
    + """
from atn_data.importers import discover, registry
exec(sys.argv[3])  # the floor's libraries, loaded before the clock on every side
(job,) = discover(Path(sys.argv[1]))
importer = registry.get(job.format)  # its module loaded by `discover`, before the clock
settle()
c0 = cpu_s(); t0 = time.perf_counter()
importer.source_files(job)
report(0, t0, c0)
"""
)

_EXPORT = (
    _PRELUDE
    + """
from atn_data.export import export
import atn_data.export.lerobot  # loaded before the clock, as `discover` loads an importer
exec(sys.argv[3])  # the floor's libraries, loaded before the clock on both sides
settle()  # the libraries' start-up threads idle first (benchmarks/settle.py)
c0 = cpu_s(); t0 = time.perf_counter()
r = export(Path(sys.argv[1]), Path(sys.argv[2]), split="all", overwrite=True)
report(r.frames, t0, c0)
"""
)

_FLOORS = {
    "comma2k19": """
c = av.open(str(src / "video.hevc"), format="hevc")
c.streams.video[0].thread_type = "AUTO"
for f in c.decode(video=0):
    small = cv2.resize(f.to_ndarray(format="bgr24"), (320, 160), interpolation=cv2.INTER_AREA)
    cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 95])
    n += 1
""",
    "bag": """
with AnyReader([src]) as r:
    roles = ("camera", "steering", "imu")  # what the import reads: gps and the rest it leaves
    conns = [c for c in r.connections if any(k in c.topic for k in roles)]
    for conn, _, raw in r.messages(connections=conns):
        msg = r.deserialize(raw, conn.msgtype)
        if conn.topic.startswith("/center_camera"):
            cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_REDUCED_GRAYSCALE_8)
            n += 1
""",
    "donkey": """
for cat in sorted(src.glob("catalog_*.catalog")):
    for line in open(cat, "rb"):
        rec = j.loads(line)
        data = (src / "images" / rec["cam/image_array"]).read_bytes()
        cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
        n += 1
""",
    "ros2": """
with AnyReader([src], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
    for conn, _, raw in r.messages(connections=r.connections):
        msg = r.deserialize(raw, conn.msgtype)
        if conn.msgtype == "sensor_msgs/msg/Image":  # raw bgr8 rows, padded past width*3
            rows = np.asarray(msg.data).reshape(msg.height, msg.step)[:, : msg.width * 3]
            bgr = np.ascontiguousarray(rows.reshape(msg.height, msg.width, 3))
            cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
        elif conn.msgtype == "sensor_msgs/msg/CompressedImage":
            cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_REDUCED_GRAYSCALE_8)
            n += 1
""",
    "lerobot": """
for f in sorted((src / "data").rglob("*.parquet")):
    pq.read_table(f)
for video in sorted((src / "videos").rglob("*.mp4")):
    with av.open(str(video)) as c:
        c.streams.video[0].thread_type = "AUTO"
        for frame in c.decode(video=0):
            bgr = frame.to_ndarray(format="bgr24")
            small = cv2.resize(bgr, (320, 160), interpolation=cv2.INTER_AREA)
            cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 95])
            n += "front" in video.parts[-3]
""",
    "export": """
shards = ShardSet(src)
m = shards.rows(None)
fps = round(frame_rate_of(m.sort("segment", "log_time_ns")))
cams = [p for p in ("frame", "left", "right")
        if p == "frame" or (f"{p}_length" in m.columns and (m[f"{p}_length"] > 0).all())]
fds = {}
with tempfile.TemporaryDirectory() as tmp:
    for cam in cams:
        out = av.open(f"{tmp}/{cam}.mp4", "w", options={"movflags": "faststart"})
        with kept_scheduling():
            stream = out.add_stream(CODEC, fps, options=dict(CODEC_OPTIONS))
        stream.pix_fmt = PIX_FMT
        stream.time_base = Fraction(1, fps)
        for k, row in enumerate(m.select("shard", f"{cam}_offset", f"{cam}_length").iter_rows()):
            shard, offset, length = row
            if shard not in fds:
                fds[shard] = os.open(shards.shard_dir / shard, os.O_RDONLY)
            buf = os.pread(fds[shard], length, offset)
            rgb = cv2.imdecode(np.frombuffer(buf, np.uint8), cv2.IMREAD_COLOR_RGB)
            if k == 0:
                stream.height, stream.width = rgb.shape[0] // 2 * 2, rgb.shape[1] // 2 * 2
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24")
            frame.pts = k
            with kept_scheduling():
                packets = stream.encode(frame)
            for p in packets:
                out.mux(p)
            n += cam == "frame"
        with kept_scheduling():
            for p in stream.encode():
                out.mux(p)
            out.close()
""",
}
# Peers, for comparison (not the target): the floor's work plus writing every message it read,
# as it read it, with the mcap library's stock Writer (4 MB chunks, uncompressed, as the
# import writes): the least any converter of that kind to MCAP does.
_PEERS = {
    "bag": """
with AnyReader([src]) as r, open(out, "wb") as f:
    w = Writer(f, chunk_size=4 * 1024 * 1024, compression=CompressionType.NONE)
    w.start()
    roles = ("camera", "steering", "imu")
    conns = [c for c in r.connections if any(k in c.topic for k in roles)]
    ids = {c.topic: w.register_channel(c.topic, "ros1", 0) for c in conns}
    for conn, t, raw in r.messages(connections=conns):
        msg = r.deserialize(raw, conn.msgtype)
        if conn.topic.startswith("/center_camera"):
            cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_REDUCED_GRAYSCALE_8)
            n += 1
        w.add_message(ids[conn.topic], t, raw, t)
    w.finish()
    os.fsync(f.fileno())
""",
    "donkey": """
with open(out, "wb") as f:
    w = Writer(f, chunk_size=4 * 1024 * 1024, compression=CompressionType.NONE)
    w.start()
    cam, rec_ch = w.register_channel("camera", "jpeg", 0), w.register_channel("record", "json", 0)
    for cat in sorted(src.glob("catalog_*.catalog")):
        for line in open(cat, "rb"):
            rec = j.loads(line)
            data = (src / "images" / rec["cam/image_array"]).read_bytes()
            cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8)
            t = int(rec["_timestamp_ms"]) * 1_000_000
            w.add_message(cam, t, data, t)
            w.add_message(rec_ch, t, line, t)
            n += 1
    w.finish()
    os.fsync(f.fileno())
""",
    "ros2": """
with AnyReader([src], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
  with open(out, "wb") as f:
    w = Writer(f, chunk_size=4 * 1024 * 1024, compression=CompressionType.NONE)
    w.start()
    ids = {c.topic: w.register_channel(c.topic, "cdr", 0) for c in r.connections}
    for conn, t, raw in r.messages(connections=r.connections):
        msg = r.deserialize(raw, conn.msgtype)
        if conn.msgtype == "sensor_msgs/msg/Image":
            rows = np.asarray(msg.data).reshape(msg.height, msg.step)[:, : msg.width * 3]
            bgr = np.ascontiguousarray(rows.reshape(msg.height, msg.width, 3))
            raw = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])[1].tobytes()
        elif conn.msgtype == "sensor_msgs/msg/CompressedImage":
            cv2.imdecode(np.asarray(msg.data), cv2.IMREAD_REDUCED_GRAYSCALE_8)
            n += 1
        w.add_message(ids[conn.topic], t, bytes(raw), t)
    w.finish()
    os.fsync(f.fileno())
""",
}
_PEER_IMPORTS = "import os\nfrom mcap.writer import CompressionType, Writer"
# What each floor imports, before its clock starts (the import's modules load in `discover`).
_FLOOR_IMPORTS = {
    "comma2k19": "import av, cv2",
    "bag": "import cv2, numpy as np\nfrom rosbags.highlevel import AnyReader",
    "donkey": "import json as j\nimport cv2, numpy as np",
    "ros2": "import cv2, numpy as np\nfrom rosbags.highlevel import AnyReader\n"
    "from rosbags.typesys import Stores, get_typestore",
    "lerobot": "import av, cv2, pyarrow.parquet as pq",
    "export": "import av, cv2, numpy as np\nfrom fractions import Fraction\n"
    "from atn_data.export.lerobot_video import CODEC, CODEC_OPTIONS, PIX_FMT, kept_scheduling\n"
    "from atn_data.shard_set import ShardSet, frame_rate_of",
}
_FLOOR = (
    _PRELUDE.replace("{", "{{").replace("}", "}}")
    + """
import tempfile
{imports}
src = Path(sys.argv[1]); out = sys.argv[2] if len(sys.argv) > 2 else None; n = 0
settle()  # the libraries' start-up threads idle first (benchmarks/settle.py)
c0 = cpu_s(); t0 = time.perf_counter()
{body}
report(n, t0, c0)
"""
)


def _run(code: str, *args: str) -> dict:
    path = os.pathsep.join((str(ROOT), str(ROOT / "benchmarks")))  # `settle` too
    env = {**os.environ, "PYTHONPATH": path, "SVT_LOG": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env
    )
    if proc.returncode:
        raise SystemExit(f"a benchmark child failed:\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if out["children_left"]:
        raise SystemExit("a child process still ran after the timed section: CPU uncounted")
    return out


def make(kind: str, root: Path, frames: int) -> Path:
    """A source of `kind` holding `frames` front-camera frames, written as the real tool does
    (the tests' fixtures); for `export`, curated shards of a recording of that many frames."""
    sys.path.insert(0, str(ROOT))
    root.mkdir(parents=True, exist_ok=True)
    if kind == "comma2k19":
        from tests.fixtures.comma2k19 import write_segment

        return write_segment(root, frames=frames)
    if kind == "bag":
        from tests.fixtures.ros_bags import CAMERA_HZ, write_udacity_bag

        write_udacity_bag(root / "HMB_1.bag", seconds=frames / CAMERA_HZ)
        return root / "HMB_1.bag"
    if kind == "donkey":
        from tests.fixtures.donkey_tub import write_donkey_tub

        write_donkey_tub(root / "tub", records=frames, size=(120, 160))
        return root / "tub"
    if kind == "ros2":
        from tests.fixtures.ros2_bags import CAMERA_HZ, write_ros2_bag

        write_ros2_bag(root / "drive", profile="autoware", seconds=frames / CAMERA_HZ)
        return root / "drive"
    if kind == "lerobot":
        from tests.fixtures.lerobot_v3 import write_lerobot_v3

        write_lerobot_v3(root / "dataset", lengths=(frames,), style="atn")
        return root / "dataset"
    from atn_data.curate import CurateConfig, curate
    from tests.fixtures.training import write_udacity_like

    rec = write_udacity_like(root / "drive.mcap", "drive-1", frames / 15.0, 1, sides=True)
    curate([rec], root / "shards", CurateConfig(min_segment_s=1.0, balance="none"))
    return root / "shards"


def _measure(kind: str, src: Path, out: Path, repeat: int) -> tuple[dict, dict, list, list, list]:
    """The import's and the floor's runs (and the peer's, where the kind has one; the sources'
    hash, for an import), `repeat` rounds, the order of the sides turning each round: the
    median time and CPU of each side, its highest peak RSS, each round's (wall, CPU) ratios of
    the import to the floor and to the peer, and each round's CPU ratio of the import to the
    floor plus the hash. A round's runs are seconds apart, so the machine's drift from one
    minute to the next (half the speed on a shared VM) moves them alike; the ratios are judged
    round by round."""
    code = _EXPORT if kind == "export" else _IMPORT
    target = out / "ds" if kind == "export" else out
    floor = _FLOOR.format(imports=_FLOOR_IMPORTS[kind], body=_FLOORS[kind])
    sides = [
        lambda: _run(code, str(src), str(target), _FLOOR_IMPORTS[kind]),
        lambda: _run(floor, str(src)),
    ]
    if kind in _PEERS:
        imports = _FLOOR_IMPORTS[kind] + "\n" + _PEER_IMPORTS
        peer = _FLOOR.format(imports=imports, body=_PEERS[kind])
        out.mkdir(parents=True, exist_ok=True)
        sides.append(lambda: _run(peer, str(src), str(out / "peer.mcap")))
    if kind in _HASHED:
        sides.append(lambda: _run(_HASH, str(src), "", _FLOOR_IMPORTS[kind]))
    runs: list[list[dict]] = [[] for _ in sides]
    for k in range(repeat):
        order = list(range(len(sides)))
        for i in order[k % len(order) :] + order[: k % len(order)]:
            runs[i].append(sides[i]())
    floors = [_ratios(a, b) for a, b in zip(runs[0], runs[1], strict=True)]
    peers = [_ratios(a, b) for a, b in zip(runs[0], runs[2], strict=True)] if kind in _PEERS else []
    hashed = []
    if kind in _HASHED:  # CPU per frame: the import's over the floor's plus the hash's
        for imp, floor, digest in zip(runs[0], runs[1], runs[-1], strict=True):
            floor_cpu = floor["cpu_s"] / floor["frames"] + digest["cpu_s"] / imp["frames"]
            hashed.append(imp["cpu_s"] / imp["frames"] / floor_cpu)
    return _median(runs[0]), _median(runs[1]), floors, peers, hashed


def _ratios(imp: dict, floor: dict) -> tuple[float, float]:
    """The import's wall frames/s and CPU per frame, each over the floor's."""
    wall = (imp["frames"] / imp["seconds"]) / (floor["frames"] / floor["seconds"])
    return wall, (imp["cpu_s"] / imp["frames"]) / (floor["cpu_s"] / floor["frames"])


def _median(runs: list[dict]) -> dict:
    out = {k: statistics.median(r[k] for r in runs) for k in ("seconds", "cpu_s")}
    return {**out, "frames": runs[0]["frames"], "rss_mb": max(r["rss_mb"] for r in runs)}


def _sizes(args: argparse.Namespace) -> dict[str, int]:
    sizes = dict(SIZES)
    if args.frames:
        sizes = dict.fromkeys(sizes, args.frames)
    for item in filter(None, args.sizes.split(",")):
        name, _, value = item.partition("=")
        if name not in sizes:
            raise SystemExit(f"--sizes: no kind {name!r} ({', '.join(SIZES)})")
        sizes[name] = int(value)
    return sizes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default=",".join(SIZES), help="kinds to run, comma-separated")
    ap.add_argument("--frames", type=int, default=0, help="one size for every kind")
    ap.add_argument("--sizes", default="", help="per-kind sizes, as bag=2000,ros2=600")
    ap.add_argument("--repeat", type=int, default=1, help="alternating runs of each side")
    args = ap.parse_args()
    kinds = args.kinds.split(",")
    if unknown := [k for k in kinds if k not in SIZES]:
        raise SystemExit(f"--kinds: no kind {unknown[0]!r} ({', '.join(SIZES)})")
    sizes = _sizes(args)
    load = os.getloadavg()[0]
    print(f"load average {load:.1f} on {os.cpu_count()} CPUs; each side a process of its own")
    print(
        f"{'kind':10} {'frames':>7} {'import/s':>9} {'floor/s':>8} {'wall':>6} "
        f"{'CPU us/f':>9} {'floor us':>9} {'CPU':>6} {'RSS MB':>7} {'floor MB':>8}"
        "   rounds: wall, CPU"
    )
    verdicts = []
    with tempfile.TemporaryDirectory() as tmp:
        for kind in kinds:
            rss = []
            for frames in (sizes[kind] // 2, sizes[kind]):
                base = Path(tmp) / f"{kind}-{frames}"
                src = make(kind, base / "src", frames)
                imp, floor, rounds, peers, hashed = _measure(kind, src, base / "out", args.repeat)
                if imp["frames"] != floor["frames"]:
                    print(
                        f"{kind}: the import kept {imp['frames']} frames, the floor read "
                        f"{floor['frames']}"
                    )
                a, b = imp["frames"] / imp["seconds"], floor["frames"] / floor["seconds"]
                ca, cb = (r["cpu_s"] / r["frames"] * 1e6 for r in (imp, floor))
                walls, cpus = ([r[i] for r in rounds] for i in (0, 1))
                wall, cpu = statistics.median(walls), statistics.median(cpus)
                rss.append(imp["rss_mb"])
                print(
                    f"{kind:10} {imp['frames']:7d} {a:9.1f} {b:8.1f} {wall:5.2f}x "
                    f"{ca:9.0f} {cb:9.0f} {cpu:5.2f}x {imp['rss_mb']:7.0f} {floor['rss_mb']:8.0f}"
                    f"   {min(walls):.2f}-{max(walls):.2f}x {min(cpus):.2f}-{max(cpus):.2f}x",
                    flush=True,
                )
                if peers:
                    peer_wall = statistics.median(p[0] for p in peers)
                    peer_cpu = statistics.median(p[1] for p in peers)
                hash_cpu = statistics.median(hashed) if hashed else None
            growth = rss[1] / rss[0]
            ok = wall >= TARGET_WALL and cpu <= TARGET_CPU and growth <= TARGET_RSS_GROWTH
            verdicts.append(
                f"{kind:10} {'PASS' if ok else 'FAIL'}: wall {wall:.2f}x (>= {TARGET_WALL}x), "
                f"CPU per frame {cpu:.2f}x (<= {TARGET_CPU}x) at {sizes[kind]} frames; "
                f"peak RSS x{growth:.2f} for twice the length (<= {TARGET_RSS_GROWTH})"
            )
            if peers:
                verdicts.append(
                    f"{'':10}       against the floor + the stock mcap Writer (not a target): "
                    f"wall {peer_wall:.2f}x, CPU per frame {peer_cpu:.2f}x"
                )
            if hash_cpu is not None:
                verdicts.append(
                    f"{'':10}       against the floor + BLAKE3 of its sources (not a target): "
                    f"CPU per frame {hash_cpu:.2f}x"
                )
            shutil.rmtree(Path(tmp) / f"{kind}-{sizes[kind] // 2}", ignore_errors=True)
            shutil.rmtree(Path(tmp) / f"{kind}-{sizes[kind]}", ignore_errors=True)
    print("\n".join(verdicts))


if __name__ == "__main__":
    main()
