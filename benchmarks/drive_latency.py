"""Telemetry-to-steer round trip of the drive server over loopback, against the 50 ms budget
of a 20 Hz control loop.

A client speaking as the Udacity simulator does sends one telemetry event (a 320x160 JPEG the
built-in simulator rendered) and waits for the `steer` answer, lock-step; p50 and p99 of the
wall time between the two, per policy:
- floor: a policy that returns 0 without looking: the protocol, base64 and JPEG decode alone;
- nvidia and atn: `atn_model.policy.Policy` on the CPU as `atn-data drive` serves it (cached
  steps, batch norms fused, `--threads` torch threads), from the run folders given, or, when
  none is given, from freshly initialised default configs (the cost of the network does not
  depend on its weights; the output says which);
- atn-window: the same ATN as closed-loop evaluation runs it: each whole window decoded
  again, batch norms as trained.

The policies are measured interleaved, each on its own server and connection, in turn a block
of `--block` frames at a time, so a spell of the machine (its speed moves within seconds, and
other work comes and goes) falls on all of them alike, while each keeps its weights in cache
for a block as a served model would.

The ATN's targets: near idle (no `--busy`, load average under 2), policy p99 <= 10 ms and
round trip p99 <= 12 ms; under load, its policy p99 within 3x PilotNet's of the same run, as
no absolute time holds on a machine whose share of the CPU is someone else's to set. `--busy
4` makes that load itself: four processes spinning on the CPU beside the benchmark while it
measures; without it a load average of 2 or more (others' work) is judged by the ratio too.

    .venv/bin/python benchmarks/drive_latency.py [--frames 300] [--threads 1] [--busy 4]
        [--block 10] [--nvidia-run R] [--atn-run R]
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import websocket

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine_speed import python_loop_ms  # noqa: E402

from atn_sim.simulation import Simulation
from atn_sim.udacity.client import SimCar, telemetry_frame
from atn_sim.udacity.protocol import ENGINE_PING, ENGINE_PONG, URL_PATH, decode_packet
from atn_sim.udacity.server import DriveConfig, DriveServer, Pilot

BUDGET_MS = 50.0
ATN_POLICY_P99_MS = 10.0  # near idle
ATN_ROUND_TRIP_P99_MS = 12.0
ATN_TO_PILOTNET_P99 = 3.0  # under load: policy p99s of the same run
PING_EVERY_S = 10.0  # between a client's engine pings (the server waits 30 s for one)
IDLE_LOAD = 2.0  # a load average (one minute) below this, without --busy, counts as idle


def rendered_frames(n: int, seed: int = 0) -> list[str]:
    """Telemetry frames of the suburb track, driven straight at cruise for n steps."""
    sim = Simulation(track="suburb", seed=seed, traffic=True)
    car = SimCar(sim, dt_s=1 / 15)
    out = []
    for _ in range(n):
        rgb, steer, throttle, speed = car.observe()
        out.append(telemetry_frame(rgb, steer, throttle, speed))
        curb = sim.state.curb_distance_m
        car.command(float(np.clip(-0.3 * curb, -1, 1)), sim.cruise_throttle())
        car.advance()
    return out


class Timed:
    """A policy wrapped to record its own compute time per frame."""

    def __init__(self, policy) -> None:
        self.policy = policy
        self.ms: list[float] = []

    def reset(self) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset()

    def __call__(self, rgb, kinematics):
        t = time.perf_counter()
        out = self.policy(rgb, kinematics)
        self.ms.append((time.perf_counter() - t) * 1e3)
        return out


def floor_policy(rgb: np.ndarray, kinematics: dict) -> float:
    return 0.0


def model_policy(kind: str, run: Path | None, served: bool = True):
    """The policy as `drive` serves it (cached, fused), or as evaluation runs it."""
    from atn_model.policy import Policy

    if run is not None:
        policy = Policy.load(run, device="cpu", cached=served, fused=served)
        return policy, f"trained run {run}"
    from atn_model.config import ModelConfig
    from atn_model.models import build_model

    cfg = ModelConfig(model=kind)
    torch.manual_seed(0)
    note = f"fresh init of default {cfg.describe()} (no run given)"
    return Policy(build_model(cfg).eval(), cfg, cached=served, fused=served), note


def load_average() -> str:
    return ", ".join(f"{x:.1f}" for x in os.getloadavg())


@contextlib.contextmanager
def busy_processes(n: int):
    """n processes spinning in Python beside the benchmark (`--busy`), stopped on the way out."""
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        time.sleep(1.0 if n else 0.0)  # running, not still starting
        yield
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def atn_verdict(
    policy_p99: float, round_trip_p99: float, nvidia_policy_p99: float, busy: int, load: float
) -> str:
    """The ATN's target: absolute near idle; under load (`--busy`, or others' work showing in
    the load average, which lags by a minute) its policy p99 against PilotNet's of this run."""
    if not busy and load < IDLE_LOAD:
        ok = policy_p99 <= ATN_POLICY_P99_MS and round_trip_p99 <= ATN_ROUND_TRIP_P99_MS
        return (
            f"near idle (load average {load:.1f}): ATN policy p99 {policy_p99:.2f} ms "
            f"(target <= {ATN_POLICY_P99_MS:.0f} ms), round trip p99 {round_trip_p99:.2f} ms "
            f"(target <= {ATN_ROUND_TRIP_P99_MS:.0f} ms): " + ("met" if ok else "MISSED")
        )
    ratio = policy_p99 / nvidia_policy_p99
    why = f"{busy} busy processes" if busy else "no --busy"
    return (
        f"under load ({why}, load average {load:.1f}): ATN policy p99 {policy_p99:.2f} ms / "
        f"PilotNet policy p99 {nvidia_policy_p99:.2f} ms = {ratio:.2f}x "
        f"(target <= {ATN_TO_PILOTNET_P99:.0f}x): "
        + ("met" if ratio <= ATN_TO_PILOTNET_P99 else "MISSED")
    )


