"""Pinhole cameras mounted on the car, and the pose they look from."""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.constants import BUILTIN_SIM_SIDE_OFFSET_M

WIDTH, HEIGHT = 320, 160


@dataclass(frozen=True)
class Camera:
    """A windshield camera: 320x160, square pixels, pitched slightly down, above the hood.

    `lateral_m` offsets the side cameras (negative left) the way the Udacity simulator's left
    and right cameras sit beside the centre one."""

    hfov_deg: float = 64.0
    height_m: float = 1.5  # above the road
    pitch_deg: float = 4.0  # downwards
    forward_m: float = 1.3  # ahead of the rear axle
    lateral_m: float = 0.0
    hood_px: float = 17.0  # rows of hood visible at the bottom centre (0 = none)
    width: int = WIDTH
    height: int = HEIGHT

    @property
    def fx(self) -> float:
        return (self.width / 2) / math.tan(math.radians(self.hfov_deg) / 2)

    @property
    def cx(self) -> float:
        return self.width / 2 - 0.5

    @property
    def cy(self) -> float:
        return self.height / 2 - 0.5


UDACITY_CAMERAS = {
    "center": Camera(),
    "left": Camera(lateral_m=-BUILTIN_SIM_SIDE_OFFSET_M),
    "right": Camera(lateral_m=BUILTIN_SIM_SIDE_OFFSET_M),
}
# comma's camera sits higher behind the windshield and sees less hood.
COMMA_CAMERA = Camera(hfov_deg=58.0, height_m=1.25, pitch_deg=2.5, forward_m=1.6, hood_px=10.0)


@dataclass(frozen=True)
class Pose:
    """Where a camera is: world position, plan heading (rad, positive right), downward pitch
    relative to the horizon (rad), and its arc length and lateral offset along the track."""

    x: float
    y: float
    z: float
    psi: float
    pitch: float
    s: float
    lateral: float
