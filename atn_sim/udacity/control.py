"""Throttle for a steering-only model: a PI controller towards a set speed, as Udacity's
drive.py did (Kp 0.1, Ki 0.002 on the mph error, integrated once per telemetry frame)."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class PIController:
    """Throttle in [-1, 1] (negative brakes) that holds `set_speed_mph`.

    drive.py's controller, plus clamping and an integral bounded so that the integral term
    alone never exceeds full throttle (anti-windup while the car is held back, e.g. on a hill).
    """

    set_speed_mph: float = 9.0
    kp: float = 0.1
    ki: float = 0.002
    integral: float = field(default=0.0, init=False)

    def reset(self) -> None:
        self.integral = 0.0

    def update(self, speed_mph: float) -> float:
        error = self.set_speed_mph - speed_mph
        bound = 1.0 / self.ki if self.ki > 0 else 0.0
        self.integral = min(max(self.integral + error, -bound), bound)
        throttle = self.kp * error + self.ki * self.integral
        return min(max(throttle, -1.0), 1.0)


def telemetry_kinematics(speed_mps: float) -> dict[str, float | None]:
    """The policy's kinematics dict from the simulator's telemetry: speed and nothing else."""
    return {
        "speed_mps": speed_mps,
        "accel_mps2": None,
        "heading_deg": None,
        "curb_distance_m": None,
        "yaw_rate_dps": None,
    }
