"""The QP (eqs. 23-25) and the per-tick controller: closed form, slack, limits, signs, bad input.

Reference values: the unconstrained minimizer of eq. (23) in closed form,
dU* = -(Theta' Q Theta + R I)^-1 Theta' Q Y_free (least squares); limits and signs from the
configuration and REP-103 (left positive).
"""

import dataclasses
import math

import numpy as np
import pytest

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.discretization import discretize
from vmpc_ros.core.params import load_controller

ZERO = np.zeros(4)


def make(sedan, controller_file, schedule="vmpc", **changes):
    params = dataclasses.replace(load_controller(controller_file, schedule), **changes)
    return PathTrackingController(sedan, params)


def loose(sedan, controller_file, schedule="vmpc"):
    """No constraint can be active: huge limits; tight solver tolerances with polishing."""
    return make(sedan, controller_file, schedule, steer_angle_limit=1.2, steer_rate_limit=10.0,
                lateral_error_limit=100.0, heading_error_limit=math.pi, solver_eps_abs=1e-10,
                solver_eps_rel=1e-10, solver_polish=True, solver_max_iter=10000)


@pytest.mark.parametrize("schedule", ["vmpc", "mpc", "mpc_long"])
def test_unconstrained_qp_matches_least_squares(sedan, controller_file, schedule):
    big = dataclasses.replace(sedan, max_steer_angle=1.2, max_steer_rate=10.0)
    params = dataclasses.replace(loose(sedan, controller_file, schedule).params)
    ctl = PathTrackingController(big, params)
    speed, x0, u_prev = 12.0, np.array([0.3, -0.1, 0.02, 0.01]), 0.01
    kappa = np.linspace(0.0, 0.01, ctl.schedule.num_steps)
    res = ctl.step(x0, speed, kappa, u_prev)
    assert res.status == "solved"
    model = ctl.dynamics.at_speed(speed)
    pm = ctl.predictor.matrices([discretize(model, st) for st in ctl.schedule.distinct])
    y_free = pm.psi @ np.append(x0, u_prev) + pm.gamma @ kappa
    # eta_ref: e_y = 0, e_phi = the steady-state cornering heading error of each point's
    # curvature (Rajamani eq. 3.13: -l_r kappa + l_f m v^2 kappa / (2 C_r L))
    m, lf, lr, L = big.mass, big.cg_to_front_axle, big.cg_to_rear_axle, big.wheelbase
    gain = -lr + lf * m * speed**2 / (2 * big.cornering_stiffness_rear * L)
    assert ctl.dynamics.steady_state_heading_error(speed) == pytest.approx(gain, rel=1e-9)
    y_ref = np.zeros_like(y_free)
    y_ref[1::2] = gain * kappa
    y_dev = y_free - y_ref
    q = np.tile([params.weight_lateral_error, params.weight_heading_error], ctl.schedule.num_steps)
    H = pm.theta.T @ (q[:, None] * pm.theta) + params.weight_steer_increment * np.eye(10)
    du_ref = -np.linalg.solve(H, pm.theta.T @ (q * y_dev))
    du_got = np.diff(np.concatenate(([u_prev], res.predicted_steer)))
    np.testing.assert_allclose(du_got, du_ref, rtol=1e-6, atol=1e-9)
    assert res.steer == pytest.approx(u_prev + du_ref[0], abs=1e-9)
    # objective of eq. (23) at the optimum (slack 0)
    y = y_dev + pm.theta @ du_ref
    j_ref = y @ (q * y) + params.weight_steer_increment * du_ref @ du_ref
    assert res.objective == pytest.approx(j_ref, rel=1e-6)
    assert abs(res.slack) < 1e-8


def test_unreachable_output_bound_is_absorbed_by_the_slack(sedan, controller_file):
    # e_y starts at 0.3 m with a 0.1 m bound: the first predicted points cannot satisfy it, so
    # eps must be at least max|e_y| / 0.1 - 1 > 1.9. With a generous slack_max the QP stays
    # solved and the bound holds in its softened form |e_y| <= 0.1 (1 + eps).
    ctl = make(sedan, controller_file, lateral_error_limit=0.1, slack_max=100.0,
               solver_eps_abs=1e-8, solver_eps_rel=1e-8, solver_polish=True,
               solver_max_iter=20000)
    res = ctl.step(np.array([0.3, 0.0, 0.0, 0.0]), 10.0, np.zeros(25), 0.0)
    assert res.status == "solved"
    e_y = res.predicted_outputs[:, 0]
    assert res.slack > 1.9
    assert np.max(np.abs(e_y)) <= 0.1 * (1.0 + res.slack) + 1e-5
    # the slack is as small as the worst point allows (rho is large against Q): it is active
    assert np.max(np.abs(e_y)) == pytest.approx(0.1 * (1.0 + res.slack), rel=1e-3)


