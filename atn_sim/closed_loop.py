"""Closed-loop driving of any policy, counted as the paper counts it: failures per 10 km, a
failure being a lane-boundary violation after which the car is put back on the lane centre a
little further on."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from atn_sim.simulation import Simulation
from atn_sim.udacity.control import PIController, telemetry_kinematics
from schemas.constants import MPH_TO_MPS
from schemas.measures import failures_per_10km

Policy = Callable[[np.ndarray, dict], float]
# What the policy is told besides the image: all the simulator knows, or the telemetry's speed.
KINEMATICS = ("all", "speed")


@dataclass
class ClosedLoopResult:
    """What one closed-loop run did; arrays hold one value per control step."""

    track: str
    seed: int
    control_hz: float
    camera: str
    distance_m: float  # driven (resets do not count)
    complete: bool  # drove the whole distance (False: the generated road ran out first)
    failures: int
    failures_per_10km: float
    duration_s: float
    steps: int
    time_s: np.ndarray = field(repr=False)
    steering_deg: np.ndarray = field(repr=False)  # the policy's commands
    curb_distance_m: np.ndarray = field(repr=False)
    speed_mps: np.ndarray = field(repr=False)
    failure_s_m: np.ndarray = field(repr=False)  # track positions of the failures

    def summary(self) -> str:
        """One line for people: failures per 10 km, distance, failures."""
        return (
            f"{self.failures_per_10km:.2f} failures per 10 km ({self.failures} in "
            f"{self.distance_m / 1000:.2f} km, {self.control_hz:g} Hz, camera {self.camera})"
        )


def road_needed_m(distance_m: float) -> float:
    """Road to generate for driving `distance_m`: resets skip road (reset_gap_m each), so a
    policy that fails every 30 m needs twice the distance, and some to spare."""
    return 2.0 * distance_m + 2000.0


def default_camera(track: str) -> str:
    """The camera a policy trained on that track's source sees: comma's on the highway."""
    return "comma" if track == "highway" else "center"


def run_closed_loop(
    policy: Policy,
    track: str = "suburb",
    distance_km: float = 10.0,
    seed: int = 0,
    *,
    control_hz: float = 10.0,
    camera: str | None = None,
    night: bool = False,
    start_s: float = 0.0,
    speed_mph: float | None = None,
    kinematics: str = "all",
    on_step: Callable[[Simulation, float], Any] | None = None,
) -> ClosedLoopResult:
    """Drive `policy(frame_rgb, kinematics) -> steering_deg` (road-wheel degrees, positive
    right) for `distance_km` along `track` at the track's speed profile, one command per
    control period (the paper's system runs at 10 Hz; Udacity records at about 15 Hz).

    As the drive server drives a car: `speed_mph` holds that speed with its PI controller
    instead of following the profile, and `kinematics="speed"` shows the policy only what the
    simulator's telemetry carries (speed; heading and curb distance absent).

    `on_step(sim, steering_deg)` is called after every step (for logging or viewing)."""
    if kinematics not in KINEMATICS:
        raise ValueError(f"kinematics must be one of {', '.join(KINEMATICS)}, not {kinematics!r}")
    camera = camera or default_camera(track)
    target_m = distance_km * 1000.0
    sim = Simulation(
        track, seed, length_m=start_s + road_needed_m(target_m), start_s=start_s, night=night
    )
    if hasattr(policy, "reset"):
        policy.reset()
    dt = 1.0 / control_hz
    pedal = PIController(speed_mph) if speed_mph is not None else None
    times, steers, curbs, speeds, fail_at = [], [], [], [], []
    while sim.distance_m < target_m and sim.remaining_m > 0:
        frame = sim.render(camera)
        speed_mps = sim.car.speed_mps
        known = sim.kinematics() if kinematics == "all" else telemetry_kinematics(speed_mps)
        steer = float(policy(frame, known))
        if not math.isfinite(steer):
            raise ValueError(
                f"policy returned a non-finite steering angle ({steer}) at t={sim.time_s:.2f}s"
            )
        before = sim.failures
        s_before = sim.state.s_m
        throttle = sim.cruise_throttle() if pedal is None else pedal.update(speed_mps / MPH_TO_MPS)
        state = sim.step(steer, throttle, dt)
        if sim.failures > before:
            fail_at.append(s_before)
        times.append(state.time_s)
        steers.append(steer)
        curbs.append(state.curb_distance_m)
        speeds.append(state.speed_mps)
        if on_step is not None:
            on_step(sim, steer)
    dist = sim.distance_m
    per_10km = failures_per_10km(sim.failures, metres=dist)
    return ClosedLoopResult(
        track=track,
        seed=seed,
        control_hz=control_hz,
        camera=camera,
        distance_m=dist,
        complete=dist >= target_m,
        failures=sim.failures,
        failures_per_10km=float("nan") if per_10km is None else per_10km,
        duration_s=sim.time_s,
        steps=len(times),
        time_s=np.array(times),
        steering_deg=np.array(steers),
        curb_distance_m=np.array(curbs),
        speed_mps=np.array(speeds),
        failure_s_m=np.array(fail_at),
    )
