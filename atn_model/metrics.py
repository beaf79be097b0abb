"""The paper's metrics ("Evaluation Metrics"), in degrees:

- RMSE = sqrt(1/|D| * sum_i (a_hat_i - a_i)^2) over every evaluated frame.
- MCE = sqrt(1/(|D|-1) * sum_i (a_{i+1} - a_i)^2) over successive predictions. Successive means
  consecutive frames of one contiguous stretch: pairs across a clip or segment boundary are not
  successive, so with S stretches the sum has |D| - S terms (exactly the paper's |D| - 1 for one).
- Failures on recorded data (the paper's rule for Comma.ai): 10 consecutive predictions deviating
  more than 5 degrees from the human count one failure; a longer run counts one per full 10,
  as a safety driver taking over and handing back would. Per 10 km of driven distance, the
  distance integrated from speed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from schemas.measures import FAILURE_DEVIATION_DEG, FAILURE_RUN, failures_per_10km


def rmse(pred: np.ndarray, human: np.ndarray) -> float:
    pred, human = np.asarray(pred, np.float64), np.asarray(human, np.float64)
    if pred.size == 0:
        return float("nan")
    return float(np.sqrt(np.mean((pred - human) ** 2)))


def mce(stretches: Sequence[np.ndarray]) -> float:
    """Mean Continuity Error over predictions grouped in contiguous stretches."""
    total, terms = 0.0, 0
    for p in stretches:
        d = np.diff(np.asarray(p, np.float64))
        total += float(np.sum(d**2))
        terms += d.size
    return float(np.sqrt(total / terms)) if terms else float("nan")


def count_failures(
    pred: np.ndarray,
    human: np.ndarray,
    run: int = FAILURE_RUN,
    deviation_deg: float = FAILURE_DEVIATION_DEG,
) -> int:
    """Failures in one contiguous stretch: floor(length / run) for every run of consecutive
    predictions deviating more than `deviation_deg` from the human."""
    bad = np.abs(np.asarray(pred, np.float64) - np.asarray(human, np.float64)) > deviation_deg
    failures, length = 0, 0
    for b in bad.tolist():
        length = length + 1 if b else 0
        if length == run:
            failures += 1
            length = 0
    return failures


def distance_m(speed_mps: np.ndarray, log_time_ns: np.ndarray) -> float:
    """Distance driven over one stretch: speed times the time step (the median step stands in
    for the first frame's, which has no predecessor)."""
    speed = np.abs(np.asarray(speed_mps, np.float64))
    t = np.asarray(log_time_ns, np.int64)
    if speed.size == 0:
        return 0.0
    if speed.size == 1:
        return 0.0
    dt = np.diff(t).astype(np.float64) / 1e9
    dt = np.concatenate([[np.median(dt)], dt])
    return float(np.sum(speed * dt))


@dataclass
class Stretch:
    """Predictions and ground truth of one contiguous stretch of frames, in time order."""

    clip: str
    pred: np.ndarray
    human: np.ndarray
    speed_mps: np.ndarray
    log_time_ns: np.ndarray


@dataclass
class RecordedMetrics:
    frames: int
    stretches: int
    rmse_deg: float
    # Mean of prediction minus human: RMSE^2 = bias^2 + spread^2. On scenery a model never saw,
    # a steady offset (which a closed loop corrects by driving a little off centre) can be most
    # of its offline error.
    bias_deg: float
    mce_deg: float
    failures: int
    distance_km: float
    failures_per_10km: float | None

    def to_dict(self) -> dict:
        return asdict(self)


def recorded_metrics(
    stretches: Sequence[Stretch],
    run: int = FAILURE_RUN,
    deviation_deg: float = FAILURE_DEVIATION_DEG,
) -> RecordedMetrics:
    """RMSE, MCE and failures per 10 km of predictions on recorded data."""
    pred = np.concatenate([s.pred for s in stretches]) if stretches else np.zeros(0)
    human = np.concatenate([s.human for s in stretches]) if stretches else np.zeros(0)
    failures = sum(count_failures(s.pred, s.human, run, deviation_deg) for s in stretches)
    km = sum(distance_m(s.speed_mps, s.log_time_ns) for s in stretches) / 1000.0
    return RecordedMetrics(
        frames=int(pred.size),
        stretches=len(stretches),
        rmse_deg=rmse(pred, human),
        bias_deg=float(np.mean(pred - human)) if pred.size else float("nan"),
        mce_deg=mce([s.pred for s in stretches]),
        failures=failures,
        distance_km=km,
        failures_per_10km=failures_per_10km(failures, km=km),
    )