class Served:
    """One policy behind its own drive server, a client connected to it lock-step."""

    def __init__(self, policy) -> None:
        self.timed = Timed(policy)
        self.ms: list[float] = []
        self._srv = DriveServer(lambda: Pilot(self.timed, DriveConfig(9.0)), port=0)
        ready, self._stop = threading.Event(), threading.Event()
        self._thread = threading.Thread(target=self._srv.serve, args=(ready, self._stop))
        self._thread.daemon = True
        self._thread.start()
        if not ready.wait(10):
            raise RuntimeError("server did not start")
        self._ws = websocket.create_connection(
            f"ws://127.0.0.1:{self._srv.port}{URL_PATH}", suppress_origin=True, timeout=30
        )
        self._ws.recv(), self._ws.recv()  # OPEN, CONNECT
        self._pinged = time.monotonic()

    def exchange(self, frame: str) -> None:
        """One telemetry event and its answer; the wall time between the two kept."""
        t = time.perf_counter()
        self._ws.send(frame)
        answer = self._ws.recv()
        dt = (time.perf_counter() - t) * 1e3
        if decode_packet(answer).event != "steer":
            raise RuntimeError(f"unexpected answer {answer[:60]}")
        self.ms.append(dt)

    def keep_alive(self) -> None:
        """An engine PING and its PONG when one is due, untimed, as the simulator sends them:
        the server drops a client that has not pinged for 30 s, and an interleaved run (its
        warm-up too, under load) takes longer than that."""
        if time.monotonic() - self._pinged < PING_EVERY_S:
            return
        self._ws.send(ENGINE_PING)
        answer = self._ws.recv()
        if answer != ENGINE_PONG:
            raise RuntimeError(f"unexpected answer to a ping {answer[:60]}")
        self._pinged = time.monotonic()

    def forget(self) -> None:
        """Drop what was measured so far (the warm-up)."""
        self.ms.clear()
        self.timed.ms.clear()

    def close(self) -> None:
        try:
            self._ws.close()
        finally:
            self._stop.set()
            self._thread.join(10)


