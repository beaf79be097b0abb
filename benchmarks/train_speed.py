"""Training throughput and single-frame inference latency of NVIDIA's PilotNet and the full ATN,
side by side, on the CPU, with the ratio of each model's p99 latency to the 50 ms period of
20 Hz control (below 1 leaves room for control) and peak RSS.

  train    windows per second through what `atn-data train` does per batch: the trainer's own
           epoch layout and loader (`atn_model.train.epoch_loader`: for the ATN, runs of
           `run_length` consecutive windows whose shared frames are read once; JPEG decode,
           DIS flow, labels, flip and brightness) and its step (`train_step`: kinematics
           dropout, forward with the model's own previous steering, losses, backward, Adam),
           on shards curated from a built-in simulator drive; `load ms` and `step ms` are the
           medians of the two parts (with --workers, `load ms` is the wait for a batch the
           workers made meanwhile), `frames` how many frames a batch sends through the CNN;
  infer    the policy path a car runs per frame, batch 1: preprocessing, DIS flow against the
           previous frame (ATN), SegNet, backbone, LSTM window, head; frames rendered by the
           built-in simulator so DIS sees road-like motion.

The two models take turns batch by batch in one process, so load from other processes on a
shared machine falls on both alike (the load average is printed beside the figures). Each
model's peak RSS is measured in a process of its own.

    .venv/bin/python benchmarks/train_speed.py [--steps 8] [--frames 200] [--threads N]
        [--workers N] [--run-length L]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from atn_model import cpu_memory
from atn_model.backbones import count_params
from atn_model.config import ModelConfig, TrainConfig
from atn_model.models import build_model
from atn_model.policy import Policy
from atn_model.train import Dist, epoch_loader, open_split, train_step

sys.path.insert(0, str(Path(__file__).resolve().parent))
from memory import peak_rss_mb  # noqa: E402, F401 - also called as b.peak_rss_mb() by the child

BUDGET_MS = 50.0  # one period of 20 Hz control
MODELS = {
    "nvidia": ModelConfig(model="nvidia"),
    "atn": ModelConfig(),
}
T0_NS = 1_700_000_000_000_000_000
RATE_HZ = 10.0


def sim_drive(n: int) -> list[tuple[np.ndarray, np.ndarray, float, dict[str, float]]]:
    """Consecutive camera frames (10 Hz) of the built-in simulator's demonstrator on the
    suburb track, with their labels, steering and kinematics: road, traffic and scenery moving
    as a policy would see them."""
    import atn_sim

    sim = atn_sim.Simulation("suburb", 0, length_m=max(1500.0, n * 2.0))
    driver = atn_sim.Demonstrator("smooth", seed=0)
    out = []
    for _ in range(n):
        frame, labels, kin = sim.render(), sim.render_labels(), sim.kinematics()
        steer, pedal = driver.act(sim, 1.0 / RATE_HZ)
        out.append((frame, labels, float(steer), kin))
        sim.step(steer, pedal, 1.0 / RATE_HZ)
    return out


def sim_frames(n: int) -> list[np.ndarray]:
    return [f for f, _, _, _ in sim_drive(n)]


def make_shards(root: Path, drive: list) -> Path:
    """The drive as a recording of the standard layout (JPEG camera, PNG labels, road-wheel
    steering, kinematics), curated into training shards as `atn-data curate` makes them."""
    from atn_data.curate import CurateConfig, curate
    from atn_data.layout import CAMERA_FRONT, LABELS, Provenance, RecordingWriter

    rec = root / "bench.mcap"
    prov = Provenance(source_format="udacity", clip_id="desert-bench-1")
    with RecordingWriter(rec, prov) as w:
        for k, (frame, labels, steer, kin) in enumerate(drive):
            t = T0_NS + round(k * 1e9 / RATE_HZ)
            bgr = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
            w.image(CAMERA_FRONT, t, cv2.imencode(".jpg", bgr)[1].tobytes(), "jpeg")
            w.image(LABELS, t, cv2.imencode(".png", labels)[1].tobytes(), "png")
            w.steering(t, steer, "road_wheel")
            w.kinematics(t, **kin)
            w.controls(t, throttle=0.3, brake=0.0)
    out = root / "shards"
    curate([rec], out, CurateConfig(test_fraction=0.0, min_speed_mph=0.0, min_segment_s=1.0))
    return out


class Trainer:
    """One model trained as `atn-data train` trains it: its epochs' batches from the trainer's
    loader, one `train_step` per batch."""

    def __init__(self, cfg: ModelConfig, shards: Path, tcfg: TrainConfig) -> None:
        self.cfg, self.tcfg = cfg, tcfg
        self.ds = open_split(shards, "train", cfg, tcfg, augment=tcfg.augment)
        self.model = build_model(cfg).train()
        self.opt = torch.optim.Adam(self.model.parameters(), lr=tcfg.lr, betas=tcfg.betas)
        self.gen = torch.Generator().manual_seed(tcfg.seed)
        self._batches = self._epochs()

    def _epochs(self):
        every = np.arange(len(self.ds))
        for epoch in itertools.count():
            self.ds.set_epoch(epoch)
            loader, _ = epoch_loader(self.ds, every, epoch, self.cfg, self.tcfg, Dist())
            yield from loader

    def step(self) -> tuple[float, float, int]:
        """(load s, step s, frames through the CNN) of the next batch."""
        t0 = time.perf_counter()
        batch = next(self._batches)
        t1 = time.perf_counter()
        train_step(self.model, self.opt, batch, self.cfg, self.tcfg, self.gen, torch.device("cpu"))
        frames = batch["frames"]
        n = frames.shape[0] if "window_frames" in batch else frames.shape[0] * frames.shape[1]
        return t1 - t0, time.perf_counter() - t1, int(n)


def _rss_child(name: str, shards: Path, frames: int) -> float:
    """Peak RSS (MiB) of one model's train steps and inference, in a fresh process."""
    code = (
        "import sys; sys.argv=['x']; import benchmarks.train_speed as b;"
        f"b.run_one({name!r}, {str(shards)!r}, {frames});"
        "print(b.peak_rss_mb())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd="."
    )
    return float(out.stdout.strip().splitlines()[-1])


