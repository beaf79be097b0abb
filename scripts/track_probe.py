"""Why a policy trained on the desert fails on the test kinds: closed-loop runs on validation
roads (seeds never used by a test drive or the benchmark's loop), each with one element of
the scenery taken away, and where along the road the failures fall (curvature, grade).

Usage: .venv/bin/python scripts/track_probe.py RUN --kind suburb --seeds 500 501 --km 1
           [--ablate none no_traffic no_parked ...] [--policy model|lane|human] [--frames DIR]

Validation roads only: the test drives and the benchmark drive seeds 0-4, the pretraining
set seeds from 10^6; judge a change of the tracks here, never on those.
"""

from __future__ import annotations

import argparse
import math
from collections import deque
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

import atn_sim.simulation as simulation
import atn_sim.track as track_mod
from atn_sim import palette as pal
from atn_sim import scenery as scn
from atn_sim.closed_loop import run_closed_loop
from atn_sim.driver import Demonstrator
from atn_sim.simulation import Simulation
from atn_sim.track import SPECS, Track, make_track
from atn_sim.traffic import Traffic, Vehicles

# One element of what sets a test kind apart from the desert, taken away at a time.
ABLATIONS = (
    "none",
    "no_traffic",
    "no_parked",
    "no_buildings",
    "no_objects",
    "no_shadows",
    "desert_light",
    "flat",
    "desert_curves",
    "no_parking_strip",
    "desert_lines",
    "asphalt_parking",
    "orange_evening",
    "mid_evening",
    "dark_paving",
)
# The mountain's evening light as it was: a low orange sun (white lines turn yellow).
ORANGE_EVENING = pal.Lighting(
    "orange_evening", (0.95, 0.72, 0.55), (250, 190, 130), (60, 80, 140), (170, 150, 150), 420, 0.8
)
# Halfway between that and the mountain's light now.
MID_EVENING = pal.Lighting(
    "mid_evening", (0.975, 0.79, 0.645), (248, 195, 140), (65, 90, 150), (178, 162, 160), 510, 0.82
)
for _light in (ORANGE_EVENING, MID_EVENING):
    pal.LIGHTING.setdefault(_light.name, _light)
_KEEP = {
    "no_parked": lambda k: k != scn.PARKED_CAR,
    "no_buildings": lambda k: k != scn.BUILDING,
    "no_objects": lambda k: np.zeros_like(k, bool),
}


class _NoTraffic(Traffic):
    """No other vehicle on the road."""

    def at(self, *_args, **_kw) -> Vehicles:
        return Vehicles.empty()


def _scenery_maker(ablation: str):
    original = scn.make_scenery

    def make(track: Track, night: bool = False) -> scn.Scenery:
        sc = original(track, night)
        if ablation in _KEEP:
            ob = sc.objects
            keep = _KEEP[ablation](ob.kind)
            sc.objects = scn.Objects(
                ob.kind[keep], ob.s[keep], ob.lat[keep], ob.size[keep], ob.mat[keep],
                ob.phase[keep],
            )  # fmt: skip
        if ablation == "no_shadows":
            sc.shadows = np.zeros((0, 4))
        if ablation == "desert_lines":  # a dashed centre line, edge lines inside the lanes
            lane = track.spec.lane_width_m
            sc.lines = (
                scn.Line(-lane + 0.35, 0.15, "line_white"),
                scn.Line(lane - 0.35, 0.15, "line_white"),
                scn.Line(0.0, 0.13, "line_yellow", 4.0, 8.0),
            )
        if ablation == "asphalt_parking":  # the parking strips asphalt, as the carriageway
            edge = track.spec.lane_width_m + track.spec.parking_m
            road = [st for st in sc.strips if st.mat not in ("asphalt", "paving")]
            road.append(scn.Strip(-edge, edge, "asphalt", "asphalt_dark", 24.0))
            sc.strips = tuple(road)
        if ablation in ("orange_evening", "mid_evening"):
            sc.lighting = ablation
        if ablation == "dark_paving":  # bays paved in a colour halfway to the asphalt's
            sc.strips = tuple(
                replace(st, mat="pavement_dark", alt="asphalt_dark") if st.mat == "paving" else st
                for st in sc.strips
            )
        if ablation == "desert_light":
            sc.lighting = "desert_noon"
        return sc

    return make