def test_slack_bound_too_small_makes_the_qp_infeasible_and_holds(sedan, controller_file):
    # Table 2's literal 0.0148 as the slack bound cannot absorb a 0.3 m error against a 0.1 m
    # bound: the QP is infeasible (or runs out of iterations proving it) and the steering is held.
    ctl = make(sedan, controller_file, lateral_error_limit=0.1, slack_max=0.0148)
    res = ctl.step(np.array([0.3, 0.0, 0.0, 0.0]), 10.0, np.zeros(25), 0.004)
    assert res.status in ("primal_infeasible", "max_iter_reached") and not res.used_solution
    assert res.steer == pytest.approx(0.004)


@pytest.mark.parametrize("schedule", ["vmpc", "mpc", "mpc_long"])
def test_steering_and_rate_limits_hold_in_every_command(sedan, controller_file, schedule):
    ctl = make(sedan, controller_file, schedule)
    limit = min(ctl.params.steer_angle_limit, sedan.max_steer_angle)
    max_change = ctl.params.steer_rate_limit * ctl.params.control_period
    rng = np.random.default_rng(11)
    steer = 0.0
    for i in range(300):
        x0 = rng.normal(0, [1.0, 1.0, 0.2, 0.3]) * (3.0 if i % 50 == 0 else 1.0)
        kappa = np.full(ctl.schedule.num_steps, rng.normal(0, 0.05))
        res = ctl.step(x0, rng.uniform(1.0, 40.0), kappa, steer)
        assert math.isfinite(res.steer)
        assert abs(res.steer) <= limit + 1e-12
        assert abs(res.steer - steer) <= max_change + 1e-12
        steer = res.steer
    assert ctl.rebuilds > 100  # speeds were random: the matrices were really rebuilt


def test_straight_path_on_the_path_gives_zero_steer(sedan, controller_file):
    res = make(sedan, controller_file).step(ZERO, 15.0, np.zeros(25), 0.0)
    assert res.status == "solved" and abs(res.steer) < 1e-7


def test_left_curve_gives_positive_steer(sedan, controller_file):
    # REP-103: counterclockwise (left) positive; a left curve has kappa > 0.
    ctl = make(sedan, controller_file)
    steer = 0.0
    for _ in range(50):  # let the rate limit ramp the command up
        steer = ctl.step(ZERO, 15.0, np.full(25, 0.02), steer).steer
    assert steer > 0.0
    # a right curve mirrors it
    ctl = make(sedan, controller_file)
    steer_r = 0.0
    for _ in range(50):
        steer_r = ctl.step(ZERO, 15.0, np.full(25, -0.02), steer_r).steer
    assert steer_r == pytest.approx(-steer, rel=1e-4)


def test_vehicle_left_of_path_steers_right(sedan, controller_file):
    res = make(sedan, controller_file).step(np.array([0.5, 0, 0, 0]), 15.0, np.zeros(25), 0.0)
    assert res.steer < 0.0
    res = make(sedan, controller_file).step(np.array([-0.5, 0, 0, 0]), 15.0, np.zeros(25), 0.0)
    assert res.steer > 0.0


@pytest.mark.parametrize("state, speed, kappa, prev, status", [
    ([np.nan, 0, 0, 0], 10.0, None, 0.05, "invalid_state"),
    ([0, np.inf, 0, 0], 10.0, None, 0.05, "invalid_state"),
    ([0, 0, 0], 10.0, None, 0.05, "invalid_state"),
    (None, 0.0, None, 0.05, "speed_out_of_range"),
    (None, -3.0, None, 0.05, "speed_out_of_range"),
    (None, math.nan, None, 0.05, "speed_out_of_range"),
    (None, 1e3, None, 0.05, "speed_out_of_range"),
    (None, 10.0, np.full(24, 0.01), 0.05, "invalid_curvature"),
    (None, 10.0, np.r_[np.full(24, 0.01), np.nan], 0.05, "invalid_curvature"),
    (None, 10.0, None, math.nan, "invalid_previous_steer"),
])
def test_bad_input_gives_status_and_holds_steering(sedan, controller_file, state, speed, kappa,
                                                   prev, status):
    ctl = make(sedan, controller_file)
    first = ctl.step(ZERO, 10.0, np.zeros(25), 0.05)  # a good tick: its command is remembered
    state = ZERO if state is None else np.array(state, dtype=float)
    kappa = np.zeros(25) if kappa is None else kappa
    res = ctl.step(state, speed, kappa, prev)
    assert res.status == status and not res.used_solution
    expected = first.steer if status == "invalid_previous_steer" else 0.05
    assert res.steer == pytest.approx(expected, abs=1e-15)
    assert math.isnan(res.objective) and res.predicted_outputs.shape == (0, 2)
    # and the controller keeps working afterwards
    assert ctl.step(ZERO, 10.0, np.zeros(25), res.steer).status == "solved"


def test_fallback_moves_a_held_command_back_inside_the_limits(sedan, controller_file):
    ctl = make(sedan, controller_file)
    limit = min(ctl.params.steer_angle_limit, sedan.max_steer_angle)
    res = ctl.step(np.array([np.nan] * 4), 10.0, np.zeros(25), 0.6)  # 0.6 rad: beyond the limit
    assert res.status == "invalid_state" and res.steer == pytest.approx(limit)


