"""Simulation layer: generated roads, the single-track plant, a short closed loop.

Reference values: road curvature from its own specification (the profile), checked against the
Menger curvature of the generated points; steady-state cornering of the linear single-track
model (Rajamani, Vehicle Dynamics and Control, eq. 3.12: yaw rate r = v delta / (L + K_v v^2)
with the understeer gradient K_v = l_r m / (2 C_f L) - l_f m / (2 C_r L)); the paper's VMPC
lateral error at 50 km/h on its double-lane road (Section 4.1: within [-0.034, 0.038] m).
"""

import math

import numpy as np
import pytest

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import load_controller
from vmpc_ros.core.path import geometric_curvature
from vmpc_ros.sim.actuators import ActuatorParams
from vmpc_ros.sim.closed_loop import run_closed_loop
from vmpc_ros.sim.metrics import tracking_metrics
from vmpc_ros.sim.plant import SingleTrackPlant
from vmpc_ros.sim.roads import Segment, curvature_profile, curved_road, road_from_segments


def test_generated_road_has_the_specified_curvature():
    segments = curved_road()
    path = road_from_segments(segments, spacing=0.5)
    # the polyline's chord length falls short of the arc length by sum ds^3 kappa^2 / 24 < 1e-3 m
    assert path.length == pytest.approx(sum(s.length for s in segments), abs=1e-3)
    s, kappa = curvature_profile(segments, 0.5)
    np.testing.assert_allclose(path.curvature, kappa)
    # the points themselves bend as specified: Menger curvature of consecutive points. The
    # three-point estimate averages kappa over +-ds, so where a clothoid starts or ends (a kink
    # in kappa(s), slope change 1/50/40 m^-2) it is off by up to slope * ds / 6 = 4.2e-5 1/m.
    interior = geometric_curvature(path.x, path.y)[1:-1] - kappa[1:-1]
    assert np.max(np.abs(interior)) < 4.3e-5
    assert np.median(np.abs(interior)) < 1e-9


def test_arc_closes_into_a_circle():
    # a full left circle of radius 20 m ends where it started, heading +2 pi
    path = road_from_segments([Segment(2 * math.pi * 20.0, 1 / 20, 1 / 20)], spacing=0.25)
    assert math.hypot(path.x[-1] - path.x[0], path.y[-1] - path.y[0]) < 1e-6
    assert max(np.hypot(path.x, path.y - 20.0)) == pytest.approx(20.0, abs=1e-6)


def test_plant_drives_straight_at_constant_speed(sedan):
    plant = SingleTrackPlant(sedan)
    plant.reset(0.0, 0.0, 0.0, 10.0)
    st = plant.advance(0.0, 10.0, 2.0)
    assert st.x == pytest.approx(20.0, rel=1e-9) and abs(st.y) < 1e-12
    assert st.speed == pytest.approx(10.0)


@pytest.mark.parametrize("speed", [5.0, 15.0, 25.0])
def test_plant_steady_state_cornering_matches_linear_theory(sedan, speed):
    delta = 0.01  # rad: small, the tires stay linear
    plant = SingleTrackPlant(sedan, ActuatorParams(steer_time_constant=0.01))
    plant.reset(0.0, 0.0, 0.0, speed, steer=delta)
    st = plant.advance(delta, speed, 8.0)
    m, lf, lr = sedan.mass, sedan.cg_to_front_axle, sedan.cg_to_rear_axle
    cf, cr = 2 * sedan.cornering_stiffness_front, 2 * sedan.cornering_stiffness_rear
    L = lf + lr
    kv = lr * m / (cf * L) - lf * m / (cr * L)
    r_ref = speed * delta / (L + kv * speed**2)
    # the plant uses one mean normalized stiffness for both axles (0.4 % off Table 1 per axle)
    assert st.yaw_rate == pytest.approx(r_ref, rel=0.02)


def test_metrics_on_synthetic_signals():
    t = np.arange(0.0, 10.0, 0.02)
    e_y = 0.1 * np.sin(2 * np.pi * t / 5.0)      # whole periods: rms = 0.1 / sqrt(2)
    steer = 0.05 * t                              # constant rate 0.05 rad/s
    m = tracking_metrics(t, e_y, -2 * e_y, 0.5 * e_y, steer, np.full(len(t), 1e-4), True)
    assert m.max_abs_lateral_error_m == pytest.approx(0.1, rel=1e-3)
    assert m.rms_lateral_error_m == pytest.approx(0.1 / math.sqrt(2), rel=1e-6)
    assert m.max_abs_heading_error_rad == pytest.approx(0.2, rel=1e-3)
    assert m.max_abs_sideslip_rad == pytest.approx(0.05, rel=1e-3)
    assert m.rms_steer_rate_rad_s == pytest.approx(0.05, rel=1e-9)
    assert m.steer_min_rad == 0.0 and m.steer_max_rad == pytest.approx(0.05 * t[-1])
    assert m.solve_time_p99_s == pytest.approx(1e-4)


def test_vmpc_tracks_the_curved_road_at_50_kmh(sedan, controller_file):
    path = road_from_segments(curved_road())
    ctl = PathTrackingController(sedan, load_controller(controller_file, "vmpc"))
    trace = run_closed_loop(ctl, SingleTrackPlant(sedan), path, 50 / 3.6)
    m = trace.metrics()
    assert m.completed and set(trace.statuses) <= {"solved", "solved_inaccurate"}
    # bound: the paper's VMPC at 50 km/h (Section 4.1) stays within 0.038 m
    assert m.max_abs_lateral_error_m < 0.038
    assert m.max_abs_sideslip_rad < 0.02  # 3.9 m/s^2 at most: a mild manoeuvre
    assert len(trace.time) == pytest.approx(path.length / (50 / 3.6) / 0.02, rel=0.02)


def test_vmpc_recovers_from_an_initial_offset(sedan, controller_file):
    path = road_from_segments([Segment(200.0, 0.0, 0.0)])
    ctl = PathTrackingController(sedan, load_controller(controller_file, "vmpc"))
    trace = run_closed_loop(ctl, SingleTrackPlant(sedan), path, 10.0, lateral_offset=0.5)
    assert trace.lateral_error[0] == pytest.approx(0.5, abs=1e-9)
    after = trace.lateral_error[trace.time > 5.0]
    assert np.max(np.abs(after)) < 0.02        # settled within 5 s
    assert np.min(trace.lateral_error) > -0.1  # overshoot below 20 % of the offset


class _FailingPlant(SingleTrackPlant):
    """Raises like CommonRoad's wheel model does after a spin (division by a zero speed)."""

    def advance(self, steer_command, speed_command, duration):
        if self.state.time > 0.5:
            raise ZeroDivisionError("float division by zero")
        return super().advance(steer_command, speed_command, duration)


def test_a_failing_plant_ends_the_run_as_not_completed(sedan, controller_file):
    path = road_from_segments([Segment(100.0, 0.0, 0.0)])
    ctl = PathTrackingController(sedan, load_controller(controller_file, "vmpc"))
    trace = run_closed_loop(ctl, _FailingPlant(sedan), path, 10.0)
    assert not trace.completed
    assert trace.outcome == "plant_failure: ZeroDivisionError: float division by zero"
    assert trace.time[-1] == pytest.approx(0.51, abs=0.011)  # the tick whose advance failed
