"""CommandLoop, the controller node's per-tick logic, without ROS: watchdogs, latches, path
refusal, speed ramps, the lateral acceleration cap and the delay compensation.

Reference values: the loop's default settings (= config/vmpc_controller.yaml's): odom_timeout
0.2 s, max_accel 1.5 m/s^2 and max_decel 3 m/s^2 per 0.02 s tick (0.03 / 0.06 m/s per tick),
max_lateral_accel 3 m/s^2, max_lateral_error 2 m; config/controller.yaml: max_speed 45 m/s.
"""

import dataclasses
import math

import numpy as np
import pytest

from conftest import table_1_sedan
from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.path import ReferencePath
from vmpc_ros.loop.command_loop import (
    CommandLoop,
    LoopSettings,
    OdomSample,
    PathRefused,
    load_configs,
    loop_from_parameters,
    odom_sample,
)

MS = 1_000_000
T0 = 100 * 1_000_000_000   # ns


def straight(length=300.0):
    x = np.linspace(0.0, length, int(length) + 1)
    return ReferencePath.from_points(x, np.zeros_like(x))


def circle(radius=20.0):
    a = np.linspace(0.0, math.pi, 200)
    return ReferencePath.from_points(radius * np.sin(a), radius * (1 - np.cos(a)))


def make_loop(**settings):
    vehicle, params = load_configs("", "", "vmpc")
    return CommandLoop(vehicle, params, LoopSettings().replace(**settings))


def give_path(loop, path, stamp=1, speed=10.0, frame="map"):
    return loop.set_path(stamp, frame, path.x, path.y, path.curvature,
                         np.full(len(path.x), speed))


def odom_at(path, s, stamp_ns, offset=0.0, v=10.0):
    x, y, h = (float(np.interp(s, path.s, a)) for a in (path.x, path.y, path.heading))
    return OdomSample(stamp_ns, x - offset * math.sin(h), y + offset * math.cos(h), h, v, 0.0,
                      v * float(np.interp(s, path.s, path.curvature)))


def test_without_path_or_odometry_it_stands_still_then_stops_a_moving_vehicle():
    loop = make_loop()
    r = loop.tick(T0, None)
    assert (r.speed, r.steer, r.stop_reason) == (0.0, 0.0, "no path")
    # odometry of a vehicle at 10 m/s but no path: taken over at 10 m/s, ramped down
    path = straight()
    speeds = [loop.tick(T0 + k * 20 * MS, odom_at(path, 5.0, T0 + k * 20 * MS)).speed
              for k in range(1, 4)]
    assert np.diff([10.0] + speeds) == pytest.approx([-0.06] * 3, abs=1e-12)


def test_stale_future_and_wall_clock_watchdogs_stop_with_the_steering_held():
    loop = make_loop()
    path = straight()
    give_path(loop, path)
    r = loop.tick(T0, odom_at(path, 10.0, T0, offset=0.3))
    assert r.stop_reason == "" and r.step.used_solution and r.steer < 0.0
    steer = r.steer
    old = odom_at(path, 10.0, T0)          # stamp T0, now 0.22 s later: beyond 0.2 s
    r = loop.tick(T0 + 220 * MS, old)
    assert r.stop_reason.startswith("odometry 0.220 s old") and r.steer == steer
    assert r.speed == pytest.approx(10.0 - 0.06, abs=1e-12) and r.step is None
    r = loop.tick(T0 + 240 * MS, odom_at(path, 10.0, T0 + 240 * MS + 300 * MS))
    assert "in the future" in r.stop_reason
    r = loop.tick(T0 + 260 * MS, odom_at(path, 10.0, T0 + 250 * MS), odom_received_age=0.21)
    assert r.stop_reason.startswith("no odometry received for 0.210 s")
    # fresh odometry again: tracking resumes
    r = loop.tick(T0 + 280 * MS, odom_at(path, 10.0, T0 + 270 * MS), odom_received_age=0.01)
    assert r.stop_reason == "" and r.step is not None