def test_corrupt_previous_steer_is_replaced_by_the_last_command(sedan, controller_file):
    ctl = make(sedan, controller_file)
    first = ctl.step(np.array([0.05, 0, 0, 0]), 10.0, np.zeros(25), 0.0)
    res = ctl.step(ZERO, 10.0, np.zeros(25), 2.0)  # 2 rad: no actuator gets there
    assert res.status == "invalid_previous_steer" and res.steer == pytest.approx(first.steer)


@pytest.mark.parametrize("state, speed, kappa, prev, status", [
    (["a", 0, 0, 0], 10.0, None, 0.0, "invalid_state"),
    ([[0, 0], [0]], 10.0, None, 0.0, "invalid_state"),
    ([0j, 0, 0, 0], 10.0, None, 0.0, "invalid_state"),
    (None, None, None, 0.0, "speed_out_of_range"),
    (None, "10", None, 0.0, "speed_out_of_range"),
    (None, 10.0, [[0.0]] * 3, 0.0, "invalid_curvature"),
    (None, 10.0, "flat", 0.0, "invalid_curvature"),
    (None, 10.0, None, "0.0", "invalid_previous_steer"),
    ([1e200, 0, 0, 0], 10.0, None, 0.0, "invalid_state"),  # finite, but overflows Y_free
])
def test_malformed_input_never_raises(sedan, controller_file, state, speed, kappa, prev, status):
    ctl = make(sedan, controller_file)
    state = ZERO if state is None else state
    kappa = np.zeros(25) if kappa is None else kappa
    res = ctl.step(state, speed, kappa, prev)
    assert res.status == status and not res.used_solution and math.isfinite(res.steer)


def test_integer_previous_steer_is_accepted(sedan, controller_file):
    res = make(sedan, controller_file).step(ZERO, 10.0, np.zeros(25), np.int64(0))
    assert res.status == "solved"


def test_large_initial_offset_is_recovered_within_a_few_ticks(sedan, controller_file):
    # 1.5 m off the path at 15 km/h: a cold-started QP needs ~1000 OSQP iterations, a warm one
    # ~200 while the rate limit saturates. With the default cap every tick must produce a
    # command, each moving the full rate limit (0.6 rad/s x 0.02 s) towards the path (an
    # earlier version held the steering for 9.6 s here); with a 400 cap, measured: ticks 0, 1
    # and then every other tick run out, since each capped iterate warm-starts the next tick.
    for cap, most_failures, steer_after in ((None, 0, -0.12), (400, 6, -0.048)):
        # measured with R = 1000 (the weight before the actuator model; R = 200 is the default)
        ctl = make(sedan, controller_file, weight_steer_increment=1000.0) if cap is None else make(
            sedan, controller_file, solver_max_iter=cap, weight_steer_increment=1000.0)
        x, steer, failures = np.array([1.5, 0, 0, 0]), 0.0, 0
        for _ in range(10):
            res = ctl.step(x, 15 / 3.6, np.zeros(25), steer)
            failures += not res.used_solution
            steer = res.steer
        assert failures <= most_failures, cap
        assert steer == pytest.approx(steer_after, abs=1e-6), cap


def test_solver_failure_falls_back(sedan, controller_file):
    # One OSQP iteration cannot converge: the status says so and the steering is held.
    ctl = make(sedan, controller_file, solver_max_iter=1)
    res = ctl.step(np.array([0.4, 0.1, 0.05, 0.0]), 10.0, np.full(25, 0.01), 0.02)
    assert res.status == "max_iter_reached" and not res.used_solution
    assert res.steer == pytest.approx(0.02)


def test_low_speed_uses_the_minimum_model_speed(sedan, controller_file):
    ctl = make(sedan, controller_file)
    res = ctl.step(np.array([0.2, 0, 0, 0]), 0.3, np.zeros(25), 0.0)
    assert res.status == "solved" and res.model_speed == pytest.approx(1.0)
    assert res.steer < 0.0


def test_relinearization_tolerance(sedan, controller_file):
    # before_solve: a step beyond the 1 % tolerance of the last build's speed builds first
    ctl = make(sedan, controller_file, relinearize="before_solve")
    speeds = [ctl.step(ZERO, v, np.zeros(25), 0.0).model_speed
              for v in (10.0, 10.05, 10.09, 10.2)]  # 1 % of 10 m/s = 0.1 m/s
    assert ctl.rebuilds == 2 and speeds == [10.0, 10.0, 10.0, 10.2]
    assert not ctl.relinearize()  # nothing left to build
    every = make(sedan, controller_file, relinearize="before_solve",
                 relinearize_speed_change=0.0)
    for v in (10.0, 10.0, 10.05):
        every.step(ZERO, v, np.zeros(25), 0.0)
    assert every.rebuilds == 2  # the same speed is never rebuilt, any change is