def build_track(
    kind: str, seed: int, length_m: float, ablation: str, overrides: dict | None = None
) -> Track:
    """The validation road, with its plan, grades or cross-section changed by `ablation`
    (and by `overrides` of its spec's fields)."""
    spec = replace(SPECS[kind], **(overrides or {}))
    if ablation == "desert_curves":
        d = SPECS["desert"]
        fields = ("radius_m", "arc_m", "clothoid_m", "straight_m", "straight_prob")
        fields += ("tight_prob", "tight_radius_m", "tight_arc_m", "tight_clothoid_m")
        spec = replace(spec, **{f: getattr(d, f) for f in fields + ("tight_gap_m",)})
    if ablation == "no_parking_strip":
        spec = replace(spec, parking_m=0.0)
    saved = SPECS[kind]
    track_mod.SPECS[kind] = spec
    try:
        tr = make_track(kind, seed, length_m)
    finally:
        track_mod.SPECS[kind] = saved
    if ablation == "flat":
        zero = np.zeros_like(tr.z)
        tr = Track(tr.spec, tr.seed, tr.s, tr.x, tr.y, zero, tr.psi, tr.kappa, zero.copy())
    return tr


class FrameKeeper:
    """The last few frames the policy saw, written out at each failure."""

    def __init__(self, policy, out: Path | None, label: str, keep: int = 3) -> None:
        self.policy, self.out, self.label = policy, out, label
        self.frames: deque[np.ndarray] = deque(maxlen=keep)
        self.written = 0
        self.curb_m = 0.0  # offset from the lane centre when the policy last looked
        self.sides = {"left": 0, "right": 0}  # which edge of the lane each failure crossed

    def reset(self) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset()

    def __call__(self, frame: np.ndarray, kin: dict) -> float:
        self.frames.append(frame)
        if kin.get("curb_distance_m") is not None:
            self.curb_m = kin["curb_distance_m"]
        return self.policy(frame, kin)

    def on_step(self, sim: Simulation, _steer: float) -> None:
        if not sim.state.off_lane:
            return
        self.sides["right" if self.curb_m > 0 else "left"] += 1
        if self.out is None or self.written >= 6:
            return
        self.out.mkdir(parents=True, exist_ok=True)
        name = f"{self.label}-fail{self.written}-s{int(sim.state.s_m)}"
        cv2.imwrite(str(self.out / f"{name}.png"), cv2.cvtColor(self.frames[0], cv2.COLOR_RGB2BGR))
        self.written += 1


def human_run(track: Track, km: float, hz: float) -> tuple[int, float, np.ndarray]:
    """The smooth demonstrator (ground truth, not the camera): failures, metres, positions."""
    sim = Simulation(track, track.seed)
    drv = Demonstrator("smooth", seed=track.seed)
    fails, dt = [], 1.0 / hz
    while sim.distance_m < km * 1000 and sim.remaining_m > 0:
        before, s = sim.failures, sim.state.s_m
        steer, pedal = drv.act(sim, dt)
        sim.step(steer, pedal, dt)
        if sim.failures > before:
            fails.append(s)
    return sim.failures, sim.distance_m, np.array(fails)


def load_policy(kind: str, run: Path | None, seed: int, kind_of_road: str):
    if kind == "lane":
        from tests.fixtures.policies import LaneFollower

        # Calibrated on the straight start of the road it drives (the desert's dashes may leave
        # the far rows empty there: then on the suburb's, whose centre line is continuous).
        try:
            return LaneFollower(Simulation(kind_of_road, seed).render("center")), "speed", 13.9
        except AssertionError:
            return LaneFollower(Simulation("suburb", seed).render("center")), "speed", 13.9
    from atn_model.checkpoint import load_run_model
    from atn_model.evaluate import control_hz_of
    from atn_model.policy import Policy

    model, cfg, config = load_run_model(run, "cpu")
    return Policy(model, cfg, config), "all", control_hz_of(config)