def test_a_tracking_error_beyond_the_bound_latches_until_a_new_path():
    loop = make_loop()
    path = straight()
    give_path(loop, path, stamp=5)
    r = loop.tick(T0, odom_at(path, 10.0, T0, offset=2.5))   # beyond 2 m
    assert r.latched and "beyond the bound" in r.latched and r.stop_reason == r.latched
    assert give_path(loop, path, stamp=5) is False            # a republish: still latched
    r = loop.tick(T0 + 20 * MS, odom_at(path, 10.0, T0 + 20 * MS))
    assert r.latched is not None
    assert give_path(loop, path, stamp=6) is True             # a new path releases it
    r = loop.tick(T0 + 40 * MS, odom_at(path, 10.0, T0 + 40 * MS))
    assert r.latched is None and r.stop_reason == ""


def test_consecutive_qp_failures_latch_a_stop():
    # OSQP allowed one iteration cannot converge on a 0.5 m offset: max_iter_reached each tick
    vehicle, params = load_configs("", "", "vmpc")
    params = dataclasses.replace(params, solver_max_iter=1, solver_check_termination=1)
    loop = CommandLoop(vehicle, params, LoopSettings().replace(max_qp_failures=3))
    path = straight()
    give_path(loop, path)
    results = [loop.tick(T0 + k * 20 * MS, odom_at(path, 10.0, T0 + k * 20 * MS, offset=0.5))
               for k in range(3)]
    assert [r.step.status for r in results] == ["max_iter_reached"] * 3
    assert [r.latched for r in results[:2]] == [None, None]
    assert results[2].latched == "3 consecutive QP failures (max_iter_reached)"
    r = loop.tick(T0 + 60 * MS, odom_at(path, 10.0, T0 + 60 * MS))
    assert r.stop_reason == results[2].latched and r.step is None


def test_speed_ramps_up_at_max_accel_and_respects_the_lateral_acceleration_cap():
    loop = make_loop()
    path = straight()
    give_path(loop, path, speed=10.0)
    speeds = [loop.tick(T0 + k * 20 * MS, odom_at(path, 10.0 + 0.1 * k, T0 + k * 20 * MS,
                                                  v=5.0)).speed for k in range(5)]
    assert np.diff([5.0] + speeds) == pytest.approx([0.03] * 5, abs=1e-12)
    # a 20 m circle: v <= sqrt(3 / 0.05) = 7.746 m/s although the profile says 10
    loop = make_loop()
    bend = circle(20.0)
    give_path(loop, bend, speed=10.0)
    v_cap = math.sqrt(3.0 / (1 / 20.0))
    speeds = [loop.tick(T0 + k * 20 * MS, odom_at(bend, 5.0, T0 + k * 20 * MS, v=v_cap + 0.1))
              .speed for k in range(4)]
    assert speeds[0] == pytest.approx(v_cap + 0.1 - 0.06, abs=1e-12)
    assert speeds[-1] == pytest.approx(v_cap, rel=2e-3)


def test_delay_compensation_predicts_over_the_odometry_age_plus_the_actuation_delay():
    # a vehicle without a steering actuator model: one ZOH step with the steering held
    # (test_actuator.py covers the vehicle file's actuator)
    loop = make_loop(actuation_delay=0.05)
    reference = make_loop()
    for lp in (loop, reference):
        lp.controller = PathTrackingController(table_1_sedan(), lp.controller.params)
    path = straight()
    give_path(loop, path)
    # 0.3 m left, heading 0.05 rad to the left: e_y' = 10 sin(0.05) = 0.5 m/s
    odom = OdomSample(T0, 10.0, 0.3, 0.05, 10.0, 0.0, 0.0)
    r = loop.tick(T0 + 80 * MS, odom)                 # odometry 0.08 s old
    # the same step by hand on a fresh controller: x0 predicted over 0.08 + 0.05 s
    delay = r.odom_age + 0.05
    assert delay == pytest.approx(0.13, abs=1e-12)
    x0 = reference.controller.predict_error_state(r.error.state_vector(), 10.0, 0.0, 0.0, delay)
    # e_y moves on by about e_y' x 0.13 s = 0.065 m (the tires turn the car a little meanwhile)
    assert x0[0] == pytest.approx(0.3 + 10.0 * math.sin(0.05) * 0.13, abs=0.01)
    kappa = path.curvature_at(reference.controller.preview_arc_lengths(r.error.s + 10.0 * delay,
                                                                        10.0))
    expected = reference.controller.step(x0, 10.0, kappa, 0.0)
    # the loop's ZOH step comes from the propagator (vmpc_ros.core.propagation), the reference's
    # from discretize's matrix exponential: the same step to rounding (1e-16 relative here,
    # test_propagation.py bounds it by 1e-12), which moves the steering by ~1e-15 rad
    assert r.steer == pytest.approx(expected.steer, abs=1e-12)
    off = make_loop(delay_compensation=False)
    give_path(off, path)
    assert off.tick(T0 + 80 * MS, odom).steer != r.steer