def test_after_command_solves_with_the_last_build_and_builds_in_relinearize(
        sedan, controller_file):
    # after_command (default): the step that crosses the tolerance uses the last build (10 m/s)
    # and leaves the build at its speed to relinearize(); the next step uses it
    ctl = make(sedan, controller_file)
    assert ctl.params.relinearize == "after_command"
    speeds = [ctl.step(ZERO, v, np.zeros(25), 0.0).model_speed for v in (10.0, 10.05, 10.2)]
    assert speeds == [10.0, 10.0, 10.0] and ctl.rebuilds == 1
    assert ctl.relinearize() and ctl.rebuilds == 2
    assert not ctl.relinearize()  # once
    assert ctl.step(ZERO, 10.25, np.zeros(25), 0.0).model_speed == 10.2  # within 1 % of 10.2
    # beyond MAX_DEFERRED_SPEED_CHANGE (10 %) of the build's speed: built before the solve
    assert ctl.step(ZERO, 11.3, np.zeros(25), 0.0).model_speed == 11.3
    assert ctl.rebuilds == 3 and not ctl.relinearize()
    # a step after one whose build was left, without relinearize() between: built first
    ctl.step(ZERO, 11.5, np.zeros(25), 0.0)
    assert ctl.step(ZERO, 11.5, np.zeros(25), 0.0).model_speed == 11.5 and ctl.rebuilds == 4
    # a retune drops the build left (the next step builds with the new weights)
    ctl.step(ZERO, 11.7, np.zeros(25), 0.0)
    ctl.retune(weight_steer_increment=300.0)
    assert not ctl.relinearize()
    assert ctl.step(ZERO, 11.7, np.zeros(25), 0.0).model_speed == 11.7 and ctl.rebuilds == 5


def _drive(ctl, speeds, kappa_of, call_relinearize):
    """Steer and model speed of a controller stepping through `speeds` with a previewed
    curvature, on a state that follows the commands (a fixed linear map, enough to couple the
    ticks); relinearize() after each step or never."""
    x, u, out = np.array([0.3, 0.0, 0.02, 0.0]), 0.0, []
    for k, v in enumerate(speeds):
        n = len(ctl.preview_arc_lengths(0.0, v))
        r = ctl.step(x, v, np.full(n, kappa_of(k)), u)
        if call_relinearize:
            ctl.relinearize()
        u = r.steer
        x = 0.98 * x + np.array([0.0, 0.0, 0.01, 0.0]) * u
        out.append((r.steer, r.model_speed, r.status))
    ctl.relinearize()  # the last step's build, if it left one
    return out, ctl.rebuilds


def test_relinearize_after_the_command_or_at_the_next_tick_gives_the_same_commands(
        sedan, controller_file):
    # The node calls relinearize() after each command, the in-process loops do not (the next
    # step builds first): the same commands bit for bit, through a speed ramp that crosses the
    # tolerance many times and a speed band change with its hysteresis (up and down).
    speeds = np.concatenate((np.linspace(5.0, 25.0, 200), np.linspace(25.0, 5.0, 200)))
    for params in (banded_params(controller_file), load_controller(controller_file, "vmpc")):
        a = _drive(PathTrackingController(sedan, params), speeds, lambda k: 0.01, True)
        b = _drive(PathTrackingController(sedan, params), speeds, lambda k: 0.01, False)
        assert a == b
        lagged = [m for (_, m, _), v in zip(a[0], speeds) if m != v]
        assert a[1] > 20 and len(lagged) > 100  # the ramp re-linearized, lagging the speed
        # the model's speed lags by at most the tolerance plus one tick's change (0.1 m/s)
        assert all(abs(m - v) <= 0.01 * m + 0.101 for (_, m, _), v in zip(a[0], speeds))


def _drive_actuated(ctl, speeds, call_relinearize):
    """As _drive, through the node's order of calls on a vehicle with a steering lag, a dead
    time and speed-dependent bounds: compensate_delays (an odometry 5 ms old), the preview (which
    may change the band between the two), step; every 7th tick a NaN curvature (a fallback
    before the model), a retune at tick 150."""
    x, u, out = np.array([-0.8, 0.0, 0.0, 0.0]), 0.0, []
    for k, v in enumerate(speeds):
        if k == 150:
            ctl.retune(weight_steer_increment=150.0)
        x0, ahead = ctl.compensate_delays(x, v, 0.01, u, 0.005, 0.0)
        n = len(ctl.preview_arc_lengths(v * ahead, v))
        kappa = np.full(n, math.nan if k % 7 == 6 else 0.01)
        r = ctl.step(x0, v, kappa, u)
        if call_relinearize:
            ctl.relinearize()
        u = r.steer
        x = 0.99 * x + np.array([0.0, 0.0, 0.02, 0.0]) * u
        out.append((r.steer, r.model_speed, r.status))
    return out


def test_the_same_commands_with_an_actuator_delays_fallbacks_and_a_retune(
        sedan_actuated, controller_file):
    # the vehicle file as shipped (steering lag, speed-dependent bounds, which the steering
    # reaches: 0.8 m off the path) with a dead time; the default controller's speed bands
    vehicle = dataclasses.replace(sedan_actuated, steer_dead_time=0.04)
    params = load_controller(controller_file)
    speeds = np.concatenate((np.linspace(12.0, 30.0, 250), np.linspace(30.0, 12.0, 250)))
    a = _drive_actuated(PathTrackingController(vehicle, params), speeds, True)
    b = _drive_actuated(PathTrackingController(vehicle, params), speeds, False)
    assert a == b
    statuses = {st for _, _, st in a}
    assert "invalid_curvature" in statuses and "solved" in statuses
    bound = [abs(st) >= 0.999 * vehicle.steer_bounds_at(v)[0] for (st, _, _), v in zip(a, speeds)]
    assert sum(bound) > 10  # the speed-dependent bound was reached on many ticks


