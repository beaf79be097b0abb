"""atn_sim vehicle, demonstrator drivers and the closed loop that counts failures per 10 km."""

from __future__ import annotations

import math

import numpy as np
import pytest

from atn_sim import STYLES, Demonstrator, Simulation, run_closed_loop
from atn_sim.track import KINDS
from atn_sim.vehicle import MAX_STEER_DEG, WHEELBASE_M, Car
from schemas.constants import MPH_TO_MPS
from tests.fixtures.seeds import seed


def test_bicycle_turns_on_the_circle_its_steering_gives():
    car = Car(speed_mps=10.0)
    delta = 10.0
    for _ in range(2000):  # 20 s at 100 Hz, holding speed with a little throttle
        car.step(delta, 0.3, 0.01, 0.0, cap_mps=10.0)
    radius = WHEELBASE_M / math.tan(math.radians(delta))
    # Positive steering turns right: heading grows, the car moves towards +y.
    assert car.psi > 0
    cx, cy = 0.0, radius  # centre of the circle, to the right of the start
    assert math.hypot(car.x - cx, car.y - cy) == pytest.approx(radius, rel=1e-3)
    car.step(60.0, 0.0, 0.01, 0.0, 10.0)
    assert car.steering_deg == MAX_STEER_DEG


def test_speed_is_capped_at_30_mph_on_the_paper_tracks():
    sim = Simulation("desert", seed(0), start_speed_mps=0.0)
    for _ in range(600):
        st = sim.step(0.0, 1.0, 0.1)
        if st.off_lane:
            break
    assert sim.state.speed_mps == pytest.approx(30 * MPH_TO_MPS)


def test_state_reports_offset_heading_and_kinematics_with_schema_names():
    sim = Simulation("suburb", seed(0), start_s=50.0)
    for _ in range(10):
        sim.step(2.0, sim.cruise_throttle(), 0.1)
    st = sim.state
    assert st.curb_distance_m > 0.0 and st.heading_deg > 0.0  # drifted right, pointing right
    assert st.yaw_rate_dps > 0
    kin = sim.kinematics()
    assert set(kin) == {"speed_mps", "accel_mps2", "heading_deg", "curb_distance_m", "yaw_rate_dps"}
    assert all(isinstance(v, float) for v in kin.values())


def test_a_violation_counts_once_and_resets_onto_the_lane_centre_further_on():
    sim = Simulation("desert", seed(0), start_s=100.0)
    s0 = sim.state.s_m
    hits = []
    for _ in range(60):
        st = sim.step(15.0, 0.0, 0.05)
        if st.off_lane:
            hits.append(st)
            break
    assert len(hits) == 1 and sim.failures == 1
    st = hits[0]
    assert abs(st.curb_distance_m) < 0.05 and abs(st.heading_deg) < 0.5
    assert st.s_m > s0 + sim.reset_gap_m


@pytest.mark.slow
@pytest.mark.parametrize("track", KINDS)
def test_the_demonstrator_drives_10_km_of_every_track_without_a_failure(track):
    sim = Simulation(track, seed(0), length_m=11000)
    driver = Demonstrator("smooth", seed=seed(0))
    curb = []
    while sim.distance_m < 10000:
        steer, pedal = driver.act(sim, 0.05)
        curb.append(sim.step(steer, pedal, 0.05).curb_distance_m)
    assert sim.failures == 0
    assert np.std(curb) > 0.05  # it is not a rail: it wanders like a person


@pytest.mark.slow
@pytest.mark.parametrize("track", ["desert", "suburb", "mountain"])
def test_every_style_drifts_and_recovers_inside_the_lane(track):
    """Drift episodes end well inside the lane for all six drivers, keyboard ones too."""
    for style in STYLES:
        sim = Simulation(track, seed(1), length_m=4500, traffic=False)
        d = Demonstrator(style, seed=seed(1))
        worst, drifts, mode = 0.0, 0, 0
        while sim.distance_m < 4000:
            steer, pedal = d.act(sim, 0.05)
            worst = max(worst, abs(sim.step(steer, pedal, 0.05).curb_distance_m))
            drifts += d.mode == 2 and mode != 2
            mode = d.mode
        assert sim.failures == 0, style.name
        assert worst < sim.limit_m - 0.1, (style.name, worst)
        assert drifts >= 3, (style.name, drifts)  # about one a minute or more


def test_six_styles_drive_differently():
    stats = {}
    for style in STYLES:
        sim = Simulation("desert", seed(0), start_s=200.0)
        d = Demonstrator(style, seed=seed(0))
        steer, speed = [], []
        for _ in range(400):
            s, p = d.act(sim, 0.05)
            st = sim.step(s, p, 0.05)
            steer.append(st.steering_deg)
            speed.append(st.speed_mps)
        assert sim.failures == 0, style.name
        stats[style.name] = (np.std(np.diff(steer)), np.mean(np.array(steer) == 0), np.mean(speed))
    assert len(STYLES) == 6
    keys = {s.name for s in STYLES if s.keyboard}
    assert len(keys) == 4  # the paper's drivers used the keyboard; two here steer by stick
    assert min(stats[k][1] for k in keys) > 0.1  # key taps: often exactly straight
    assert max(v[1] for k, v in stats.items() if k not in keys) < 0.05
    assert stats["nervous"][0] > 1.5 * stats["smooth"][0]
    assert stats["cautious"][2] < stats["sporty"][2]
    # Keyboard styles differ among themselves too (key speed, tap length, pauses).
    assert len({round(stats[k][0], 2) for k in keys}) == 4