def stretch_table(tracks: list[Track], fails: list[np.ndarray], metres: list[float]) -> None:
    """Failures per 10 km by the road's |curvature| and |grade| where the car was."""
    rows = []
    for tr, f, m in zip(tracks, fails, metres, strict=True):
        n = int(min(len(tr.s), m + 15.0 * len(f) + 1))  # resets skip 15 m each
        rows.append((np.abs(tr.kappa[:n]), np.abs(tr.grade[:n]), f))
    edges_k = (0, 1 / 1000, 1 / 250, 1 / 100, 1.0)
    edges_g = (0, 0.01, 0.03, 1.0)
    for name, edges, col in (("|curvature| 1/m", edges_k, 0), ("|grade|", edges_g, 1)):
        print(f"  by {name}:")
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            road = sum(int(((r[col] >= lo) & (r[col] < hi)).sum()) for r in rows)
            nf = 0
            for r in rows:
                idx = np.minimum(r[2].astype(int), len(r[col]) - 1)
                nf += int(((r[col][idx] >= lo) & (r[col][idx] < hi)).sum())
            rate = 1e4 * nf / road if road else float("nan")
            print(f"    [{lo:.4g}, {hi:.4g}): {road:5d} m, {nf:3d} failures, {rate:6.1f} /10 km")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, nargs="?")
    ap.add_argument("--kind", default="suburb")
    ap.add_argument("--seeds", type=int, nargs="+", default=[500, 501])
    ap.add_argument("--km", type=float, default=1.0)
    ap.add_argument("--ablate", nargs="+", default=["none"], choices=ABLATIONS)
    ap.add_argument("--policy", default="model", choices=("model", "lane", "human"))
    ap.add_argument("--frames", type=Path, default=None)
    ap.add_argument("--by-stretch", action="store_true")
    ap.add_argument("--spec", nargs="*", default=[], help="FIELD=VALUE[,VALUE] of the road spec")
    args = ap.parse_args()
    torch.set_num_threads(1)  # one frame at a time: a second thread gains little
    if min(args.seeds) < 500 or max(args.seeds) > 599:
        ap.error("validation roads are seeds 500-599")
    if args.policy == "model" and args.run is None:
        ap.error("--policy model drives a trained RUN: name its folder")
    overrides = {}
    for item in args.spec:
        name, _eq, value = item.partition("=")
        vals = tuple(float(v) for v in value.split(","))
        overrides[name] = vals if len(vals) > 1 else vals[0]
    for ablation in args.ablate:
        simulation.make_scenery = _scenery_maker(ablation)
        simulation.Traffic = _NoTraffic if ablation == "no_traffic" else Traffic
        tracks, fails, metres, total_f = [], [], [], 0
        for seed in args.seeds:
            tr = build_track(args.kind, seed, 2 * args.km * 1000 + 2000, ablation, overrides)
            if args.policy == "human":
                nf, dist, pos = human_run(tr, args.km, 13.9)
            else:
                policy, kin, hz = load_policy(args.policy, args.run, seed, args.kind)
                keeper = FrameKeeper(policy, args.frames, f"{args.kind}{seed}-{ablation}")
                res = run_closed_loop(
                    keeper, tr, args.km, seed, control_hz=hz, kinematics=kin,
                    speed_mph=25.0 if args.policy == "lane" else None, on_step=keeper.on_step,
                )  # fmt: skip
                nf, dist, pos = res.failures, res.distance_m, res.failure_s_m
                if args.policy == "model":
                    print(f"  failures over the lane's left / right edge: {keeper.sides}")
            tracks.append(tr)
            fails.append(pos)
            metres.append(dist)
            total_f += nf
            print(f"{args.kind} seed {seed} {ablation}: {nf} failures in {dist:.0f} m", flush=True)
        rate = 1e4 * total_f / max(sum(metres), 1.0)
        what = " ".join([args.kind, ablation, *args.spec, args.policy])
        km = sum(metres) / 1000
        print(f"== {what}: {rate:.1f} failures per 10 km ({total_f} in {km:.2f} km, seeds "
              f"{args.seeds})", flush=True)  # fmt: skip
        if args.by_stretch:
            stretch_table(tracks, fails, metres)
        if math.isnan(rate):
            raise SystemExit(1)


if __name__ == "__main__":
    main()
