"""How well a perfect perceiver of the road could predict the sample's drivers: the bound on
the offline simulator column that no model of the camera frames can beat.

The simulator knows what a camera only shows: the car's offset from the lane centre, its
heading to the road, its speed and the road's curvature ahead. This drives every clip of a
sample again (the same seeds, no rendering, so the same steering the recordings hold) and fits
least squares from that state to the driver's steering, in three tiers of what a model may
know: one frame's state (PilotNet sees one frame), the state over the ATN's window of three
frames (the change of heading between frames shows how the car turns, which is the steering
just applied), and the state over the last second. Each tier is fitted on the train split's
desert drives and scored on the test and validation drives, and also fitted on the other test
drives and scored on each held-out one (the test roads' own drivers: an optimistic bound).

Usage: .venv/bin/python scripts/steering_bound.py [--preset benchmark] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterable

import numpy as np

from atn_data.curate.config import CurateConfig
from atn_sim.record_udacity import SAMPLE_PERIOD_S, UdacityClip, drive
from atn_sim.sample import plan_sample
from atn_sim.vehicle import WHEELBASE_M

MIN_SPEED_MPS = CurateConfig().min_speed_mps  # curate's default --min-speed (10 mph)
PREVIEW_S = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)  # curvature read this far ahead
TIERS = {"frame": 1, "window (3 frames)": 3, "last second": round(1.0 / SAMPLE_PERIOD_S)}
RIDGE = 1e-3  # on standardised features: keeps near-collinear lags from blowing up


def clip_state(clip: UdacityClip) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per recorded sample: the state features a frame shows, the steering (deg) and whether
    curate keeps the sample (fast enough)."""
    rows, steer, kept = [], [], []
    for sim, st in drive(clip):
        v = max(st.speed_mps, 1.0)
        feeds = [
            math.degrees(math.atan(WHEELBASE_M * sim.track.value("kappa", st.s_m + v * p)))
            for p in PREVIEW_S
        ]
        psi = math.radians(st.heading_deg)
        rows.append([st.curb_distance_m, psi, st.curb_distance_m / v**2, psi / v, v, *feeds])
        steer.append(st.steering_deg)
        kept.append(st.speed_mps >= MIN_SPEED_MPS)
    return np.asarray(rows), np.asarray(steer), np.asarray(kept)


def lagged(x: np.ndarray, lags: int) -> np.ndarray:
    """Each row's features and those of the `lags - 1` rows before it (the first rows repeat
    the clip's first state), plus the differences between consecutive lags."""
    if lags == 1:
        return x
    padded = np.concatenate([np.repeat(x[:1], lags - 1, axis=0), x])
    cols = [padded[lags - 1 - k : len(padded) - k] for k in range(lags)]
    diffs = [cols[k] - cols[k + 1] for k in range(lags - 1)]
    return np.concatenate(cols + diffs, axis=1)


def fit(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ridge least squares on standardised features: (mean, scale, weights incl. intercept)."""
    mu, sd = x.mean(axis=0), x.std(axis=0) + 1e-9
    z = np.column_stack([(x - mu) / sd, np.ones(len(x))])
    reg = RIDGE * len(x) * np.eye(z.shape[1])
    reg[-1, -1] = 0.0
    w = np.linalg.solve(z.T @ z + reg, z.T @ y)
    return mu, sd, w


def predict(model: tuple[np.ndarray, np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    mu, sd, w = model
    return np.column_stack([(x - mu) / sd, np.ones(len(x))]) @ w


def rmse(err: Iterable[np.ndarray]) -> float:
    e = np.concatenate(list(err))
    return float(np.sqrt(np.mean(e**2)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="benchmark")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    plan = plan_sample(seed=args.seed, preset=args.preset)
    clips = {c.name: (c, *clip_state(c)) for c in plan.udacity}
    part = {
        "train": [n for n in clips if n.startswith("desert")],
        "test": [n for n in clips if "-test-" in n],
        "val": [n for n in clips if "-val-" in n],
    }
    mean = float(np.concatenate([clips[n][2][clips[n][3]] for n in part["train"]]).mean())

    def data(names: list[str], lags: int) -> tuple[np.ndarray, np.ndarray]:
        xs = [lagged(clips[n][1], lags)[clips[n][3]] for n in names]
        ys = [clips[n][2][clips[n][3]] for n in names]
        return np.concatenate(xs), np.concatenate(ys)

    print(f"preset {args.preset}, seed {args.seed}: RMSE in deg over the frames curate keeps")
    print(f"{'drive':18} {'driver':9} {'frames':>6} {'constant':>8}", end="")
    for tier in TIERS:
        print(f" | {tier + ': train-fit':>24} {'test-fit':>8}", end="")
    print()
    res: dict[str, dict[str, list[np.ndarray]]] = {}
    for tier, lags in TIERS.items():
        model = fit(*data(part["train"], lags))
        for n in part["test"] + part["val"]:
            x, y = data([n], lags)
            res.setdefault(n, {}).setdefault("constant", [y - mean])
            res[n].setdefault(tier, []).append(predict(model, x) - y)
            if n in part["test"]:
                others = fit(*data([o for o in part["test"] if o != n], lags))
                res[n][tier].append(predict(others, x) - y)
    for n in part["test"] + part["val"]:
        r = res[n]
        print(
            f"{n:18} {clips[n][0].style:9} {len(r['constant'][0]):6d} {rmse(r['constant']):8.2f}",
            end="",
        )
        for tier in TIERS:
            loo = f"{rmse([r[tier][1]]):8.2f}" if len(r[tier]) > 1 else f"{'':8}"
            print(f" | {rmse([r[tier][0]]):24.2f} {loo}", end="")
        print()
    r = {"constant": [data(part["train"], 1)[1] - mean]}
    for tier, lags in TIERS.items():  # the train split's own fit: how much it allows at all
        x, y = data(part["train"], lags)
        r[tier] = [predict(fit(x, y), x) - y]
    line = f"{'train (in-sample)':18} {'':9} {len(r['constant'][0]):6d} {rmse(r['constant']):8.2f}"
    print(line + "".join(f" | {rmse(r[t]):24.2f} {'':8}" for t in TIERS))
    for name in ("test", "val"):
        names = part[name]
        line = f"{name + ' pooled':18} {'':9} {sum(len(res[n]['constant'][0]) for n in names):6d}"
        line += f" {rmse(res[n]['constant'][0] for n in names):8.2f}"
        for tier in TIERS:
            tr = rmse(res[n][tier][0] for n in names)
            loo = f"{rmse(res[n][tier][1] for n in names):8.2f}" if name == "test" else " " * 8
            line += f" | {tr:24.2f} {loo}"
        print(line)


if __name__ == "__main__":
    main()