def _episodes(curb: np.ndarray, past_m: float) -> list[tuple[int, int]]:
    """(peak, back) indices of each excursion past `past_m` and its return within 0.2 m."""
    out, i = [], 0
    while i < len(curb):
        if abs(curb[i]) > past_m:
            j = i
            while j < len(curb) and abs(curb[j]) > 0.2:
                j += 1
            peak = i + int(np.argmax(np.abs(curb[i:j])))
            out.append((peak, j))
            i = j + 1
        else:
            i += 1
    return out


@pytest.mark.slow
@pytest.mark.parametrize("style", ["smooth", "keyboard"])
def test_drivers_drift_off_the_centre_and_steer_clearly_back(style):
    """Recovery data: now and then the offset grows well past the driver's own wander
    (inattention), then the driver steers towards the centre, beyond what the bend needs,
    and gets back."""
    dt = 0.02
    sim = Simulation("desert", seed(0), length_m=8000, traffic=False)
    d = Demonstrator(style, seed=seed(0))
    curb, extra = [], []  # offset; steering beyond the bend's own (positive right)
    for _ in range(int(360 / dt)):
        s, p = d.act(sim, dt)
        st = sim.step(s, p, dt)
        curb.append(st.curb_distance_m)
        bend = math.degrees(math.atan(WHEELBASE_M * sim.track.value("kappa", st.s_m)))
        extra.append(st.steering_deg - bend)
    curb, extra = np.array(curb), np.array(extra)
    assert sim.failures == 0
    wander_max = 0.4 * sim.limit_m  # where a driver paying attention keeps to
    eps = _episodes(curb, wander_max + 0.05)
    assert len(eps) >= 2  # six minutes of driving hold more than one
    peaks = [abs(curb[p]) for p, _ in eps]
    assert max(peaks) > 0.6 and max(peaks) < sim.limit_m - 0.15
    clear = 0
    for peak, back in eps:
        assert back < len(curb), "never came back"
        assert (back - peak) * dt < 20.0  # back within the bend, not lingering out
        # The correction: steering towards the centre in the second before the peak and
        # after it (the car still drifts out while the hands act).
        win = extra[max(0, peak - int(1.0 / dt)) : peak + int(1.0 / dt)]
        toward = -np.sign(curb[peak]) * win
        assert toward.mean() > 0.0, (peak, toward.mean())  # never away from the centre
        clear += bool(toward.max() > 1.0 and toward.mean() > 0.1)
    assert clear >= len(eps) / 2, (clear, len(eps))  # most corrections clearly beyond the bend


def _zero(frame, kinematics):
    assert frame.shape == (160, 320, 3) and frame.dtype == np.uint8
    return 0.0


@pytest.mark.slow
@pytest.mark.parametrize("track", ["suburb", "mountain"])
def test_a_zero_steering_policy_fails_often_on_curved_tracks(track):
    res = run_closed_loop(_zero, track, distance_km=0.8, seed=seed(0))
    assert res.complete and res.distance_m >= 800
    assert res.failures_per_10km > 20
    assert len(res.failure_s_m) == res.failures
    assert np.all(res.steering_deg == 0.0)


class _Follow:
    """A policy that steers from the kinematics only (no camera), with state to reset."""

    def __init__(self) -> None:
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    def __call__(self, frame, kin) -> float:
        self.calls += 1
        return -3.0 * kin["curb_distance_m"] - 1.5 * kin["heading_deg"]


@pytest.mark.slow
def test_closed_loop_is_deterministic_and_its_control_rate_configurable():
    a = run_closed_loop(_Follow(), "suburb", 0.3, seed=seed(3), control_hz=10)
    b = run_closed_loop(_Follow(), "suburb", 0.3, seed=seed(3), control_hz=10)
    c = run_closed_loop(_Follow(), "suburb", 0.3, seed=seed(3), control_hz=15)
    assert np.array_equal(a.steering_deg, b.steering_deg) and a.failures == b.failures
    assert np.allclose(np.diff(a.time_s), 0.1) and np.allclose(np.diff(c.time_s), 1 / 15)
    assert c.steps > 1.4 * a.steps
    assert "failures per 10 km" in a.summary()


def test_closed_loop_rejects_a_non_finite_command():
    with pytest.raises(ValueError, match="non-finite"):
        run_closed_loop(lambda f, k: float("nan"), "desert", 0.05, seed=seed(0))
