"""Property-based tests (hypothesis) of the controller core and of the command loop: for random
finite and non-finite inputs (error states, speeds, curvature previews, previous steering,
odometry samples, tick times) nothing raises, and every output is finite and within the
steering angle, steering rate and speed limits.

Reference values: config/vehicle_sedan.yaml and config/controller.yaml (steering limit
min(0.5236, 0.5236) rad, rate min(0.6, 0.6) rad/s, control period 0.02 s, max_speed 45 m/s),
the loop's default settings (max_accel 1.5, max_decel 3 m/s^2 per 0.02 s tick). The rate bound
holds from any previous command inside the steering limit (controller.py's module docstring).
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, example, given, settings, strategies as st

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import config_dir, load_controller, load_vehicle
from vmpc_ros.core.path import ReferencePath
from vmpc_ros.loop.command_loop import CommandLoop, OdomSample, load_configs, odom_sample

VEHICLE = load_vehicle(config_dir() / "vehicle_sedan.yaml")
PARAMS = load_controller(config_dir() / "controller.yaml", "vmpc")
LIMIT = min(PARAMS.steer_angle_limit, VEHICLE.max_steer_angle)
RATE = min(PARAMS.steer_rate_limit, VEHICLE.max_steer_rate)
T = PARAMS.control_period
N = PARAMS.schedule.num_steps
TOL = 1e-12
PROPERTY = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
moderate = st.floats(-50.0, 50.0)
# mostly plausible values, with non-finite and extreme ones mixed in
value = st.one_of(moderate, moderate, moderate, any_float)
small = st.one_of(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), any_float)


def vectors(length: int, element):
    right = st.lists(element, min_size=length, max_size=length)
    wrong = st.lists(element, min_size=0, max_size=length + 3)
    return st.one_of(right, right, right, wrong)


CONTROLLER = PathTrackingController(VEHICLE, PARAMS)   # state (warm start) carried on


@PROPERTY
@given(state=vectors(4, small), speed=st.one_of(st.floats(0.0, 50.0), any_float),
       kappa=vectors(N, st.one_of(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), any_float)),
       previous=st.one_of(st.floats(-LIMIT, LIMIT), st.floats(-LIMIT, LIMIT), any_float))
def test_the_controller_step_never_raises_and_stays_within_the_limits(state, speed, kappa,
                                                                      previous):
    res = CONTROLLER.step(np.array(state, dtype=float), speed, np.array(kappa, dtype=float),
                          previous)
    assert math.isfinite(res.steer) and abs(res.steer) <= LIMIT + TOL
    if math.isfinite(previous) and abs(previous) <= LIMIT:
        assert abs(res.steer - previous) <= RATE * T + TOL
    assert np.all(np.isfinite(res.predicted_steer)) and np.all(np.isfinite(res.predicted_outputs))
    if res.used_solution:
        # the QP's plan itself (OSQP's tolerance on rows of about 0.5 rad)
        assert np.all(np.abs(res.predicted_steer) <= LIMIT + 1e-4)


def road() -> ReferencePath:
    s = np.linspace(0.0, 200.0, 201)
    return ReferencePath.from_points(s, 3.0 * np.sin(s / 30.0))


ROAD = road()
TOP = 12.0   # m/s, the path's profile speed


odometry = st.builds(
    lambda dt, x, y, yaw, v, vy, r: (dt, x, y, yaw, v, vy, r),
    st.one_of(st.integers(0, 40_000_000), st.integers(-10**9, 10**10)),   # stamp offset, ns
    st.one_of(st.floats(-5.0, 205.0), any_float), st.one_of(st.floats(-8.0, 8.0), any_float),
    st.one_of(st.floats(-4.0, 4.0), any_float), st.one_of(st.floats(-5.0, 60.0), any_float),
    small, small)


@PROPERTY
@given(samples=st.lists(st.one_of(st.none(), odometry), min_size=1, max_size=25),
       steps=st.lists(st.one_of(st.just(20_000_000), st.integers(0, 10**9)), min_size=25,
                      max_size=25))
def test_the_command_loop_never_raises_and_every_command_is_within_the_limits(samples, steps):
    loop = CommandLoop(*load_configs("", "", "vmpc"))
    loop.set_path(1, "map", ROAD.x, ROAD.y, ROAD.curvature, np.full(ROAD.x.size, TOP))
    now, prev_steer, prev_speed = 10**12, 0.0, None
    for sample, step in zip(samples, steps):
        now += step
        odom = None if sample is None else OdomSample(now - sample[0], *sample[1:])
        r = loop.tick(now, odom, 0.0)
        assert math.isfinite(r.steer) and abs(r.steer) <= LIMIT + TOL
        assert abs(r.steer - prev_steer) <= RATE * T + TOL
        assert math.isfinite(r.speed) and 0.0 <= r.speed <= min(PARAMS.max_speed, TOP)
        if prev_speed is not None and r.speed_command_set:
            assert abs(r.speed - prev_speed) <= 3.0 * T + TOL    # max_decel >= max_accel
        prev_steer = r.steer
        prev_speed = r.speed if r.speed_command_set else None


@PROPERTY
@given(values=st.lists(any_float, min_size=9, max_size=9), stamp=st.integers(0, 2**63 - 1))
# found by hypothesis: finite quaternion components whose squared norm overflows gave a NaN yaw
@example(values=[0.0, 0.0, 4e57, 4.5e250, 3.7e291, -4.8e16, 0.0, 0.0, 0.0], stamp=0)
def test_odometry_samples_are_finite_or_refused(values, stamp):
    s = odom_sample(stamp, *values)
    if s is not None:
        assert all(math.isfinite(v) for v in (s.x, s.y, s.yaw, s.v_x, s.v_y, s.yaw_rate))
