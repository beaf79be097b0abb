"""The paper's failures per 10 km, computed here once for the figures the project reports:
closed loop on the built-in simulator (`atn_sim.closed_loop`) and on recorded data
(`atn_model.metrics`), with the rule that makes a failure on recorded data.

Ground floor like `schemas.constants`: it imports nothing, so a model's metrics need not load
the simulator to share it.
"""

from __future__ import annotations

FAILURE_RUN = 10
"""Consecutive predictions off the human by more than `FAILURE_DEVIATION_DEG` that make one
failure on recorded data (the paper's rule for Comma.ai: "1 second's worth"); a longer run counts
one per full `FAILURE_RUN`."""

FAILURE_DEVIATION_DEG = 5.0
"""How far (degrees) a prediction must be from the human's angle to count towards a failure."""


def failures_per_10km(
    failures: int, *, metres: float | None = None, km: float | None = None
) -> float | None:
    """Failures per 10 km of the distance driven, given in `metres` or in `km`; None where
    nothing was driven. Computed as failures / distance * (10 km in the distance's unit): from
    metres and from km the figure differs in the last bit for about 4 distances in 10, so each
    caller keeps the unit it always computed from (metres in the closed loop, km on recorded
    data) and reports stay byte-identical."""
    if (metres is None) == (km is None):
        raise TypeError("give the distance driven as metres= or as km=")
    distance, ten_km = (metres, 10000.0) if km is None else (km, 10.0)
    return failures / distance * ten_km if distance > 0 else None