def test_a_fallback_after_a_left_build_limits_as_if_relinearize_had_run(
        sedan_actuated, controller_file):
    # the steering at the 25 m/s bound, then a tick at 26 m/s (its build left), then a NaN
    # curvature: the fallback's hold is limited by the 26 m/s bounds with or without the call
    def run(call):
        ctl = PathTrackingController(sedan_actuated, load_controller(controller_file, "vmpc"))
        x, u, n = np.array([-3.0, 0.0, 0.0, 0.0]), 0.0, 25
        for v in [25.0] * 40 + [26.0]:
            u = ctl.step(x, v, np.zeros(n), u).steer
            if call:
                ctl.relinearize()
        r = ctl.step(x, 26.0, np.full(n, math.nan), u)
        assert r.status == "invalid_curvature"
        return u, r.steer
    with_call, without = run(True), run(False)
    assert with_call == without
    u, held = with_call
    angle, rate = sedan_actuated.steer_bounds_at(26.0)
    assert u > angle > 0.0                      # the 25 m/s command is beyond the 26 m/s bound
    assert held == pytest.approx(max(angle, u - rate * 0.02), abs=1e-12)  # moved back by rate


def test_a_left_build_that_fails_is_dropped_alike_with_or_without_relinearize(
        sedan, controller_file, monkeypatch):
    # the build at 10.5 m/s fails (only that speed): dropped by relinearize() or at the next
    # step's start alike; that step builds at its own speed
    def run(call):
        ctl = make(sedan, controller_file)
        at_speed = ctl.dynamics.at_speed

        def failing(v):
            if v == 10.5:
                raise np.linalg.LinAlgError("singular")
            return at_speed(v)
        monkeypatch.setattr(ctl.dynamics, "at_speed", failing)
        ctl.step(ZERO, 10.0, np.zeros(25), 0.0)
        ctl.step(ZERO, 10.5, np.zeros(25), 0.0)  # leaves the build at 10.5 m/s
        if call:
            assert not ctl.relinearize()
        r = ctl.step(ZERO, 10.6, np.zeros(25), 0.0)
        return r.status, r.model_speed, r.steer
    assert run(True) == run(False) == ("solved", 10.6, run(True)[2])


def test_a_failing_relinearize_never_raises_and_the_next_step_rebuilds(
        sedan, controller_file, monkeypatch):
    ctl = make(sedan, controller_file)
    ctl.step(ZERO, 10.0, np.zeros(25), 0.0)
    ctl.step(ZERO, 10.5, np.zeros(25), 0.0)  # leaves a build at 10.5 m/s
    monkeypatch.setattr(ctl.dynamics, "at_speed", lambda v: (_ for _ in ()).throw(
        np.linalg.LinAlgError("singular")))
    assert not ctl.relinearize()  # dropped, not raised
    r = ctl.step(ZERO, 10.5, np.zeros(25), 0.0)
    assert r.status == "solver_error" and not r.used_solution
    monkeypatch.undo()
    r = ctl.step(ZERO, 10.5, np.zeros(25), 0.0)
    assert r.used_solution and r.model_speed == 10.5


def test_retune_changes_the_solution_and_rejects_bad_values(sedan, controller_file):
    ctl = make(sedan, controller_file)
    x0 = np.array([0.02, 0, 0, 0])  # small enough that the rate limit is not active
    a = ctl.step(x0, 10.0, np.zeros(25), 0.0).steer
    ctl.retune(weight_steer_increment=20.0)  # 100x cheaper moves: a larger first move
    ctl.reset()
    b = ctl.step(x0, 10.0, np.zeros(25), 0.0).steer
    assert b < a < 0.0
    with pytest.raises(ValueError, match="weights.slack = -1.0 is out of range"):
        ctl.retune(weight_slack=-1.0)
    with pytest.raises(ValueError, match="limits.heading_error = 4.0 is out of range"):
        ctl.retune(heading_error_limit=4.0)
    with pytest.raises(ValueError, match="not a number"):
        ctl.retune(steer_rate_limit=True)
    with pytest.raises(ValueError, match="control_horizon cannot be changed"):
        ctl.retune(control_horizon=5)
    with pytest.raises(ValueError):  # one bad value: nothing changes
        ctl.retune(weight_lateral_error=1.0, weight_slack=-1.0)
    assert ctl.params.weight_steer_increment == 20.0
    assert ctl.params.weight_lateral_error == 100.0


def test_a_huge_rate_limit_cannot_lift_the_vehicle_rate_limit(sedan, controller_file):
    ctl = make(sedan, controller_file)
    ctl.retune(steer_rate_limit=10.0)
    res = ctl.step(np.array([1.0, 0, 0, 0]), 10.0, np.zeros(25), 0.0)
    assert abs(res.steer) <= sedan.max_steer_rate * 0.02 + 1e-12