def run_one(name: str, shards: str, n_frames: int) -> None:
    """What the RSS child does: two train steps and the inference loop of one model."""
    cpu_memory.keep_freed_memory()
    tr = Trainer(MODELS[name], Path(shards), TrainConfig(device="cpu"))
    for _ in range(2):
        tr.step()
    pol = Policy(build_model(MODELS[name]).eval(), MODELS[name])
    for f in sim_frames(n_frames):
        pol(f, {"speed_mps": 12.0})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=8, help="timed training batches per model")
    ap.add_argument("--frames", type=int, default=200, help="frames of the drive; inference")
    ap.add_argument("--batch", type=int, default=TrainConfig().batch_size, help="windows")
    ap.add_argument(
        "--run-length", type=int, default=TrainConfig().run_length, help="TrainConfig's"
    )
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default torch's)")
    ap.add_argument("--workers", type=int, default=0, help="DataLoader workers (train's default)")
    ap.add_argument("--no-rss", action="store_true", help="skip the per-model RSS processes")
    ap.add_argument("--json", action="store_true", help="print one JSON document")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cpu_memory.keep_freed_memory()  # as `atn-data train` does
    load_before = os.getloadavg()[0]
    drive = sim_drive(max(args.frames, 64))
    tcfg = TrainConfig(
        device="cpu", batch_size=args.batch, run_length=args.run_length, workers=args.workers
    )
    with tempfile.TemporaryDirectory(prefix="train-speed-") as tmp:
        shards = make_shards(Path(tmp), drive)
        trainers = {n: Trainer(c, shards, tcfg) for n, c in MODELS.items()}
        times: dict[str, list[tuple[float, float, int]]] = {n: [] for n in MODELS}
        for s in range(args.steps + 1):  # the first batch of each warms up and is dropped
            for n, tr in trainers.items():
                got = tr.step()
                if s:
                    times[n].append(got)
        rss = {n: None if args.no_rss else _rss_child(n, shards, 64) for n in MODELS}

    frames = [f for f, _, _, _ in drive]
    policies = {n: Policy(build_model(c).eval(), c) for n, c in MODELS.items()}
    lat: dict[str, list[float]] = {n: [] for n in MODELS}
    for i, f in enumerate(frames[: args.frames]):
        for n, pol in policies.items():
            t0 = time.perf_counter()
            pol(f, {"speed_mps": 12.0, "accel_mps2": 0.0, "heading_deg": 0.0})
            if i >= 5:
                lat[n].append(time.perf_counter() - t0)

    rows = {}
    for n, cfg in MODELS.items():
        ms = np.asarray(lat[n]) * 1000
        t = np.asarray(times[n])
        rows[n] = {
            "config": cfg.describe(),
            "params": count_params(trainers[n].model).total,
            "train_samples_per_s": args.batch * len(t) / float(t[:, :2].sum()),
            "load_ms": float(np.median(t[:, 0]) * 1000),
            "step_ms": float(np.median(t[:, 1]) * 1000),
            "frames_per_batch": float(t[:, 2].mean()),
            "infer_p50_ms": float(np.percentile(ms, 50)),
            "infer_p99_ms": float(np.percentile(ms, 99)),
            "p99_over_50ms_budget": float(np.percentile(ms, 99)) / BUDGET_MS,
            "peak_rss_mib": rss[n],
        }
    ratio = rows["nvidia"]["train_samples_per_s"] / rows["atn"]["train_samples_per_s"]
    load = (load_before, os.getloadavg()[0])
    result = {
        "threads": torch.get_num_threads(),
        "batch": args.batch,
        "run_length": args.run_length,
        "workers": args.workers,
        "load_average_1min": list(load),
        "models": rows,
        "nvidia_over_atn_train_speed": ratio,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(
        f"CPU, {torch.get_num_threads()} threads, {args.workers} loader workers; train batch "
        f"{args.batch} windows, run length {args.run_length}; load average {load[0]:.1f} "
        f"before, {load[1]:.1f} after"
    )
    head = f"{'model':7s} {'config':9s} {'params':>8s} {'train win/s':>11s} {'frames':>6s} "
    head += f"{'load ms':>7s} {'step ms':>7s} {'p50 ms':>7s} {'p99 ms':>7s} {'RSS MiB':>7s}"
    print(head)
    for n, r in rows.items():
        rss_txt = "-" if r["peak_rss_mib"] is None else f"{r['peak_rss_mib']:.0f}"
        print(
            f"{n:7s} {r['config']:9s} {r['params']:8,d} {r['train_samples_per_s']:11.1f} "
            f"{r['frames_per_batch']:6.1f} {r['load_ms']:7.1f} {r['step_ms']:7.1f} "
            f"{r['infer_p50_ms']:7.2f} {r['infer_p99_ms']:7.2f} {rss_txt:>7s}"
        )
    print(f"nvidia trains {ratio:.1f}x as many windows/s as the full ATN (window w=3)")
    worst = max(r["p99_over_50ms_budget"] for r in rows.values())
    ok = worst < 1.0
    print(
        f"20 Hz control: p99 {worst:.2f} of the 50 ms period at worst"
        + ("" if ok else " (OVER BUDGET)")
    )


if __name__ == "__main__":
    main()
