"""Pose + IMU fusion: the pure filter (no ROS) on synthetic drives, then localization_bridge over
real DDS.

Synthetic sensors (seeded numpy RNG), close to config/chassis_sim.yaml's: IMU at 100 Hz with a
yaw-rate bias of 0.01 rad/s (ten times the simulator's), white noise 0.005 rad/s on the yaw
rate and 0.05 m/s^2 on a_x, a_y; lidar poses at 10 Hz with 0.02 m / 0.005 rad white noise,
stamped at measurement time and delivered 80 ms late. The filter is given the matching noise
densities (per-sample std * sqrt(0.01 s)). Truths: a straight line at 10 m/s, and a circle of
radius 30 m at 10 m/s with a constant sideslip of 0.03 rad (v_y = 0.30 m/s), on which the body
accelerations are a_x = -r v_y, a_y = r v_x (r = v / R).

Bounds. Position: the error must stay within 4 sigma of the filter's own steady-state standard
deviation (about 0.008 m, i.e. well below the 0.02 m of a single pose: the fusion averages) and
its RMS within 1.5 sigma (a consistent filter has RMS = sigma); the normalized estimation error
squared of (x, y, yaw) must average between 1 and 6 (chi-square with 3 DOF has mean 3).
Velocity / yaw rate: the white gyro noise (0.005 rad/s per sample) is the floor of the yaw rate
error, so RMS < 2 x 0.005; v_x RMS < 0.02 m/s (measured 0.007-0.01). Gyro bias: observable
from the yaw drift; after 20 s the filter's std is about 3e-4 rad/s, bound 1e-3 rad/s.

Measured with these seeds (RMS error; the filter's mean std in brackets):
- circle, v_y (true 0.30 m/s), the weakly observable state: t in [0.5, 1] s 0.058 m/s (0.059),
  [1, 2] s 0.019 (0.032), [2, 5] s 0.016 (0.019), [5, 10] s 0.015 (0.013), [10, 30] s 0.010
  (0.012); max over [10, 30] s 0.027 m/s.
- circle over [10, 30] s: x 0.009 m (0.008), y 0.005 m (0.008), yaw 0.0009 rad (0.0011),
  v_x 0.007 m/s (0.008), yaw rate 0.005 rad/s (0.005), bias 0.0002 rad/s (0.0003);
  mean NEES 2.3. The straight line gives the same figures within 20 %.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from ros_graph import NodeProcess, new_domain_id, set_double_parameters, test_node, wait_for
from vmpc_ros.estimation.pose_imu_filter import (
    FilterConfig,
    FilterStatus,
    ImuInput,
    ImuResult,
    PoseImuFilter,
    PoseInput,
    PoseResult,
    wrap_angle,
)
from vmpc_ros.nodes.localization_bridge import PARAMS, filter_config
from vmpc_ros.ros import interfaces as ifc

CONFIG = Path(__file__).resolve().parents[1] / "config" / "localization_bridge.yaml"

IMU_DT, POSE_DT, LATENCY = 0.01, 0.1, 0.08
GYRO_SIGMA, ACCEL_SIGMA, GYRO_BIAS = 0.005, 0.05, 0.01
XY_SIGMA, YAW_SIGMA = 0.02, 0.005
POSE_COV = np.diag([XY_SIGMA ** 2, XY_SIGMA ** 2, YAW_SIGMA ** 2])
MATCHED = FilterConfig(gyro_noise_density=GYRO_SIGMA * math.sqrt(IMU_DT),
                       accel_noise_density=ACCEL_SIGMA * math.sqrt(IMU_DT))


# -- synthetic truth and sensors ----------------------------------------------------------------

def straight(t, speed=10.0, yaw0=0.4):
    return dict(x=speed * math.cos(yaw0) * t, y=speed * math.sin(yaw0) * t, yaw=yaw0,
                v_x=speed, v_y=0.0, r=0.0, a_x=0.0, a_y=0.0)


def circle(t, speed=10.0, radius=30.0, beta=0.03, yaw0=2.5):
    """Left circle about the origin at constant speed and sideslip (course = yaw + beta)."""
    r = speed / radius
    yaw = yaw0 + r * t
    v_x, v_y = speed * math.cos(beta), speed * math.sin(beta)
    return dict(x=radius * math.sin(yaw + beta), y=-radius * math.cos(yaw + beta),
                yaw=wrap_angle(yaw), v_x=v_x, v_y=v_y, r=r, a_x=-r * v_y, a_y=r * v_x)


def truth_vector(tr):
    return np.array([tr["x"], tr["y"], tr["yaw"], tr["v_x"], tr["v_y"], tr["r"], GYRO_BIAS])


def sensor_stream(truth, duration, seed=0, latency=LATENCY, pose_offset=0.003,
                  pose_gaps=(), pose_edit=None):
    """[(arrival time, input)] in arrival order: IMU samples arrive at their stamp, poses
    (stamped pose_offset after an IMU sample) `latency` later. No pose is measured inside a
    `pose_gaps` (start, end) interval; `pose_edit(index, PoseInput)` may alter a pose."""
    rng = np.random.default_rng(seed)
    events = []
    for k in range(int(round(duration / IMU_DT)) + 1):
        t = k * IMU_DT
        tr = truth(t)
        n = rng.standard_normal(3)
        events.append((t, 0, ImuInput(t, tr["r"] + GYRO_BIAS + GYRO_SIGMA * n[0],
                                      tr["a_x"] + ACCEL_SIGMA * n[1],
                                      tr["a_y"] + ACCEL_SIGMA * n[2])))
    for j in range(int(duration / POSE_DT) + 1):
        t = j * POSE_DT + pose_offset
        if t > duration or any(a <= t < b for a, b in pose_gaps):
            continue
        tr = truth(t)
        n = rng.standard_normal(3)
        pose = PoseInput(t, tr["x"] + XY_SIGMA * n[0], tr["y"] + XY_SIGMA * n[1],
                         tr["yaw"] + YAW_SIGMA * n[2], POSE_COV)
        if pose_edit is not None:
            pose = pose_edit(j, pose)
        if pose is not None:
            events.append((t + latency, 1, pose))
    events.sort(key=lambda e: (e[0], e[1]))
    return [(t, inp) for t, _, inp in events]


def run_filter(filt, stream, truth):
    """Feed the stream; after every IMU sample record (time, error, std, NEES of x, y, yaw)."""
    rows, outcomes = [], []
    for _, inp in stream:
        if isinstance(inp, PoseInput):
            outcomes.append((inp, filt.add_pose(inp)))
            continue
        filt.add_imu(inp)
        e = filt.estimate()
        if e is None:
            continue
        err = e.state - truth_vector(truth(e.time))
        err[2] = wrap_angle(err[2])
        nees = float(err[:3] @ np.linalg.solve(e.covariance[:3, :3], err[:3]))
        rows.append((e.time, err, np.sqrt(np.diag(e.covariance)), nees, e.status))
    return rows, outcomes


def window(rows, t0, t1=math.inf):
    sel = [r for r in rows if t0 <= r[0] < t1]
    return (np.array([r[1] for r in sel]), np.array([r[2] for r in sel]),
            np.array([r[3] for r in sel]))


def assert_converged(rows, t0):
    err, std, nees = window(rows, t0)
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    sigma = std.mean(axis=0)
    for i in (0, 1, 2):  # x, y, yaw against the filter's own steady-state sigma
        assert np.max(np.abs(err[:, i])) < 4.0 * sigma[i], (i, np.max(np.abs(err[:, i])), sigma)
        assert rms[i] < 1.5 * sigma[i], (i, rms, sigma)
    assert sigma[0] < 0.5 * XY_SIGMA and sigma[2] < 0.5 * YAW_SIGMA  # fusion beats one pose
    assert 1.0 < nees.mean() < 6.0, nees.mean()
    assert rms[3] < 0.02, rms            # v_x, m/s
    assert rms[5] < 2 * GYRO_SIGMA, rms  # yaw rate, rad/s
    assert np.max(np.abs(err[-100:, 6])) < 1e-3, err[-100:, 6]  # gyro bias, rad/s
    return rms, sigma


# -- the filter, no ROS ---------------------------------------------------------------------------

def test_straight_line_converges_within_its_covariance():
    filt = PoseImuFilter(MATCHED)
    rows, outcomes = run_filter(filt, sensor_stream(straight, 20.0, seed=1), straight)
    assert outcomes[0][1].result is PoseResult.INITIALIZED
    assert all(o.result is PoseResult.FUSED and o.late for _, o in outcomes[1:])
    rms, _ = assert_converged(rows, 10.0)
    assert rms[4] < 0.02  # v_y (true 0)
    c = filt.counters
    assert c.poses_fused == c.poses_received == len(outcomes) == 200
    assert c.poses_late == 200 and c.poses_rejected == c.poses_dropped == 0


def test_circle_with_sideslip_converges_and_yaw_wraps():
    filt = PoseImuFilter(MATCHED)
    rows, _ = run_filter(filt, sensor_stream(circle, 30.0, seed=2), circle)
    yaw_true = np.array([circle(r[0])["yaw"] for r in rows])
    assert np.any(np.abs(np.diff(yaw_true)) > math.pi)  # the drive crosses +-pi
    rms, sigma = assert_converged(rows, 10.0)
    # v_y (true 0.30 m/s) is the weakly observable state: it converges over seconds
    early, _, _ = window(rows, 1.0, 2.0)
    mid, _, _ = window(rows, 2.0, 5.0)
    assert np.sqrt(np.mean(early[:, 4] ** 2)) < 0.05
    assert np.sqrt(np.mean(mid[:, 4] ** 2)) < 0.04
    assert rms[4] < 0.02 and rms[4] < 2.0 * sigma[4], (rms, sigma)


def test_dead_reckoning_with_exact_imu_follows_the_circle():
    """Process-model check: a converged filter fed noise-free IMU samples (bias 0) and no poses
    for 2 s stays on the circle (only the discretization error remains)."""
    filt = PoseImuFilter(MATCHED)
    for k in range(1201):
        t = k * IMU_DT
        tr = circle(t)
        filt.add_imu(ImuInput(t, tr["r"], tr["a_x"], tr["a_y"]))
        if k % 10 == 5 and t <= 10.0:
            filt.add_pose(PoseInput(t, tr["x"], tr["y"], tr["yaw"], np.diag([1e-6, 1e-6, 1e-8])))
    e = filt.estimate()
    err = e.state - truth_vector(circle(e.time))
    err[6] -= GYRO_BIAS  # the truth's bias is 0 here
    assert math.hypot(err[0], err[1]) < 0.01 and abs(err[2]) < 1e-3, err
    assert abs(err[3]) < 0.005 and abs(err[4]) < 0.005 and abs(err[5]) < 1e-3, err


def test_late_pose_gives_the_same_estimate_as_on_time():
    on_time, late = PoseImuFilter(MATCHED), PoseImuFilter(MATCHED)
    _, out_a = run_filter(on_time, sensor_stream(circle, 5.0, seed=3, latency=0.0), circle)
    _, out_b = run_filter(late, sensor_stream(circle, 5.0, seed=3, latency=LATENCY), circle)
    assert on_time.counters.poses_late == 0 and late.counters.poses_late == len(out_b) == 50
    assert all(o.replayed == 0 for _, o in out_a)
    assert all(o.replayed == 8 for _, o in out_b)  # 80 ms of IMU samples re-propagated
    a, b = on_time.estimate(), late.estimate()
    assert a.time == b.time == pytest.approx(5.0)
    np.testing.assert_allclose(b.state, a.state, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.covariance, a.covariance, rtol=0, atol=1e-12)
    # the Mahalanobis distances of the gate were the same too
    np.testing.assert_allclose([o.mahalanobis2 for _, o in out_b[1:]],
                               [o.mahalanobis2 for _, o in out_a[1:]], rtol=1e-9)


def test_a_5_m_jump_is_rejected_and_accepted_after_n():
    n = 3
    config = FilterConfig(gyro_noise_density=MATCHED.gyro_noise_density,
                          accel_noise_density=MATCHED.accel_noise_density, reinit_after=n)

    def jump(j, pose):  # the localizer relocalizes 5 m to the left (+y) from pose 100 on,
        if j == 60:     # and pose 60 alone is a 5 m outlier
            return PoseInput(pose.time, pose.x + 5.0, pose.y, pose.yaw, pose.covariance)
        if j >= 100:
            return PoseInput(pose.time, pose.x, pose.y + 5.0, pose.yaw, pose.covariance)
        return pose

    filt = PoseImuFilter(config)
    rows, outcomes = run_filter(filt, sensor_stream(straight, 14.0, seed=4, pose_edit=jump),
                                straight)
    results = [o.result for _, o in outcomes]
    assert results[60] is PoseResult.REJECTED and outcomes[60][1].mahalanobis2 > 1e3
    assert results[61] is PoseResult.FUSED  # one outlier does not count against the next pose
    assert results[100:100 + n] == [PoseResult.REJECTED] * (n - 1) + [PoseResult.REINITIALIZED]
    assert all(r is PoseResult.FUSED for r in results[100 + n:])
    assert results.count(PoseResult.REJECTED) == n and filt.counters.poses_rejected == n
    assert filt.counters.reinitializations == 1
    # before the jump the estimate ignored the outliers; after it, it follows the new frame
    err, _, _ = window(rows, 9.0, 10.0)
    assert np.max(np.abs(err[:, :2])) < 0.05
    e = filt.estimate()
    tr = straight(e.time)
    assert abs(e.x - tr["x"]) < 0.05 and abs(e.y - (tr["y"] + 5.0)) < 0.05
    assert abs(e.v_x - tr["v_x"]) < 0.05  # the velocities survived the re-initialization
    assert e.status is FilterStatus.TRACKING


def test_out_of_order_poses_are_fused_by_repropagation_or_dropped():
    stream = sensor_stream(circle, 6.0, seed=5)
    poses = [i for i, (_, inp) in enumerate(stream) if isinstance(inp, PoseInput)]
    # swap the arrival of poses 20 and 21: 21 first, then 20 (older than the newest fused)
    swapped = list(stream)
    i20, i21 = poses[20], poses[21]
    swapped[i20], swapped[i21] = (stream[i20][0], stream[i21][1]), (stream[i21][0], stream[i20][1])
    reference, filt = PoseImuFilter(MATCHED), PoseImuFilter(MATCHED)
    run_filter(reference, stream, circle)
    _, outcomes = run_filter(filt, swapped, circle)
    o20 = next(o for p, o in outcomes if p is stream[i20][1])
    assert o20.result is PoseResult.FUSED and o20.out_of_order and o20.replayed > 10
    assert filt.counters.poses_out_of_order == 1 and filt.counters.poses_fused == len(poses)
    np.testing.assert_allclose(filt.estimate().state, reference.estimate().state, atol=1e-9)

    # older than the history window (1 s behind the newest input): dropped and counted
    e = filt.estimate()
    old = PoseInput(e.time - 1.2, e.x, e.y, e.yaw, POSE_COV)
    out = filt.add_pose(old)
    assert out.result is PoseResult.DROPPED_OLD and out.out_of_order
    dup = next(p for p in reversed([inp for _, inp in stream]) if isinstance(p, PoseInput))
    assert filt.add_pose(dup).result is PoseResult.DROPPED_DUPLICATE
    assert filt.add_imu(ImuInput(e.time - 1.5, 0.0, 0.0, 0.0)).result is ImuResult.DROPPED_OLD
    c = filt.counters
    assert c.poses_dropped == 2 and c.poses_out_of_order == 2 and c.imu_dropped == 1
    np.testing.assert_allclose(filt.estimate().state, e.state, atol=0)  # unchanged

    # an out-of-order IMU sample within the window is re-propagated like a pose
    a, b = PoseImuFilter(MATCHED), PoseImuFilter(MATCHED)
    imus = [inp for _, inp in stream[:300]]
    run_filter(a, [(0, i) for i in imus], circle)
    imus[-5], imus[-4] = imus[-4], imus[-5]
    run_filter(b, [(0, i) for i in imus], circle)
    np.testing.assert_allclose(b.estimate().state, a.estimate().state, atol=1e-9)


def test_dropout_grows_the_covariance_and_recovers():
    filt = PoseImuFilter(MATCHED)
    # no poses measured in [10, 11.5) s (dead reckoning, then fused through the gate) and in
    # [15, 18) s (beyond lost_after = 2 s: re-initialization)
    stream = sensor_stream(circle, 22.0, seed=6, pose_gaps=((10.0, 11.5), (15.0, 18.0)))
    rows, outcomes = run_filter(filt, stream, circle)
    times = np.array([r[0] for r in rows])
    std_xy = np.array([math.hypot(r[2][0], r[2][1]) for r in rows])
    status = [r[4] for r in rows]

    def at(t):
        return int(np.searchsorted(times, t))

    before = std_xy[at(9.0):at(9.9)].mean()
    # inside the first gap (the last pose, stamped 9.903 s, arrived at 9.983 s)
    gap = slice(at(9.99), at(11.58))
    assert np.all(np.diff(std_xy[gap]) > 0.0)                # grows monotonically
    assert std_xy[at(11.5)] > 2.0 * before
    err_gap = np.array([r[1] for r in rows[gap]])
    std_gap = np.array([r[2] for r in rows[gap]])
    assert np.all(np.abs(err_gap[:, :3]) < 4.0 * std_gap[:, :3])  # consistent while predicting
    assert status[at(10.3)] is FilterStatus.TRACKING
    assert status[at(10.5)] is FilterStatus.DEAD_RECKONING   # 0.5 s after the last pose
    back = next(o for p, o in outcomes if p.time > 11.5)
    assert back.result is PoseResult.FUSED                    # the grown covariance gates it in
    assert std_xy[at(13.0):at(14.9)].mean() < 1.2 * before    # and the filter recovers
    err, _, _ = window(rows, 13.0, 14.9)
    assert np.max(np.abs(err[:, :2])) < 0.05

    # the long gap: lost after 2 s; the first pose afterwards re-initializes
    assert status[at(17.0)] is FilterStatus.LOST
    assert filt.estimate().status is FilterStatus.TRACKING
    back = next(o for p, o in outcomes if p.time > 18.0)
    assert back.result is PoseResult.REINITIALIZED and filt.counters.reinitializations == 1
    err, _, _ = window(rows, 20.0)
    assert np.max(np.abs(err[:, :2])) < 0.05


def test_time_jumping_back_resets_the_filter():
    """A simulator restarts its clock at 0 after 5 s: the old history is useless, every input
    is too old. After reset_after_old_imu (10) such IMU samples the filter starts over and the
    next pose initializes it."""
    filt = PoseImuFilter(MATCHED)
    run_filter(filt, sensor_stream(circle, 5.0, seed=8), circle)
    restarted = [(t, inp) for t, inp in sensor_stream(straight, 5.0, seed=9)]
    rows, outcomes = run_filter(filt, restarted, straight)
    c = filt.counters
    assert c.resets == 1 and c.imu_dropped == MATCHED.reset_after_old_imu - 1
    # the first new pose (stamp 0.003 s, arrival 0.083 s) came before the 10th IMU sample
    assert outcomes[0][1].result is PoseResult.DROPPED_OLD
    assert outcomes[1][1].result is PoseResult.INITIALIZED
    assert all(o.result is PoseResult.FUSED for _, o in outcomes[2:])
    e = filt.estimate()
    tr = straight(e.time)
    assert e.time == pytest.approx(5.0) and e.status is FilterStatus.TRACKING
    assert abs(e.x - tr["x"]) < 0.05 and abs(e.y - tr["y"]) < 0.05
    assert abs(e.v_x - tr["v_x"]) < 0.05


def test_invalid_inputs_are_counted_and_skipped():
    filt = PoseImuFilter(MATCHED)
    assert filt.estimate() is None and filt.status() is FilterStatus.UNINITIALIZED
    assert filt.add_imu(ImuInput(0.0, 0.1, 0.0, 0.0)).result is ImuResult.BUFFERED
    assert filt.add_imu(ImuInput(0.01, math.nan, 0.0, 0.0)).result is ImuResult.INVALID
    assert filt.add_pose(PoseInput(0.005, 1.0, math.inf, 0.0)).result is PoseResult.INVALID
    assert filt.estimate() is None
    # the first pose initializes at its stamp and replays the buffered IMU samples after it
    assert filt.add_imu(ImuInput(0.02, 0.1, 0.0, 0.0)).result is ImuResult.BUFFERED
    out = filt.add_pose(PoseInput(0.005, 1.0, 2.0, 3.0, np.zeros((3, 3))))  # no covariance
    assert out.result is PoseResult.INITIALIZED and out.replayed == 1
    e = filt.estimate()
    assert e.time == 0.02 and (e.x, e.y) == (1.0, 2.0)  # v = 0 at the start
    assert e.yaw == pytest.approx(3.0 + 0.1 * 0.015, abs=1e-4)  # turned at the gyro's rate
    # the configured pose std, grown by 15 ms of the initial velocity uncertainty
    assert e.std("x") == pytest.approx(math.hypot(MATCHED.pose_position_std,
                                                  MATCHED.initial_velocity_std * 0.015), rel=0.01)
    assert e.yaw_rate == pytest.approx(0.1, abs=0.01)  # the gyro sample after the pose
    c = filt.counters
    assert (c.imu_invalid, c.poses_invalid, c.pose_covariance_defaults) == (1, 1, 1)
    assert np.all(np.isfinite(e.state)) and np.all(np.isfinite(e.covariance))
    with pytest.raises(ValueError, match="lost_after"):
        FilterConfig(dead_reckoning_after=2.0, lost_after=1.0)
    with pytest.raises(ValueError, match="reinit_after"):
        FilterConfig(reinit_after=0)
    with pytest.raises(ValueError, match="not a finite number"):
        FilterConfig(gate_chi2=math.nan)


def test_config_file_matches_the_node_parameters():
    import yaml
    values = yaml.safe_load(CONFIG.read_text())["/**"]["ros__parameters"]
    by_name = {p.name: p for p in PARAMS}
    assert set(values) == set(by_name)
    for name, value in values.items():
        assert type(value) is type(by_name[name].default), name
        assert by_name[name].problem(value) is None, name
        assert by_name[name].description
    config = filter_config(values)  # consistent as a whole
    assert config.lost_after > config.dead_reckoning_after


# -- the node over real DDS -----------------------------------------------------------------------

def _imu_msg(stamp, tr, rng):
    m = Imu()
    m.header.stamp = ifc.seconds_to_stamp(stamp)
    m.header.frame_id = ifc.BASE_FRAME
    m.angular_velocity.z = tr["r"] + GYRO_BIAS + GYRO_SIGMA * rng.standard_normal()
    m.linear_acceleration.x = tr["a_x"] + ACCEL_SIGMA * rng.standard_normal()
    m.linear_acceleration.y = tr["a_y"] + ACCEL_SIGMA * rng.standard_normal()
    m.linear_acceleration.z = 9.81
    return m


def _pose_msg(stamp, tr, rng):
    m = PoseWithCovarianceStamped()
    m.header.stamp = ifc.seconds_to_stamp(stamp)
    m.header.frame_id = ifc.MAP_FRAME
    m.pose.pose.position.x = tr["x"] + XY_SIGMA * rng.standard_normal()
    m.pose.pose.position.y = tr["y"] + XY_SIGMA * rng.standard_normal()
    m.pose.pose.orientation = ifc.yaw_to_quaternion(tr["yaw"] + YAW_SIGMA * rng.standard_normal())
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = XY_SIGMA ** 2
    cov[2, 2] = cov[3, 3] = cov[4, 4] = 1e6
    cov[5, 5] = YAW_SIGMA ** 2
    m.pose.covariance = cov.reshape(36)
    return m


def _set_params(node, **values):
    return set_double_parameters(node, "localization_bridge", **values)


def test_node_fuses_late_poses_and_imu_over_dds(tmp_path):
    """~2.5 s of a circle (wall clock): IMU at 100 Hz, poses at 10 Hz delivered 80 ms late,
    a few corrupt messages; then 1 s without poses. The dropout thresholds are shortened on the
    command line (0.3 / 0.6 s) so that the test sees both stages."""
    domain = new_domain_id()
    proc = NodeProcess("localization_bridge", domain, tmp_path, "--params-file", str(CONFIG),
                       "-p", "pose_warn_after:=0.3", "-p", "pose_lost_after:=0.6",
                       "-p", "diagnostics_period:=0.2")
    odoms, diags = [], []
    try:
        with test_node(domain) as node:
            pub_imu = node.create_publisher(Imu, ifc.TOPIC_IMU, ifc.QOS_IMU)
            pub_pose = node.create_publisher(PoseWithCovarianceStamped, ifc.TOPIC_LIDAR_POSE,
                                             ifc.QOS_DEFAULT)
            # a deep queue: a busy test process must not lose odometry it is counting
            node.create_subscription(Odometry, ifc.TOPIC_ODOM,
                                     lambda m: odoms.append((time.monotonic(), m)),
                                     QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))
            node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                     lambda m: diags.append((time.monotonic(), m.status[0])),
                                     ifc.QOS_DEFAULT)
            assert wait_for(lambda: pub_imu.get_subscription_count() > 0
                            and pub_pose.get_subscription_count() > 0
                            and node.count_publishers(ifc.TOPIC_ODOM) > 0
                            and len(diags) > 0, 20.0), proc.log()
            first = diags[-1][1]  # nothing received yet
            assert first.level == DiagnosticStatus.ERROR and "no IMU" in first.message
            assert "waiting for the first pose" in first.message

            rng = np.random.default_rng(7)
            t0 = time.time()
            pending = []  # (release wall time, pose message)
            drive, dropout = 2.5, 1.0
            k, last_pose_stamp = 0, None
            while True:
                deadline = t0 + k * IMU_DT
                time.sleep(max(0.0, deadline - time.time()))
                now = time.time()
                rel = now - t0
                if rel > drive + dropout:
                    break
                pub_imu.publish(_imu_msg(now, circle(rel), rng))
                if k % 10 == 3 and rel < drive:  # measured now, published LATENCY later
                    pending.append((now + LATENCY, _pose_msg(now, circle(rel), rng)))
                    last_pose_stamp = now
                while pending and pending[0][0] <= now:
                    pub_pose.publish(pending.pop(0)[1])
                if k == 120:  # corrupt messages: must be counted and skipped
                    bad = _pose_msg(now, circle(rel), rng)
                    bad.pose.pose.position.x = math.nan
                    pub_pose.publish(bad)
                    bad = _pose_msg(now, circle(rel), rng)
                    bad.pose.pose.orientation.w = bad.pose.pose.orientation.z = 0.0
                    pub_pose.publish(bad)
                    bad = _pose_msg(now, circle(rel), rng)
                    bad.header.frame_id = "odom"
                    pub_pose.publish(bad)
                    bad = _imu_msg(now, circle(rel), rng)
                    bad.angular_velocity.z = math.nan
                    pub_imu.publish(bad)
                k += 1
            t_end = time.monotonic()
            assert wait_for(lambda: diags[-1][0] > t_end, 2.0), proc.log()
            # live re-tuning: an inconsistent set is rejected with its reason, a good one taken
            (res,) = _set_params(node, pose_lost_after=0.1)  # below pose_warn_after (0.3 s)
            assert not res.successful and "lost_after" in res.reason, res.reason
            (res,) = _set_params(node, pose_gate_chi2=0.5)
            assert not res.successful and "out of range" in res.reason, res.reason
            assert [r.successful for r in _set_params(node, pose_gate_chi2=11.34)] == [True]
        assert proc.alive(), proc.log()
    finally:
        rc = proc.stop()
    assert rc == 0, proc.log()

    # rate: odometry while tracking
    stamps = np.array([ifc.stamp_to_seconds(m.header.stamp) for _, m in odoms]) - t0
    recv = np.array([t for t, _ in odoms])
    tracking = (stamps > 0.5) & (stamps < drive)
    n = int(tracking.sum())
    rate = (n - 1) / (stamps[tracking][-1] - stamps[tracking][0])
    print(f"odom: {n} messages at {rate:.2f} Hz while tracking")
    # nominal 50 Hz (config): the timer period, and the rate in the node's own stamps (the
    # wall time of each tick; the receipt times add this process's own scheduling). Measured
    # 50.00 Hz on an idle machine; a CPU-starved node skips timer periods (rclpy does not
    # catch up): 47.4-50 Hz at load 5-8 (two xdist workers, a qemu VM and a helper's runs on
    # the 2 cores). Allowance: 5 skipped periods in the 2 s window.
    assert np.median(np.diff(stamps[tracking])) == pytest.approx(0.02, abs=0.001)
    assert rate >= 45.0, rate
    # no long gap in what arrives (0.176 s measured at load 7: this process's own stalls)
    assert np.max(np.diff(recv[tracking])) < 0.3

    # the first odometry comes once the speed has converged (max_velocity_std 0.5 m/s in the
    # config): within 3 sigma of the true 10 m/s, not the filter's initial 0
    first_v = odoms[0][1].twist.twist.linear.x
    assert abs(first_v - circle(stamps[0])["v_x"]) < 3 * 0.5, (stamps[0], first_v)

    # frames and accuracy (from 1.5 s on: converged)
    for _, m in odoms:
        assert m.header.frame_id == ifc.MAP_FRAME and m.child_frame_id == ifc.BASE_FRAME
    errs = []
    for (_, m), t in zip(odoms, stamps):
        if 1.5 <= t < drive:
            tr = circle(t)
            p, tw = m.pose.pose, m.twist.twist
            errs.append((p.position.x - tr["x"], p.position.y - tr["y"],
                         wrap_angle(ifc.quaternion_to_yaw(p.orientation) - tr["yaw"]),
                         tw.linear.x - tr["v_x"], tw.linear.y - tr["v_y"],
                         tw.angular.z - tr["r"]))
    errs = np.abs(np.array(errs))
    print("max |error| x, y, yaw, v_x, v_y, r:", np.array2string(errs.max(axis=0), precision=4))
    assert len(errs) > 40
    assert np.all(errs.max(axis=0) < [0.05, 0.05, 0.01, 0.1, 0.1, 0.03])
    cov = np.array(odoms[-1][1].pose.covariance).reshape(6, 6)
    assert 0.0 < cov[0, 0] < XY_SIGMA ** 2 and 0.0 < cov[5, 5] < YAW_SIGMA ** 2
    assert cov[2, 2] == 1e6
    twist_cov = np.array(odoms[-1][1].twist.covariance).reshape(6, 6)
    assert 0.0 < twist_cov[1, 1] < 0.1 ** 2

    # dropout: odom stops 0.6 s (pose_lost_after) after the last pose's stamp
    assert stamps[-1] + t0 < last_pose_stamp + 0.6 + 0.05, (stamps[-1] + t0 - last_pose_stamp)
    assert stamps[-1] + t0 > last_pose_stamp + 0.6 - 0.1

    # diagnostics: OK while tracking, WARN then ERROR in the dropout, counts of everything
    levels = [(t, d.level, d.message) for t, d in diags]
    assert any(lv == DiagnosticStatus.OK for _, lv, _ in levels), levels
    assert any(lv == DiagnosticStatus.WARN and "dead reckoning" in msg for _, lv, msg in levels)
    last = diags[-1][1]
    assert last.level == DiagnosticStatus.ERROR and "lost" in last.message, last.message
    values = {kv.key: kv.value for kv in last.values}
    print({k: values[k] for k in ("poses_received", "poses_fused", "poses_late",
                                  "poses_invalid", "imu_rate_hz", "time_since_pose_s",
                                  "pose_latency_s", "imu_invalid")})
    assert values["filter_status"] == "lost"
    # every pose arrives after newer IMU samples (80 ms late), except where this process
    # stalled and then published its backlog (1 of 25 at load 11)
    fused, late = int(values["poses_fused"]), int(values["poses_late"])
    assert fused >= 20 and fused - 2 <= late <= fused, (fused, late)
    assert int(values["poses_invalid"]) == 3 and int(values["imu_invalid"]) == 1
    assert int(values["poses_rejected"]) == int(values["poses_dropped"]) == 0
    assert float(values["imu_rate_hz"]) == pytest.approx(100.0, rel=0.1)
    assert float(values["time_since_pose_s"]) > 0.6
    assert LATENCY <= float(values["pose_latency_s"]) < LATENCY + 0.05
