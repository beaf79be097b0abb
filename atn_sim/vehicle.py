"""Kinematic bicycle model of the car (rear-axle reference), with a simple longitudinal model."""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.constants import UDACITY_MAX_STEER_DEG

WHEELBASE_M = 2.67  # comma's Acura ILX, also used for the Udacity car
MAX_STEER_DEG = UDACITY_MAX_STEER_DEG  # road-wheel limit: the Udacity simulator's
CAR_WIDTH_M = 1.8
GRAVITY = 9.81


@dataclass
class Car:
    """Plan pose (x, y, psi with positive turning right), speed and controls of the ego car."""

    x: float = 0.0
    y: float = 0.0
    psi: float = 0.0
    speed_mps: float = 0.0
    steering_deg: float = 0.0  # road-wheel angle, positive right
    throttle: float = 0.0  # [0, 1]
    brake: float = 0.0  # [0, 1]
    accel_mps2: float = 0.0

    def step(
        self, steering_deg: float, pedal: float, dt: float, grade: float, cap_mps: float
    ) -> None:
        """Advance by dt: `pedal` in [-1, 1], positive throttle, negative brake."""
        steering_deg = max(-MAX_STEER_DEG, min(MAX_STEER_DEG, steering_deg))
        pedal = max(-1.0, min(1.0, pedal))
        v0 = self.speed_mps
        if pedal >= 0:
            drive = pedal * 3.6 * max(0.25, 1.0 - v0 / 50.0)
            brake = 0.0
        else:
            drive, brake = 0.0, -pedal * 8.0
        resist = 0.04 + 0.012 * v0 + 0.0004 * v0 * v0 + GRAVITY * grade
        a = drive - resist - (brake if v0 > 0 else 0.0)
        v1 = min(max(v0 + a * dt, 0.0), cap_mps)
        vm = 0.5 * (v0 + v1)
        # Midpoint integration of the rear-axle bicycle: psi' = v tan(delta) / L.
        yaw_rate = vm * math.tan(math.radians(steering_deg)) / WHEELBASE_M
        psi_mid = self.psi + 0.5 * yaw_rate * dt
        self.x += vm * math.cos(psi_mid) * dt
        self.y += vm * math.sin(psi_mid) * dt
        self.psi += yaw_rate * dt
        self.speed_mps = v1
        self.steering_deg = steering_deg
        self.throttle = max(pedal, 0.0)
        self.brake = max(-pedal, 0.0)
        self.accel_mps2 = (v1 - v0) / dt if dt > 0 else 0.0

    @property
    def yaw_rate_dps(self) -> float:
        return math.degrees(
            self.speed_mps * math.tan(math.radians(self.steering_deg)) / WHEELBASE_M
        )