def interleaved(policies: list, frames: list[str], n: int, block: int, warmup: int = 10):
    """Each policy's n round trips, the policies taking turns a block of frames at a time;
    every one sees the same frames in the same order."""
    served: list[Served] = []
    try:
        for policy in policies:
            served.append(Served(policy))
        for s in served:
            for i in range(warmup):
                s.exchange(frames[i % len(frames)])
                for other in served:
                    other.keep_alive()
            s.forget()
        for start in range(0, n, block):
            for s in served:
                for i in range(start, min(start + block, n)):
                    s.exchange(frames[(warmup + i) % len(frames)])
                    for other in served:
                        other.keep_alive()
    finally:
        for s in served:
            s.close()
    return [(s.ms, s.timed) for s in served]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--nvidia-run", type=Path)
    ap.add_argument("--atn-run", type=Path)
    ap.add_argument("--threads", type=int, default=1, help="torch threads (drive's default: 1)")
    ap.add_argument(
        "--busy", type=int, default=0, help="processes spinning beside it (judged by the ratio)"
    )
    ap.add_argument("--block", type=int, default=10, help="frames per policy per turn")
    args = ap.parse_args()
    if args.busy < 0:
        ap.error("--busy must be >= 0")
    if args.block < 1 or args.frames < 1:
        ap.error("--block and --frames must be >= 1")
    from atn_model.policy import set_threads

    set_threads(args.threads)

    frames = rendered_frames(60)
    jpeg_kb = np.mean([len(base64.b64decode(f.split('"image":"')[1][:-3])) for f in frames]) / 1e3
    print(
        f"drive round trip over loopback: {args.frames} lock-step frames per policy, "
        f"interleaved in blocks of {args.block}, "
        f"320x160 JPEG ~{jpeg_kb:.1f} KB, torch {torch.__version__} on CPU, "
        f"{torch.get_num_threads()} threads, OpenCV {cv2.__version__}"
    )
    print(
        f"machine: {os.cpu_count()} cpus, load average before {load_average()}; speed probe "
        f"(machine_speed.py) {python_loop_ms():.0f} ms"
    )
    with busy_processes(args.busy):
        if args.busy:
            print(f"{args.busy} busy processes (while True: pass) beside it while it measures")
        measure(args, frames)
    print(f"load average after {load_average()}; speed probe {python_loop_ms():.0f} ms")


def measure(args: argparse.Namespace, frames: list[str]) -> None:
    """The table: each policy's round trips and own compute times, measured interleaved."""
    rows = [("floor", floor_policy, "constant 0, never looks at the frame")]
    for kind, run in (("nvidia", args.nvidia_run), ("atn", args.atn_run)):
        policy, note = model_policy(kind, run)
        rows.append((kind, policy, note))
    policy, note = model_policy("atn", args.atn_run, served=False)
    rows.append(("atn-window", policy, note + ", as evaluation runs it (whole window, not fused)"))
    cols = ("p50 ms", "p99 ms", "policy p50", "policy p99", "p99/50ms")
    header = f"{'policy':<10} " + " ".join(f"{c:>10}" for c in cols)[2:] + "  weights"
    measured = interleaved([policy for _, policy, _ in rows], frames, args.frames, args.block)
    print(header)
    print("-" * len(header))
    p99s = {}
    for (name, _, note), (ms, timed) in zip(rows, measured, strict=True):
        p50, p99 = np.percentile(ms, 50), np.percentile(ms, 99)
        pol50, pol99 = np.percentile(timed.ms, [50, 99])
        p99s[name] = (pol99, p99)
        ratio = p99 / BUDGET_MS
        verdict = "within budget" if ratio <= 1 else "OVER budget"
        print(
            f"{name:<10} {p50:8.2f} {p99:10.2f} {pol50:10.2f} {pol99:10.2f} {ratio:10.3f}  "
            f"{note}; {verdict}"
        )
    print(f"budget: {BUDGET_MS:.0f} ms per exchange (20 Hz); ratio = p99 / budget, <= 1 passes")
    load = os.getloadavg()[0]
    print("ATN target, " + atn_verdict(*p99s["atn"], p99s["nvidia"][0], args.busy, load))


if __name__ == "__main__":
    main()