def test_a_bad_path_is_refused_and_the_previous_one_kept():
    loop = make_loop()
    path = straight()
    give_path(loop, path, stamp=1)
    with pytest.raises(PathRefused, match="frame is 'odom'"):
        give_path(loop, path, stamp=2, frame="odom")
    with pytest.raises(PathRefused, match="above the controller's max_speed 45"):
        give_path(loop, path, stamp=3, speed=50.0)
    with pytest.raises(PathRefused, match="poses, its profile"):
        loop.set_path(4, "map", path.x, path.y, path.curvature[:-1], np.full(len(path.x), 5.0))
    assert loop.path is not None and loop.path_stamp_ns == 1


def test_two_loops_fed_the_same_inputs_give_identical_commands():
    """The basis of vmpc-rerun: the loop is deterministic (QP warm start included)."""
    from vmpc_ros.sim.scenarios import built_in
    road = built_in("double_lane").path
    loops = [make_loop(), make_loop()]
    out = []
    for loop in loops:
        give_path(loop, road, speed=12.0)
        out.append([loop.tick(T0 + k * 20 * MS,
                              odom_at(road, 12.0 * 0.02 * k, T0 + k * 20 * MS - 7 * MS,
                                      offset=0.1 * math.sin(k / 10)))
                    for k in range(150)])
    assert [(r.steer, r.speed) for r in out[0]] == [(r.steer, r.speed) for r in out[1]]
    assert max(abs(r.steer) for r in out[0]) > 0.01


def test_parameters_and_corrupt_odometry():
    loop = loop_from_parameters({"schedule": "mpc", "weight_steer_increment": 5000.0,
                                 "max_decel": 2.0, "use_sim_time": True})
    assert loop.controller.params.weight_steer_increment == 5000.0
    assert loop.settings.max_decel == 2.0 and loop.controller.schedule.num_steps == 25
    with pytest.raises(ValueError, match="max_decel = 20.0 is out of range"):
        loop.update_settings(max_decel=20.0)
    assert odom_sample(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0) is None  # zero quaternion
    assert odom_sample(1, math.nan, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0) is None
    s = odom_sample(7, 1.0, 2.0, 0.0, 0.0, math.sin(0.25), math.cos(0.25), 3.0, 0.1, 0.2)
    assert s.yaw == pytest.approx(0.5, abs=1e-15) and s.stamp_ns == 7