@pytest.mark.parametrize("schedule", ["vmpc", "mpc", "mpc_long"])
def test_steady_cornering_on_the_model_itself_has_no_offset(sedan, controller_file, schedule):
    # Plant = the controller's own discrete model (exact ZOH at the control period) on a
    # constant curvature: with the steady-state heading reference the loop settles on the path
    # (e_y -> 0) at the model's steady-state steer and heading (Rajamani eqs. 3.12-3.13).
    from vmpc_ros.core.schedule import Step
    ctl = make(sedan, controller_file, schedule)
    speed, kappa = 13.9, 1 / 80
    d = discretize(ctl.dynamics.at_speed(speed), Step(0.02, "zoh"))
    x, u = np.zeros(4), 0.0
    for _ in range(1000):
        u = ctl.step(x, speed, np.full(ctl.schedule.num_steps, kappa), u).steer
        x = d.A @ x + d.B1 * u + d.W_per_curvature * kappa
    m, lf, lr, L = sedan.mass, sedan.cg_to_front_axle, sedan.cg_to_rear_axle, sedan.wheelbase
    kv = lr * m / (2 * sedan.cornering_stiffness_front * L) - lf * m / (
        2 * sedan.cornering_stiffness_rear * L)
    assert abs(x[0]) < 1e-5
    assert u == pytest.approx(L * kappa + kv * speed**2 * kappa, rel=1e-4)
    assert x[2] == pytest.approx(ctl.dynamics.steady_state_heading_error(speed) * kappa, rel=1e-4)


def test_per_time_weighting_scales_q_by_step_length(sedan, controller_file):
    # weights.outputs = per_time: Q of each point times dt_j / control_period (VMPC: 12 points
    # x 1, 13 points x 5); per_point (eq. 23 as printed) leaves every point at Q
    ctl = make(sedan, controller_file, output_weighting="per_time")
    q = ctl.qp._q_out.reshape(-1, 2)
    np.testing.assert_allclose(q[:12], [[100.0, 100.0]] * 12)
    np.testing.assert_allclose(q[12:], [[500.0, 500.0]] * 13)
    plain = make(sedan, controller_file).qp._q_out.reshape(-1, 2)
    np.testing.assert_allclose(plain, [[100.0, 100.0]] * 25)


@pytest.mark.parametrize("weighting", ["per_point", "per_time"])
def test_moves_into_the_long_section_steer_into_a_curve_ahead(sedan, controller_file, weighting):
    # A left curve ramping up over the horizon (kappa 0 -> 0.004 1/m over 1.54 s) at 15 m/s.
    # With Table 2's N_c = 10 every move lies in the first 0.2 s and the last one is held for
    # 1.34 s: the optimum then starts with a small right (negative) steer, measured -1.5 mrad,
    # the late curve entry seen in the evaluation. With N_c = 16, moves reach four FOH steps
    # into the long section and the first command already steers left.
    # (measured with R = 1000, the weight before the actuator model)
    ctl = make(sedan, controller_file, control_horizon=16, output_weighting=weighting,
               weight_steer_increment=1000.0)
    kappa = np.interp(ctl.schedule.start_times, [0.0, 1.54], [0.0, 0.004])
    assert ctl.step(ZERO, 15.0, kappa, 0.0).steer > 0.0
    table_2 = make(sedan, controller_file, output_weighting=weighting,
                   weight_steer_increment=1000.0)
    assert table_2.step(ZERO, 15.0, kappa, 0.0).steer < 0.0


def test_predict_error_state_is_one_exact_zoh_step(sedan, controller_file):
    # reference: solve_ivp of eq. (11) over the delay with the steering held
    from scipy.integrate import solve_ivp
    ctl = make(sedan, controller_file)
    x0, speed, kappa, steer, delay = np.array([0.1, 0.2, 0.01, -0.02]), 12.0, 0.01, 0.03, 0.045
    model = ctl.dynamics.at_speed(speed)
    ref = solve_ivp(lambda t, x: model.A @ x + model.B * steer + model.w_per_curvature * kappa,
                    (0.0, delay), x0, rtol=1e-12, atol=1e-14).y[:, -1]
    np.testing.assert_allclose(ctl.predict_error_state(x0, speed, kappa, steer, delay), ref,
                               rtol=1e-9, atol=1e-12)
    for bad in (dict(delay=0.0), dict(delay=math.nan), dict(speed=math.nan), dict(steer=math.inf)):
        args = dict(speed=speed, curvature=kappa, steer=steer, delay=delay) | bad
        np.testing.assert_array_equal(ctl.predict_error_state(x0, **args), x0)


def banded_params(controller_file, edge=10.0):
    """mpc's schedule (N_c 12) up to `edge` m/s, vmpc's (N_c 16) above."""
    from vmpc_ros.core.params import SpeedBand
    base = load_controller(controller_file, "vmpc")
    short = load_controller(controller_file, "mpc").schedule
    return dataclasses.replace(base, speed_bands=(SpeedBand(edge, short, 12),
                                                  SpeedBand(base.max_speed, base.schedule, 16)))


