"""The QP's own solution respects the steering bounds (issue 13, item 11a): the tests of the
command after its final clamp stayed green with the QP's angle and increment bounds disabled
(the planned steering then reached 5.3 rad). Reference values: the limits of
config/controller.yaml and config/vehicle_sedan.yaml; the increment bound is the rate limit
times each move's step length (vmpc_ros/core/qp.py's constraint rows)."""

import dataclasses
import math

import numpy as np
import pytest

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import load_controller


def make(sedan, controller_file, schedule="vmpc", **changes):
    params = dataclasses.replace(load_controller(controller_file, schedule), **changes)
    return PathTrackingController(sedan, params)


@pytest.mark.parametrize("schedule", ["vmpc", "mpc", "mpc_long", "vmpc_nc16"])
def test_the_qp_solution_itself_respects_the_angle_and_rate_bounds(sedan, controller_file,
                                                                    schedule):
    """Not only the command after its final clamp: every planned angle of the QP's solution
    within the steering limit, every planned increment within rate x its step length (move i
    follows point i-1: move 0 one control period after the last command, then the schedule's
    dt_0 .. dt_{Nc-2}; vmpc_nc16's last moves lie in the 0.1 s steps). A closed loop on the
    error model itself (1 m offset, kicks every 60 ticks, a 0.05 rad limit, varying speed and
    curvature) keeps both bounds active. Tolerance: OSQP's eps (1e-5) on rows of 0.01-0.05 rad."""
    ctl = make(sedan, controller_file, schedule, steer_angle_limit=0.05)
    limit = min(ctl.params.steer_angle_limit, sedan.max_steer_angle)
    rate = min(ctl.params.steer_rate_limit, sedan.max_steer_rate)
    nc = ctl.params.control_horizon
    move_dts = np.concatenate(([ctl.params.control_period], ctl.schedule.dts[:nc - 1]))
    rng = np.random.default_rng(11)
    x, steer = np.array([1.0, 0.0, 0.0, 0.0]), 0.0
    solved, at_limit, at_rate = 0, 0, 0
    for i in range(300):
        v, k0 = 8.0 + 4.0 * math.sin(i / 40), 0.03 * math.sin(i / 25)
        if i % 60 == 0:
            x = x + rng.normal(0, [0.8, 0.3, 0.1, 0.1])
        res = ctl.step(x, v, np.full(ctl.schedule.num_steps, k0), steer)
        if res.used_solution:
            solved += 1
            plan = res.predicted_steer
            assert plan.shape == (nc,) and np.all(np.isfinite(plan))
            assert np.all(np.abs(plan) <= limit + 1e-4), (i, plan)
            increments = np.diff(np.concatenate(([steer], plan)))
            assert np.all(np.abs(increments) <= rate * move_dts + 1e-4), (i, increments)
            at_limit += bool(np.any(np.abs(plan) > limit - 1e-3))
            at_rate += bool(np.any(np.abs(increments) > 0.99 * rate * move_dts))
        steer = res.steer
        x = ctl.predict_error_state(x, v, k0, steer, ctl.params.control_period)
    # the bounds were really active (else the checks above prove nothing); measured on this
    # loop: 231-289 solved of 300, the angle bound active in 255-297, the rate in 31-52
    assert solved > 200 and at_limit > 150 and at_rate > 15, (solved, at_limit, at_rate)