def test_odometry_beyond_the_maps_bound_is_refused_by_name_without_overflow():
    """An odometry position beyond +-MAX_ABS_COORDINATE (1e8 m, where no path can be: the path
    checks' bound; e.g. a unit error or a corrupt fix, finite so odom_sample takes it) is refused
    like no odometry, by name, before the projection squares it (1e200 m overflowed there: a
    numpy RuntimeWarning, now an error here); a take-over waits for usable odometry, which is
    then tracked as always. A position at the bound is usable (the path checks' <=)."""
    import warnings

    from vmpc_ros.core.path import MAX_ABS_COORDINATE
    loop = make_loop()
    path = straight()
    give_path(loop, path)
    o = odom_at(path, 10.0, T0, offset=0.2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for x, y in ((1e200, o.y), (o.x, -1.5e8), (math.nextafter(MAX_ABS_COORDINATE, math.inf),
                                                   0.0)):
            far = dataclasses.replace(o, x=x, y=y)
            r = loop.tick(T0, far)
            assert (r.speed, r.steer, r.step, r.error) == (0.0, 0.0, None, None)
            assert not r.speed_command_set
            assert r.stop_reason == (f"odometry not usable: position x={x:.6g} m, y={y:.6g} m "
                                     "beyond +-1e+08 m (a path's coordinates are within it)")
    r = loop.tick(T0 + 20 * MS, dataclasses.replace(o, stamp_ns=T0 + 20 * MS))
    assert r.stop_reason == "" and r.step is not None and r.steer < 0.0
    assert r.error.s == pytest.approx(10.0, abs=1e-9) and r.speed_command_set
    # on the straight path's line, 1e8 m out: past its end (a stop by the path, not the bound)
    other = make_loop()
    give_path(other, path)
    at_bound = other.tick(T0, dataclasses.replace(o, x=MAX_ABS_COORDINATE, y=0.0))
    assert at_bound.stop_reason == "end of path"


def test_odometry_beyond_the_standard_deviation_limits_is_refused_like_no_odometry():
    """max_odom_position_std / max_odom_velocity_std (defaults 0.1 m, 0.2 m/s): odometry whose
    covariance says it is not usable (localization_bridge's encoding with odom_trigger imu: 1e6
    variances without an estimate, the filter's own v_x variance before it converged) gives the
    command of no odometry: a stand-still until the first usable one, then a take-over at its
    speed, and a controlled stop (speed ramped down at max_decel, steering held) when it becomes
    unusable again."""
    loop = make_loop()
    path = straight()
    give_path(loop, path)
    cov_unknown = np.diag(np.full(6, 1e6)).reshape(36)
    unestimated = odom_sample(T0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0,
                              cov_unknown, cov_unknown)
    assert unestimated.position_std == pytest.approx(1000.0)
    r = loop.tick(T0, unestimated)
    assert (r.speed, r.steer, r.step) == (0.0, 0.0, None) and not r.speed_command_set
    assert r.stop_reason.startswith("odometry not usable: position std 1e+03 m")
    # converging speed: the filter's v_x std 0.3 m/s > 0.2: still a stand-still
    pose_cov = np.diag([1e-4, 1e-4, 1e6, 1e6, 1e6, 1e-5]).reshape(36)
    twist = np.diag([0.3 ** 2, 0.3 ** 2, 1e6, 1e6, 1e6, 1e-4]).reshape(36)
    o = odom_at(path, 10.0, T0 + 20 * MS, offset=0.2)
    slow = odom_sample(o.stamp_ns, o.x, o.y, 0.0, 0.0, 0.0, 1.0, 10.0, 0.0, 0.0, pose_cov, twist)
    assert slow.velocity_std == pytest.approx(0.3)
    r = loop.tick(T0 + 20 * MS, slow)
    assert r.speed == 0.0 and "speed std 0.3 m/s" in r.stop_reason and not r.speed_command_set
    # within the limits: taken over at its speed, tracking (steers towards the path)
    twist_ok = np.diag([0.15 ** 2, 0.15 ** 2, 1e6, 1e6, 1e6, 1e-4]).reshape(36)
    ok = odom_sample(o.stamp_ns + 20 * MS, o.x, o.y, 0.0, 0.0, 0.0, 1.0, 10.0, 0.0, 0.0, pose_cov,
                     twist_ok)
    r = loop.tick(T0 + 40 * MS, ok)
    assert r.stop_reason == "" and r.step is not None and r.steer < 0.0
    assert r.speed == pytest.approx(10.0, abs=0.03 + 1e-12)
    steer, speed = r.steer, r.speed
    # lost (pose variances 1e6): a controlled stop, steering held
    lost = odom_sample(o.stamp_ns + 40 * MS, o.x, o.y, 0.0, 0.0, 0.0, 1.0, 10.0, 0.0, 0.0,
                       cov_unknown, twist_ok)
    r = loop.tick(T0 + 60 * MS, lost)
    assert "position std" in r.stop_reason and r.steer == steer and r.step is None
    assert r.speed == pytest.approx(speed - 0.06, abs=1e-12)
    # a non-finite or negative variance is unknown: refused
    nan_cov = np.array(pose_cov)
    nan_cov[7] = math.nan
    bad = odom_sample(T0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, nan_cov, twist_ok)
    assert bad.position_std == math.inf
    neg = np.array(twist_ok)
    neg[0] = -1.0
    assert odom_sample(T0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, pose_cov,
                       neg).velocity_std == math.inf
    # without covariances (ground truth, older callers): standard deviations 0, always usable
    assert odom_sample(T0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0).position_std == 0.0
    with pytest.raises(ValueError, match="max_odom_velocity_std"):
        LoopSettings().replace(max_odom_velocity_std=0.0)


@pytest.mark.parametrize("v", [60.0, 1e6, math.inf])
def test_an_implausible_first_odometry_speed_is_refused_and_sets_no_speed(v):
    """A first odometry faster than max_speed (45 m/s) is a glitch: it stops with the reason
    and the command stays 0 (it took 59.94 m/s from v = 60 m/s)."""
    loop = make_loop()
    path = straight()
    give_path(loop, path, speed=8.0)
    for k in range(3):
        r = loop.tick(T0 + k * 20 * MS, odom_at(path, 10.0, T0 + k * 20 * MS, v=v))
        assert r.speed == 0.0 and not r.speed_command_set and r.step is None
        assert "is implausible (beyond max_speed 45 m/s)" in r.stop_reason
    # a plausible one afterwards is taken over
    r = loop.tick(T0 + 60 * MS, odom_at(path, 10.0, T0 + 60 * MS, v=7.0))
    assert r.stop_reason == "" and r.speed == pytest.approx(7.0 + 0.03, abs=1e-12)


def test_the_take_over_speed_and_every_command_are_bounded_by_the_path_top_speed():
    """30 m/s is a plausible speed (< 45 m/s) but the path's profile tops out at 8 m/s: the
    take-over command is 8 m/s, not 29.94; a new path with a lower top speed cuts it again."""
    loop = make_loop()
    path = straight()
    give_path(loop, path, speed=8.0)
    speeds = [loop.tick(T0 + k * 20 * MS, odom_at(path, 10.0, T0 + k * 20 * MS, v=30.0)).speed
              for k in range(3)]
    assert speeds == pytest.approx([8.0] * 3, abs=1e-12)
    give_path(loop, path, stamp=2, speed=5.0)
    r = loop.tick(T0 + 60 * MS, odom_at(path, 10.0, T0 + 60 * MS, v=8.0))
    assert r.speed == pytest.approx(5.0, abs=1e-12)
    # without a path the bound is max_speed (45 m/s), and the command ramps down from there
    loop = make_loop()
    r = loop.tick(T0, odom_at(path, 10.0, T0, v=44.0))
    assert r.stop_reason == "no path" and r.speed == pytest.approx(44.0 - 0.06, abs=1e-12)


def test_a_reversing_vehicle_is_stopped_with_the_reason():
    """-5 m/s (backwards) was tracked with the command rising; small negative noise at a
    standstill (above MIN_ODOM_SPEED = -1 m/s) is not a reason to stop."""
    loop = make_loop()
    path = straight()
    give_path(loop, path, speed=8.0)
    r = loop.tick(T0, odom_at(path, 10.0, T0, v=5.0))
    assert r.stop_reason == "" and r.speed == pytest.approx(5.03, abs=1e-12)
    results = [loop.tick(T0 + k * 20 * MS, odom_at(path, 10.0, T0 + k * 20 * MS, v=-5.0))
               for k in range(1, 4)]
    assert all(r.stop_reason == "odometry speed -5.00 m/s: the vehicle rolls backwards"
               for r in results)
    assert [r.speed for r in results] == pytest.approx([5.03 - 0.06 * k for k in (1, 2, 3)],
                                                       abs=1e-12)
    assert all(r.steer == results[0].steer for r in results)   # steering held
    fresh = make_loop()
    give_path(fresh, path, speed=8.0)
    r = fresh.tick(T0, odom_at(path, 10.0, T0, v=-0.3))
    assert r.stop_reason == "" and r.speed == pytest.approx(0.03, abs=1e-12)


@pytest.mark.parametrize("index, axis", [(-1, "x"), (0, "y"), (150, "x")])
def test_a_path_with_non_physical_coordinates_is_refused_at_arrival(index, axis):
    """A coordinate of 1e300 m was accepted (the car then stopped with a WARN): refused with
    the point and the bound (1e8 m), the previous path kept."""
    loop = make_loop()
    path = straight()
    give_path(loop, path, stamp=1)
    x, y = path.x.copy(), path.y.copy()
    (x if axis == "x" else y)[index] = 1e300
    with pytest.raises(PathRefused, match=r"is not a physical map coordinate.*<= 1e\+08 m"):
        loop.set_path(2, "map", x, y, path.curvature, np.full(len(x), 8.0))
    assert loop.path_stamp_ns == 1 and loop.path.length == pytest.approx(300.0)
    # a path far from the origin but on Earth (UTM-like, 5e6 m) is taken
    assert loop.set_path(3, "map", path.x + 5e5, path.y + 5e6, path.curvature,
                         np.full(len(x), 8.0))


@pytest.mark.parametrize("cold", [[], ["--cold"], ["--gap", "0.003"]])
def test_node_bench_in_process_times_every_tick_of_the_drive(tmp_path, capsys, cold):
    """vmpc-node-bench --in-process (a small version): 2 s of simulated driving at the 0.02 s
    period of config/controller.yaml are 100 ticks a round, each timed by wall clock and CPU;
    the JSON keeps the layout of the graph's figures (median_s, p99_s, max_s, samples). With
    --cold or --gap the same ticks, the pauses before them not timed (timed, every tick of
    --gap 0.003 would take 3 ms or more; a tick takes 0.1-0.5 ms)."""
    import json

    from vmpc_ros.tools import node_bench
    out = tmp_path / "bench.json"
    assert node_bench.main(["--in-process", "--seconds", "2", "--rounds", "2",
                            "--json", str(out), *cold]) == 0
    result = json.loads(out.read_text())
    ticks = {"command_loop_tick", "command_loop_tick_cpu"}
    assert ticks <= set(result) <= ticks | {"relinearize_cpu"}
    for f in result.values():
        assert f["samples"] == 2 * 100 or f is result.get("relinearize_cpu")
        assert 0.0 < f["median_s"] <= f["p99_s"] <= f["max_s"] < 1.0
        assert f["median_s"] < 0.003
    assert "command_loop_tick_cpu" in capsys.readouterr().out


@pytest.mark.parametrize("gap", ["-0.01", "2", "nan"])
def test_node_bench_refuses_a_gap_out_of_range(gap, capsys):
    """--gap outside [0, 1] s: argparse's usage error (exit 2) naming the option and the range."""
    from vmpc_ros.tools import node_bench
    with pytest.raises(SystemExit) as exc:
        node_bench.main(["--in-process", "--gap", gap])
    assert exc.value.code == 2
    last = capsys.readouterr().err.splitlines()[-1]
    assert "--gap" in last and "out of range [0, 1]" in last


@pytest.mark.parametrize("args, named", [(["--in-process", "--thread-priority", "10"],
                                          "--thread-priority"),
                                         (["--gap", "0.01"], "--gap"), (["--cold"], "--cold")])
def test_node_bench_refuses_an_option_of_the_other_mode(args, named, capsys):
    """--thread-priority is the graph's, --gap and --cold the in-process replay's: given in the
    other mode, argparse's usage error (exit 2) naming it, before anything starts."""
    from vmpc_ros.tools import node_bench
    with pytest.raises(SystemExit) as exc:
        node_bench.main(args)
    assert exc.value.code == 2
    assert named in capsys.readouterr().err.splitlines()[-1]


def test_node_bench_prints_a_profile(tmp_path, capsys):
    """--profile's report: the functions of a cProfile statistics file, by cumulative and by
    own time."""
    import cProfile

    from vmpc_ros.core.path import tracking_error
    from vmpc_ros.sim.scenarios import built_in
    from vmpc_ros.tools import node_bench
    path = built_in("double_lane").path
    profiler = cProfile.Profile()
    profiler.enable()
    tracking_error(path, float(path.x[5]), float(path.y[5]), float(path.heading[5]), 5.0, 0.0, 0.0)
    profiler.disable()
    stats = tmp_path / "p.pstats"
    profiler.dump_stats(stats)
    node_bench.print_profile(stats)
    text = capsys.readouterr().out
    assert "profile by cumulative time" in text and "profile by own time" in text
    assert text.count("(tracking_error)") == 2