def test_speed_scheduled_controller_uses_the_band_of_the_speed(sedan, controller_file):
    params = banded_params(controller_file)
    ctl = PathTrackingController(sedan, params)
    mpc = load_controller(controller_file, "mpc").schedule
    vmpc = load_controller(controller_file, "vmpc").schedule
    assert ctl.schedule == mpc
    ctl.preview_arc_lengths(0.0, 20.0)
    assert ctl.schedule == vmpc
    r = ctl.step(np.zeros(4), 20.0, np.full(vmpc.num_steps, 0.01), 0.0)
    assert r.used_solution and r.predicted_steer.shape == (16,)
    # hysteresis (3 %): 9.8 m/s stays in the upper band, 9.6 m/s goes down
    ctl.preview_arc_lengths(0.0, 9.8)
    assert ctl.schedule == vmpc
    ctl.preview_arc_lengths(0.0, 9.6)
    assert ctl.schedule == mpc
    r = ctl.step(np.zeros(4), 9.6, np.full(mpc.num_steps, 0.01), r.steer)
    assert r.used_solution and r.predicted_steer.shape == (12,)
    # the same band's solution equals a controller built with that schedule alone
    alone = PathTrackingController(sedan, dataclasses.replace(
        load_controller(controller_file, "mpc"), control_horizon=12))
    x0 = np.array([0.1, 0.0, 0.01, 0.0])
    a = PathTrackingController(sedan, params).step(x0, 5.0, np.zeros(mpc.num_steps), 0.0)
    b = alone.step(x0, 5.0, np.zeros(mpc.num_steps), 0.0)
    assert a.steer == pytest.approx(b.steer, abs=1e-9)


def test_each_bands_qp_is_bounded_at_the_speed_of_its_own_build(sedan, controller_file):
    """Bands up to 5 m/s and above: the upper band built at 10 m/s (the sedan's angle bound
    there 0.2436 rad, VehicleParams.steer_bounds_at: (L / v^2 + K_us) a_lat,max), the lower one
    at 4.5 m/s, the upper one again at 5.3 m/s, where the bounds are the static caps (0.5236 rad,
    0.6 rad/s) as at 4.5 m/s: the upper band's QP takes them too, not its 10 m/s ones (the bounds
    of the build before, the lower band's, are the same, which must not hide that). Reference:
    steer_bounds_at at each speed, and the increments the rate bound times each move's step.
    With 1.5 m of lateral error the plan then steers beyond 0.2436 rad."""
    # the vehicle file's bounds (9 m/s^2, 50 m/s^3), without its steering actuator
    sedan = dataclasses.replace(sedan, max_lateral_accel=9.0, max_lateral_jerk=50.0)
    ctl = PathTrackingController(sedan, banded_params(controller_file, edge=5.0))
    assert sedan.steer_bounds_at(10.0)[0] == pytest.approx(0.24358, abs=1e-5)
    steer = 0.0
    for speed, band in ((10.0, 1), (4.5, 0), (5.3, 1)):
        n = len(ctl.preview_arc_lengths(0.0, speed))
        r = ctl.step(ZERO, speed, np.zeros(n), steer)
        angle, rate = sedan.steer_bounds_at(speed)
        assert r.used_solution and ctl._band == band
        assert ctl.qp.limits.steer_angle == angle
        np.testing.assert_allclose(ctl.qp.limits.increment, rate * ctl._move_dts, rtol=1e-12)
        steer = r.steer
    assert angle == sedan.max_steer_angle and rate == sedan.max_steer_rate
    n = len(ctl.preview_arc_lengths(0.0, 5.3))
    r = ctl.step(np.array([-1.5, 0.0, 0.0, 0.0]), 5.3, np.full(n, 0.05), 0.2)
    assert r.used_solution and r.predicted_steer.max() > 0.3


def test_a_band_taken_up_again_without_a_build_clamps_at_its_own_bounds(sedan,
                                                                         controller_file):
    """Bands up to 8 m/s and above, the sedan with the vehicle file's bounds: 7.7 m/s (lower
    band, built: angle bound 0.4104 rad), 8.3 m/s (upper band, built: 0.3533 rad), 7.7 m/s again
    (the lower band's matrices reused, no build). 1.5 m of lateral error from 0.39 rad asks for
    more: the command is 0.39 + the rate limit's 0.6 rad/s x 0.02 s = 0.402 rad, within the
    lower band's 0.4104 rad (closed form; the clamp at the upper band's bound gave 0.378, the
    bound relaxed to what the rate limit reaches from 0.39 rad)."""
    sedan = dataclasses.replace(sedan, max_lateral_accel=9.0, max_lateral_jerk=50.0)
    ctl = PathTrackingController(sedan, banded_params(controller_file, edge=8.0))
    x0 = np.array([-1.5, 0.0, 0.0, 0.0])
    for speed in (7.7, 8.3, 7.7):
        n = len(ctl.preview_arc_lengths(0.0, speed))
        rebuilds = ctl.rebuilds
        r = ctl.step(x0, speed, np.full(n, 0.1), 0.39)
        assert r.used_solution
    assert ctl.rebuilds == rebuilds and ctl._band == 0            # no build: reused
    assert sedan.steer_bounds_at(7.7)[0] == pytest.approx(0.41043, abs=1e-5)
    assert r.steer == pytest.approx(0.39 + 0.6 * 0.02, abs=1e-6)  # OSQP: eps 1e-5 of 0.012


def test_a_band_with_its_own_weights_solves_as_a_controller_with_those_weights(
        sedan, controller_file):
    # Reference: the same band's schedule alone, with the band's weights as the global ones
    # (independently built controllers; the QP solutions must agree to the solver tolerance).
    from vmpc_ros.core.params import SpeedBand
    params = banded_params(controller_file)
    low, high = params.speed_bands
    params = dataclasses.replace(params, speed_bands=(
        low, SpeedBand(high.up_to, high.schedule, high.control_horizon,
                       (("weight_steer_increment", 20.0), ("weight_lateral_error", 400.0)))))
    vmpc = load_controller(controller_file, "vmpc")
    mpc = dataclasses.replace(load_controller(controller_file, "mpc"), control_horizon=12)
    x0 = np.array([0.001, 0.0, 0.0, 0.0])  # small: the rate limit (0.012 rad a tick) is not hit

    def steer(p, speed, **retune):
        ctl = PathTrackingController(sedan, p)
        if retune:
            ctl.retune(**retune)
        n = len(ctl.preview_arc_lengths(0.0, speed))
        r = ctl.step(x0, speed, np.zeros(n), 0.0)
        assert r.used_solution and abs(r.steer) < 0.9 * 0.012
        return r.steer

    own = dataclasses.replace(vmpc, control_horizon=16, weight_steer_increment=20.0,
                              weight_lateral_error=400.0)
    assert steer(params, 20.0) == pytest.approx(steer(own, 20.0), abs=1e-9)
    assert steer(params, 5.0) == pytest.approx(steer(mpc, 5.0), abs=1e-9)  # the global ones
    # cheaper moves and a heavier e_y: a clearly larger first move than the global weights give
    global_high = dataclasses.replace(vmpc, control_horizon=16)
    assert steer(params, 20.0) < 2 * steer(global_high, 20.0) < 0.0
    # a retune changes the global weights: the band without its own R follows, the band with
    # its own R keeps it (its own e_y weight as well; a retuned q_phi reaches both)
    change = dict(weight_steer_increment=5000.0, weight_heading_error=300.0)
    assert steer(params, 5.0, **change) == pytest.approx(
        steer(dataclasses.replace(mpc, **change), 5.0), abs=1e-9)
    assert steer(params, 20.0, **change) == pytest.approx(
        steer(dataclasses.replace(own, weight_heading_error=300.0), 20.0), abs=1e-9)


def test_speed_dependent_bounds_hold_in_every_command(sedan_actuated, controller_file):
    # 100 km/h: |delta| <= (L / v^2 + K_us) 9 m/s^2 = 0.032 rad, rate <= 0.178 rad/s, however
    # far off the path the vehicle is
    ctl = PathTrackingController(sedan_actuated, load_controller(controller_file))
    speed = 100 / 3.6
    angle, rate = sedan_actuated.steer_bounds_at(speed)
    u, n = 0.0, len(ctl.preview_arc_lengths(0.0, speed))  # the horizon of the speed's band
    for _ in range(60):
        r = ctl.step(np.array([-1.5, 0.0, 0.0, 0.0]), speed, np.zeros(n), u)
        assert abs(r.steer) <= angle + 1e-12
        assert abs(r.steer - u) <= rate * 0.02 + 1e-12
        u = r.steer
    assert u == pytest.approx(angle, rel=1e-6)  # it saturates at the speed's bound
    # the speed rises: the bound tightens; a command beyond it comes back at the rate limit and
    # the QP stays feasible
    faster = 120 / 3.6
    angle2, rate2 = sedan_actuated.steer_bounds_at(faster)
    assert len(ctl.preview_arc_lengths(0.0, faster)) == n
    r = ctl.step(np.array([-1.5, 0.0, 0.0, 0.0]), faster, np.zeros(n), u)
    assert r.used_solution and abs(u) - rate2 * 0.02 - 1e-12 <= abs(r.steer) <= abs(u)
    assert angle2 < angle


def test_step_status_is_a_str_enum_with_the_documented_values(sedan, controller_file):
    import json

    from vmpc_ros.core.status import StepStatus
    # the values core/status.py and core/controller.py document (diagnostics and traces carry
    # them as text)
    assert [s.value for s in StepStatus] == [
        "solved", "solved_inaccurate", "invalid_state", "speed_out_of_range", "invalid_curvature",
        "invalid_previous_steer", "primal_infeasible", "dual_infeasible", "max_iter_reached",
        "time_limit_reached", "non_convex", "interrupted", "unsolved", "unknown", "solver_error"]
    ctl = make(sedan, controller_file)
    res = ctl.step(ZERO, 10.0, np.zeros(25), 0.0)
    assert res.status is StepStatus.SOLVED and res.status.solution_used
    assert f"holding steering: {res.status}" == "holding steering: solved"
    assert json.dumps({"status": res.status}) == '{"status": "solved"}'
    bad = ctl.step(np.full(4, np.nan), 10.0, np.zeros(25), 0.0)
    assert bad.status is StepStatus.INVALID_STATE and not bad.status.solution_used
