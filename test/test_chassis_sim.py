"""chassis_sim node (real process, real DDS) and the pure sensor models (vmpc_ros.sim.sensors).

Reference values and their sources:
- Sensor noise: the configured standard deviations; a sample mean of N draws has standard
  error sigma / sqrt(N), a sample standard deviation about sigma / sqrt(2 N).
- Uniform circular motion at speed v on radius R: body-frame acceleration v^2 / R towards the
  centre (a_y > 0 on a left circle); a_x = dv/dt on a straight line.
- Ground truth under a constant command: an in-process SingleTrackPlant with the node's
  defaults (sedan, ActuatorParams()), advanced in the same 0.01 s steps with the same commands,
  must give the same states (same code, same inputs: equal up to float rounding).
- Time: publish_clock with real_time_factor 2 must advance /clock 2 s per wall second; lidar
  every 0.1 s, IMU every 0.01 s of simulated time; lidar latency 0.05 s.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from vmpc_ros.core.params import config_dir, load_vehicle
from vmpc_ros.sim.plant import PlantState, SingleTrackPlant
from vmpc_ros.sim.sensors import Imu, ImuConfig, LidarConfig, LidarPoseSensor, sensor_generators

CONFIG = config_dir() / "chassis_sim.yaml"


def circle_states(radius: float, speed: float, step: float, n: int, sideslip: float = 0.0):
    """Uniform left circle through the origin, heading +x at t = 0 (exact states)."""
    r = speed / radius
    for k in range(n):
        t = k * step
        theta = r * t
        course = theta + sideslip  # direction of the velocity
        yield PlantState(t, radius * math.sin(course), radius * (1.0 - math.cos(course)),
                         theta, speed, r, sideslip, 0.0)


def straight_states(v0: float, accel: float, step: float, n: int):
    for k in range(n):
        t = k * step
        yield PlantState(t, v0 * t + 0.5 * accel * t * t, 0.0, 0.0, v0 + accel * t, 0.0, 0.0,
                         0.0)


# ---------------------------------------------------------------------------------------------
# pure sensor models


def test_lidar_noise_statistics_and_independence():
    cfg = LidarConfig(rate=100.0, sigma_xy=0.03, sigma_yaw=0.01, latency=0.0)
    lidar = LidarPoseSensor(cfg, sensor_generators(7)[0])
    truth = list(straight_states(5.0, 0.0, 0.01, 20000))
    out = [m for s in truth for m in lidar.update(s)]
    assert len(out) == len(truth)  # 100 Hz on 0.01 s steps, latency 0: one per step
    ex = np.array([m.x - s.x for m, s in zip(out, truth)])
    ey = np.array([m.y - s.y for m, s in zip(out, truth)])
    eyaw = np.array([m.yaw - s.yaw for m, s in zip(out, truth)])
    n = len(out)
    for e, sigma in ((ex, 0.03), (ey, 0.03), (eyaw, 0.01)):
        assert abs(e.mean()) < 4 * sigma / math.sqrt(n)
        assert e.std() == pytest.approx(sigma, rel=4 / math.sqrt(2 * n))  # 2 %
    assert abs(np.corrcoef(ex, ey)[0, 1]) < 4 / math.sqrt(n)
    assert abs(np.corrcoef(ex[1:], ex[:-1])[0, 1]) < 4 / math.sqrt(n)  # white


def test_lidar_rate_stamp_and_latency():
    cfg = LidarConfig(rate=10.0, sigma_xy=0.0, sigma_yaw=0.0, latency=0.05)
    lidar = LidarPoseSensor(cfg, sensor_generators(0)[0])
    delivered = []  # (update time, measurement)
    for s in straight_states(10.0, 0.0, 0.01, 1001):  # 0 .. 10 s
        delivered += [(s.time, m) for m in lidar.update(s)]
    stamps = np.array([m.stamp for _, m in delivered])
    # measured at 0, 0.1, ..., 9.9 s (the one at 10.0 s is still pending at 10.0 s)
    np.testing.assert_allclose(stamps, np.arange(100) * 0.1, atol=1e-9)
    assert lidar.pending == 1
    np.testing.assert_allclose([t - m.stamp for t, m in delivered], 0.05, atol=1e-9)
    # noise-free: the pose of the measurement time, not of the delivery time
    np.testing.assert_allclose([m.x for _, m in delivered], 10.0 * stamps, atol=1e-9)


def test_lidar_latency_rounds_up_to_a_step():
    lidar = LidarPoseSensor(LidarConfig(10.0, 0.0, 0.0, latency=0.055), sensor_generators(0)[0])
    delivered = [(s.time, m) for s in straight_states(1.0, 0.0, 0.01, 300)
                 for m in lidar.update(s)]
    np.testing.assert_allclose([t - m.stamp for t, m in delivered], 0.06, atol=1e-9)
    lidar = LidarPoseSensor(LidarConfig(10.0, 0.0, 0.0, latency=0.0), sensor_generators(0)[0])
    delivered = [(s.time, m) for s in straight_states(1.0, 0.0, 0.01, 300)
                 for m in lidar.update(s)]
    assert [t for t, _ in delivered] == [m.stamp for _, m in delivered]


def test_imu_rate_bias_and_noise():
    cfg = ImuConfig(rate=100.0, gyro_bias=0.02, gyro_sigma=0.005, accel_sigma=0.05)
    imu = Imu(cfg, sensor_generators(3)[1])
    truth = list(circle_states(50.0, 10.0, 0.004, 25001))  # 100 s on 4 ms steps
    samples = [x for x in (imu.update(s) for s in truth) if x is not None]
    stamps = np.array([x.stamp for x in samples])
    # a 100 Hz grid on 4 ms steps: the first step at or after each 10 ms mark
    assert len(samples) == 10001
    np.testing.assert_allclose(np.diff(stamps).mean(), 0.01, atol=1e-6)
    assert set(np.round(np.diff(stamps), 6)) <= {0.008, 0.012}
    err = np.array([x.yaw_rate for x in samples]) - 10.0 / 50.0
    n = len(samples)
    assert err.mean() == pytest.approx(0.02, abs=4 * 0.005 / math.sqrt(n))
    assert err.std() == pytest.approx(0.005, rel=4 / math.sqrt(2 * n))
    ay = np.array([x.accel_y for x in samples[1:]])
    assert ay.std() == pytest.approx(0.05, rel=4 / math.sqrt(2 * n))


@pytest.mark.parametrize("sideslip", [0.0, 0.05])
@pytest.mark.parametrize("radius, speed", [(50.0, 10.0), (400.0, 27.8), (12.0, 4.0)])
def test_imu_acceleration_on_a_circle_is_v2_over_r(radius, speed, sideslip):
    imu = Imu(ImuConfig(rate=100.0, gyro_bias=0.0, gyro_sigma=0.0, accel_sigma=0.0),
              sensor_generators(0)[1])
    samples = [x for x in (imu.update(s) for s in circle_states(radius, speed, 0.01, 500, sideslip))
               if x is not None]
    a = speed**2 / radius
    for x in samples[1:]:
        # body frame: v = v (cos b, sin b), centripetal acceleration at 90 deg to v (left)
        assert x.accel_x == pytest.approx(-a * math.sin(sideslip), abs=1e-9)
        assert x.accel_y == pytest.approx(a * math.cos(sideslip), rel=1e-9)
        assert math.hypot(x.accel_x, x.accel_y) == pytest.approx(a, rel=1e-9)


def test_imu_acceleration_along_a_straight_and_on_the_plant():
    imu = Imu(ImuConfig(gyro_bias=0.0, gyro_sigma=0.0, accel_sigma=0.0), sensor_generators(0)[1])
    samples = [imu.update(s) for s in straight_states(5.0, 2.0, 0.01, 100)]
    assert all(x.accel_x == pytest.approx(2.0, rel=1e-9) for x in samples[1:])
    assert all(x.accel_y == 0.0 for x in samples)

    # steady cornering of the single-track plant: a_y = v^2 / R with R from the trajectory
    plant = SingleTrackPlant(load_vehicle(config_dir() / "vehicle_sedan.yaml"))
    plant.reset(0.0, 0.0, 0.0, 15.0, steer=0.03)
    plant.advance(0.03, 15.0, 8.0)  # settle
    imu = Imu(ImuConfig(gyro_bias=0.0, gyro_sigma=0.0, accel_sigma=0.0), sensor_generators(0)[1])
    states, samples = [], []
    for _ in range(300):
        states.append(plant.advance(0.03, 15.0, 0.01))
        samples.append(imu.update(states[-1]))
    p = np.array([(s.x, s.y) for s in (states[0], states[150], states[-1])])
    a, b, c = (np.linalg.norm(p[i] - p[j]) for i, j in ((0, 1), (1, 2), (0, 2)))
    (ux, uy), (wx, wy) = p[1] - p[0], p[2] - p[0]
    area = 0.5 * abs(ux * wy - uy * wx)
    radius = a * b * c / (4.0 * area)  # circumcircle of three points of the path
    speed = states[-1].speed
    lateral = np.array([math.hypot(x.accel_x, x.accel_y) for x in samples[1:]])
    assert lateral.mean() == pytest.approx(speed**2 / radius, rel=1e-3)
    assert np.mean([x.accel_y for x in samples[1:]]) > 0.0  # left turn: towards +y


def test_sensor_noise_is_repeatable_per_seed_and_per_sensor():
    def run(seed, imu_sigma):
        lidar_rng, imu_rng = sensor_generators(seed)
        lidar = LidarPoseSensor(LidarConfig(latency=0.0), lidar_rng)
        imu = Imu(ImuConfig(gyro_sigma=imu_sigma), imu_rng)
        poses, rates = [], []
        for s in straight_states(3.0, 0.0, 0.01, 200):
            poses += [m.x for m in lidar.update(s)]
            rates.append(imu.update(s).yaw_rate)
        return poses, rates

    assert run(5, 0.005) == run(5, 0.005)
    assert run(5, 0.005)[0] != run(6, 0.005)[0]
    assert run(5, 0.005)[0] == run(5, 0.05)[0]  # the IMU's settings leave the lidar's noise


def test_sensor_configs_reject_bad_values():
    with pytest.raises(ValueError, match="sigma_xy"):
        LidarConfig(sigma_xy=-0.1)
    with pytest.raises(ValueError, match="rate"):
        ImuConfig(rate=0.0)
    with pytest.raises(ValueError, match="latency"):
        LidarConfig(latency=math.nan)


# ---------------------------------------------------------------------------------------------
# the node over real DDS

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import PoseWithCovarianceStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.qos import QoSProfile  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu as ImuMsg, JointState  # noqa: E402

from ros_graph import NodeProcess, new_domain_id, test_node, wait_for  # noqa: E402
from vmpc_ros.ros.interfaces import (  # noqa: E402
    QOS_DEFAULT,
    QOS_IMU,
    Command,
    command_to_msg,
    quaternion_to_yaw,
    seconds_to_stamp,
    stamp_to_seconds,
)

RTF = 2.0  # (5 made the module's test process drop /clock and IMU messages at load 8)
STEP = 0.01
SPEED = 10.0
LATENCY = 0.05
BIAS = 0.02
SIGMA_XY = 0.02


def start_sim(domain, log_dir, *params: str) -> NodeProcess:
    """The installed chassis_sim (.venv/bin, `make venv`) with config/chassis_sim.yaml."""
    ros_args = ["--params-file", str(CONFIG)]
    for p in params:
        ros_args += ["-p", p]
    return NodeProcess("chassis_sim", domain, log_dir, *ros_args)


class Recorder:
    """Messages of one topic as (received, published, msg): the DDS reception and source
    timestamps (system time, ns), which the test process's executor load does not shift."""

    def __init__(self, node, msg_type, topic, qos):
        self.items: list[tuple[int, int, object]] = []
        self._lock = threading.Lock()
        # a deep reader history: messages wait there (not lost) while this process is busy
        deep = QoSProfile(depth=5000, reliability=qos.reliability, durability=qos.durability,
                          history=qos.history)
        self.sub = node.create_subscription(msg_type, topic, self._on, deep)

    def _on(self, msg, info):
        with self._lock:
            self.items.append((info["received_timestamp"], info["source_timestamp"], msg))

    def snapshot(self):
        with self._lock:
            return list(self.items)


class ClockRecorder(Recorder):
    def __init__(self, node):
        super().__init__(node, Clock, "/clock", QOS_DEFAULT)

    def sim_at(self, ns: np.ndarray) -> np.ndarray:
        """Simulated time (s) at system times `ns`: the last /clock published at or before
        (NaN before the first one recorded)."""
        items = self.snapshot()
        published = np.array([p for _, p, _ in items], dtype=np.int64)
        values = np.array([stamp_to_seconds(m.clock) for _, _, m in items])
        i = np.searchsorted(published, np.asarray(ns, dtype=np.int64), side="right") - 1
        return np.where(i >= 0, values[np.maximum(i, 0)], np.nan)


def diag_values(msg: DiagnosticArray) -> dict[str, str]:
    return {kv.key: kv.value for kv in msg.status[0].values}


@pytest.fixture(scope="module")
def sim_graph(tmp_path_factory):
    domain = new_domain_id()
    proc = start_sim(domain, tmp_path_factory.mktemp("chassis_sim"),
                     "publish_clock:=true", f"real_time_factor:={RTF}",
                     f"initial_speed:={SPEED}", f"lidar_latency:={LATENCY}",
                     f"lidar_sigma_xy:={SIGMA_XY}", f"imu_gyro_bias:={BIAS}", "seed:=11",
                     "diagnostics_period:=0.5")
    with test_node(domain) as node:
        clock = ClockRecorder(node)
        try:
            assert wait_for(lambda: clock.items, 20.0), proc.log()
            yield proc, node, clock
        finally:
            node.destroy_subscription(clock.sub)
            proc.stop()


def test_clock_runs_at_the_real_time_factor(sim_graph):
    proc, node, clock = sim_graph
    diags = Recorder(node, DiagnosticArray, "diagnostics", QOS_DEFAULT)
    try:
        assert wait_for(lambda: diags.items, 3.0)
        start = len(clock.snapshot())
        dropped0 = int(diag_values(diags.snapshot()[-1][2])["dropped_steps"])
        time.sleep(2.0)
        items = clock.snapshot()[start:]
        n_diag = len(diags.snapshot())
        assert wait_for(lambda: len(diags.snapshot()) > n_diag, 3.0)
        dropped = int(diag_values(diags.snapshot()[-1][2])["dropped_steps"]) - dropped0
    finally:
        node.destroy_subscription(diags.sub)
    wall = np.array([p for _, p, _ in items]) * 1e-9  # publication (system) time
    sim = np.array([stamp_to_seconds(m.clock) for _, _, m in items])
    slope = np.polyfit(wall - wall[0], sim, 1)[0]
    span = wall[-1] - wall[0]
    # Steps dropped because this machine could not keep up (other test runs in parallel) slow
    # the clock by design; counted from a diagnostics period before to one after the window,
    # so some of them may fall outside it: the clock is never faster than asked, and slower by
    # at most the steps dropped (5 % for the edges of a catch-up burst). Idle, none are
    # dropped (slope 2.00).
    assert dropped * STEP < 0.25 * RTF * span, f"{dropped} steps dropped: machine overloaded"
    assert slope < RTF * 1.05, (slope, dropped)
    assert slope > RTF * 0.95 - dropped * STEP / span, (slope, dropped)
    # fixed steps: every clock value is a whole number of steps, published once per step
    np.testing.assert_allclose(sim / STEP, np.round(sim / STEP), atol=1e-6)
    assert np.diff(sim).min() > 0.0
    assert len(items) == pytest.approx((sim[-1] - sim[0]) / STEP + 1, rel=0.05)
    print(f"\n/clock: {slope:.3f} x wall time (asked {RTF}), {len(items) / span:.0f} msgs/s, "
          f"{dropped} steps dropped")


def test_ground_truth_follows_the_command_and_ignores_invalid_ones(sim_graph):
    proc, node, clock = sim_graph
    steer = 0.02
    gt = Recorder(node, Odometry, "ground_truth", QOS_DEFAULT)
    diags = Recorder(node, DiagnosticArray, "diagnostics", QOS_DEFAULT)
    pub = node.create_publisher(JointState, "command", QOS_DEFAULT)
    try:
        assert wait_for(lambda: gt.items, 5.0)
        assert wait_for(lambda: pub.get_subscription_count() > 0, 5.0)
        time.sleep(0.2)  # straight driving before the command
        good = command_to_msg(Command(steer, SPEED), seconds_to_stamp(0.0))
        bad_nan = command_to_msg(Command(math.nan, SPEED), seconds_to_stamp(0.0))
        bad_joints = JointState(name=["wheel"], position=[0.1], velocity=[1.0])
        bad_reverse = command_to_msg(Command(-0.1, -2.0), seconds_to_stamp(0.0))
        for _ in range(10):  # 1 s wall, 2 s sim
            pub.publish(good)
            time.sleep(0.1)
        sent_bad = 9
        for i in range(sent_bad):  # then only invalid ones: the good one must be held
            pub.publish((bad_nan, bad_joints, bad_reverse)[i % 3])
            time.sleep(0.1)
        assert wait_for(lambda: any(int(diag_values(m)["commands_invalid"]) == sent_bad
                                    for _, _, m in diags.snapshot()), 3.0)
    finally:
        node.destroy_subscription(gt.sub)
        node.destroy_subscription(diags.sub)
        node.destroy_publisher(pub)

    rows = np.array([(stamp_to_seconds(m.header.stamp), m.pose.pose.position.x,
                      m.pose.pose.position.y, quaternion_to_yaw(m.pose.pose.orientation),
                      m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.angular.z)
                     for _, _, m in gt.snapshot()])
    steps = np.round(rows[:, 0] / STEP).astype(int)
    np.testing.assert_allclose(rows[:, 0], steps * STEP, atol=1e-9)
    turning = np.flatnonzero(rows[:, 6] != 0.0)
    assert turning.size > 200, "the command did not reach the plant"  # of ~380 steps (1.9 s wall)
    first = steps[turning[0]]                                   # first step with the steer
    last_straight = steps[turning[0] - 1] if turning[0] > 0 else 0
    assert np.all(rows[: turning[0], 6] == 0.0) and np.all(rows[: turning[0], 2] == 0.0)

    vehicle = load_vehicle(config_dir() / "vehicle_sedan.yaml")
    best = None
    for k in range(last_straight + 1, first + 1):   # lost messages: try each possible step
        plant = SingleTrackPlant(vehicle)
        plant.reset(0.0, 0.0, 0.0, SPEED)
        replay = {0: plant.state}
        for i in range(1, steps[-1] + 1):
            replay[i] = plant.advance(steer if i >= k else 0.0, SPEED, STEP)
        ref = np.array([(replay[i].x, replay[i].y, replay[i].yaw, replay[i].v_x,
                         replay[i].v_y, replay[i].yaw_rate) for i in steps])
        err = np.abs(rows[:, 1:] - ref).max(axis=0)
        if best is None or err[0] + err[1] < best[0][0] + best[0][1]:
            best = (err, ref)
    err, ref = best
    # same plant, same steps, same commands (the invalid ones ignored): equal up to rounding
    assert err[0] < 1e-6 and err[1] < 1e-6, err        # x, y (m)
    assert err[2] < 1e-7, err                           # yaw (rad; quaternion round trip)
    assert np.all(err[3:] < 1e-9), err                  # v_x, v_y, yaw rate
    # the sedan turns left on a positive steer, at about v delta / (L + K_v v^2)
    assert rows[-1, 2] > 1.0 and rows[-1, 6] == pytest.approx(SPEED * steer / 2.7, rel=0.1)
    d = diag_values(diags.snapshot()[-1][2])
    assert int(d["commands_invalid"]) == sent_bad and d["plant_failed"] == "false"
    assert int(d["commands_received"]) == 10 + sent_bad
    assert float(d["steer_command"]) == pytest.approx(steer)
    print(f"\nground truth vs in-process plant over {rows[-1, 0] - rows[0, 0]:.1f} s: "
          f"max |dx|, |dy| = {err[0]:.2e}, {err[1]:.2e} m; {d['commands_invalid']} invalid "
          f"commands ignored ({d['last_invalid_command']})")


def test_lidar_rate_latency_and_noise(sim_graph):
    proc, node, clock = sim_graph
    lidar = Recorder(node, PoseWithCovarianceStamped, "lidar_pose", QOS_DEFAULT)
    gt = Recorder(node, Odometry, "ground_truth", QOS_DEFAULT)
    try:
        # 90 poses (9 s of sim time; 4.5 s of wall time at the simulator's 2x real time): a
        # wait on the count, since a busy host slows the simulation below its real-time factor
        wait_for(lambda: len(lidar.items) >= 90, 60.0)
    finally:
        node.destroy_subscription(lidar.sub)
        node.destroy_subscription(gt.sub)
    items = lidar.snapshot()
    stamps = np.array([stamp_to_seconds(m.header.stamp) for _, _, m in items])
    # 10 Hz in sim time: on the 0.1 s grid, one per period (a few may be lost when this
    # process is overloaded: reliable, depth 10)
    ticks = stamps / 0.1
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-5)
    assert np.median(np.diff(stamps)) == pytest.approx(0.1, abs=1e-6)
    assert len(items) > 80 and len(items) >= 0.9 * (round(ticks[-1] - ticks[0]) + 1)
    received = np.array([r for r, _, _ in items])
    wall_rate = (len(items) - 1) / ((received[-1] - received[0]) * 1e-9)  # RTF x 10 Hz
    # published right after the /clock of the step at stamp + latency (latency a whole number
    # of steps) and before the next step's: exact. Checked on the pose messages whose two
    # /clock messages this process received (a busy process loses some of the 200 /clock
    # messages a second: the writer keeps 10), which must be half of them or more.
    clock_published = {round(stamp_to_seconds(m.clock) / STEP): p for _, p, m in clock.snapshot()}
    release = np.round((stamps + LATENCY) / STEP).astype(int)
    both = [(p, clock_published[k], clock_published[k + 1])
            for (_, p, _), k in zip(items, release)
            if k in clock_published and k + 1 in clock_published]
    assert len(both) >= 0.5 * len(items), (len(both), len(items))
    assert all(c0 <= p <= c1 for p, c0, c1 in both), both
    # sim time at receipt (the last /clock received published before it), printed only: it
    # depends on this process's load
    delay = clock.sim_at(received) - stamps
    m = items[0][2]
    assert m.header.frame_id == "map"
    assert m.pose.covariance[0] == pytest.approx(SIGMA_XY**2)
    truth = {round(stamp_to_seconds(g.header.stamp) / STEP): g for _, _, g in gt.snapshot()}
    ex = [m.pose.pose.position.x - truth[round(s / STEP)].pose.pose.position.x
          for (_, _, m), s in zip(items, stamps) if round(s / STEP) in truth]
    assert len(ex) > 50
    assert np.std(ex) == pytest.approx(SIGMA_XY, rel=0.35)
    assert abs(np.mean(ex)) < 4 * SIGMA_XY / math.sqrt(len(ex))
    print(f"\nlidar: {1 / np.diff(stamps).mean():.2f} Hz sim ({wall_rate:.1f} Hz wall), "
          f"delay stamp -> receipt {np.nanmedian(delay) * 1e3:.1f} ms sim (median), "
          f"x noise sd {np.std(ex) * 1e3:.1f} mm")


def test_imu_rate_and_gyro_bias(sim_graph):
    proc, node, clock = sim_graph
    imu = Recorder(node, ImuMsg, "imu", QOS_IMU)
    gt = Recorder(node, Odometry, "ground_truth", QOS_DEFAULT)
    try:
        time.sleep(3.0)
    finally:
        node.destroy_subscription(imu.sub)
        node.destroy_subscription(gt.sub)
    items = imu.snapshot()
    stamps = np.array([stamp_to_seconds(m.header.stamp) for _, _, m in items])
    span = stamps[-1] - stamps[0]
    # 100 Hz in sim time: one sample per 0.01 s step (a few may be lost under load)
    assert np.median(np.diff(stamps)) == pytest.approx(0.01, abs=1e-6)
    assert (len(items) - 1) / span == pytest.approx(100.0, rel=0.1)
    truth = {round(stamp_to_seconds(g.header.stamp) / STEP): g.twist.twist.angular.z
             for _, _, g in gt.snapshot()}
    err = np.array([m.angular_velocity.z - truth[round(s / STEP)]
                    for (_, _, m), s in zip(items, stamps) if round(s / STEP) in truth])
    assert len(err) > 400
    sigma = 0.005  # config/chassis_sim.yaml imu_gyro_sigma
    assert err.mean() == pytest.approx(BIAS, abs=4 * sigma / math.sqrt(len(err)))
    m = items[-1][2]
    assert m.header.frame_id == "base_link" and m.orientation_covariance[0] == -1.0
    assert m.linear_acceleration.z == pytest.approx(9.81)
    print(f"\nimu: {(len(items) - 1) / span:.1f} Hz sim, mean yaw-rate error "
          f"{err.mean():.5f} rad/s (bias {BIAS}) over {len(err)} samples")


def test_wall_clock_mode_stamps_with_the_node_clock(tmp_path):
    domain = new_domain_id()
    proc = start_sim(domain, tmp_path, "initial_speed:=5.0")
    try:
        with test_node(domain, "probe_wall_clock") as node:
            clock = ClockRecorder(node)
            gt = Recorder(node, Odometry, "ground_truth", QOS_DEFAULT)
            assert wait_for(lambda: len(gt.items) > 5, 20.0), proc.log()
            time.sleep(1.5)
            items = gt.snapshot()
        assert not clock.items  # not a time source
        ns = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                       for _, _, m in items], dtype=np.int64)
        stamps = (ns - ns[0]) * 1e-9  # (absolute seconds as a float lose 0.2 us)
        published = np.array([p for _, p, _ in items], dtype=np.int64)
        # the stamps are the node's system time: each shortly before its publication (the sim
        # catches up after a late timer), advancing at wall-clock rate
        lag = (published - ns) * 1e-9
        # (a few ms idle; on a busy host the catch-up runs up to max_catchup_steps (10) steps
        # late, 0.029 s median measured at load 7)
        assert 0.0 <= np.median(lag) < 10 * STEP, np.median(lag)
        assert np.polyfit((published - published[0]) * 1e-9, stamps, 1)[0] == pytest.approx(
            1.0, rel=0.05)
        assert np.median(np.diff(stamps)) == pytest.approx(STEP, abs=1e-6)
        x = np.array([m.pose.pose.position.x for _, _, m in items])
        # 5 m/s in stamp time; a backlog dropped under load moves the stamps on without the
        # vehicle (module docstring), so allow a few such gaps when the machine is busy
        ratio = np.diff(x) / np.diff(stamps)
        assert np.mean(np.abs(ratio - 5.0) < 1e-5) > 0.9, ratio
    finally:
        proc.stop()


def test_plant_failure_freezes_the_simulation_without_crashing(tmp_path):
    domain = new_domain_id()
    proc = start_sim(domain, tmp_path, "plant:=mb", "initial_speed:=0.6",
                     "publish_clock:=true", f"real_time_factor:={RTF}", "diagnostics_period:=0.2")
    try:
        with test_node(domain, "probe_failure") as node:
            gt = Recorder(node, Odometry, "ground_truth", QOS_DEFAULT)
            lidar = Recorder(node, PoseWithCovarianceStamped, "lidar_pose", QOS_DEFAULT)
            diags = Recorder(node, DiagnosticArray, "diagnostics", QOS_DEFAULT)
            pub = node.create_publisher(JointState, "command", QOS_DEFAULT)
            assert wait_for(lambda: gt.items, 20.0), proc.log()
            assert wait_for(lambda: pub.get_subscription_count() > 0, 5.0)

            def errors():
                return [m.status[0] for _, _, m in diags.snapshot()
                        if m.status[0].level == DiagnosticStatus.ERROR]

            def stop_until_it_fails():
                # the stop command again on every poll: the publisher may see the node's
                # subscription before the node has matched it (a first message is then lost)
                pub.publish(command_to_msg(Command(0.0, 0.0), seconds_to_stamp(0.0)))
                return errors()

            # v = 0.6 exp(-t): below 0.25 m/s after 0.88 s of sim time (0.44 s wall)
            assert wait_for(stop_until_it_fails, 10.0), proc.log()
            n_lidar = len(lidar.snapshot())
            time.sleep(0.5)
            after = [m for _, _, m in gt.snapshot()][-20:]
            assert proc.alive(), proc.log()
            assert len(lidar.snapshot()) <= n_lidar + 1  # at most one in flight
        error = errors()[0]
        assert "below the multi-body plant's" in error.message
        assert diag_values(DiagnosticArray(status=[error]))["plant_failed"] == "true"
        # ground truth still published, stamps advancing, state frozen
        assert stamp_to_seconds(after[-1].header.stamp) > stamp_to_seconds(after[0].header.stamp)
        assert len({(m.pose.pose.position.x, m.twist.twist.linear.x) for m in after}) == 1
        assert 0.2 < after[-1].twist.twist.linear.x < 0.25  # the last good state
    finally:
        assert proc.stop() == 0


@pytest.mark.parametrize("params, reason", [
    (("plant:=mb", "initial_speed:=0.2"), "below the multi-body plant's 0.5 m/s"),
    (("plant:=bicycle",), "plant = 'bicycle' is not one of st, mb"),
    (("vehicle_file:=/nonexistent/vehicle.yaml",), "cannot read"),
])
def test_unusable_start_up_parameters_end_the_node_with_the_reason(tmp_path, params, reason):
    proc = start_sim(new_domain_id(), tmp_path, *params)
    try:
        proc.proc.wait(20.0)
    finally:
        rc = proc.stop()
    assert rc == 1 and reason in proc.log_path.read_text()


# ---------------------------------------------------------------------------------------------
# lockstep


class LockstepController:
    """Plays the controller of a lockstep graph: on each /clock at a multiple of the control
    period it answers with a command stamped with that time (steer a known function of it),
    except at the stamps in `skip` (which it answers late, one period after, as stale)."""

    def __init__(self, node, skip=(), answer=True):
        self.pub = node.create_publisher(JointState, "command", QOS_DEFAULT)
        self.answer = answer
        self.skip = set(skip)
        self.sent: list[int] = []
        node.create_subscription(Clock, "/clock", self._on_clock, QoSProfile(depth=1000))

    @staticmethod
    def steer(ns: int) -> float:
        return 0.02 * math.sin(2.0 * math.pi * ns * 1e-9)

    def _on_clock(self, msg) -> None:
        ns = msg.clock.sec * 10**9 + msg.clock.nanosec
        if not self.answer or ns % PERIOD_NS or ns in self.sent:
            return
        if ns - PERIOD_NS in self.skip:  # the skipped one, now stale: must not be applied
            self.pub.publish(command_to_msg(Command(0.3, SPEED), seconds_to_stamp(
                (ns - PERIOD_NS) * 1e-9)))
        if ns in self.skip:
            return
        self.sent.append(ns)
        self.pub.publish(command_to_msg(Command(self.steer(ns), SPEED),
                                        seconds_to_stamp(ns * 1e-9)))


PERIOD_NS = 20_000_000


def replay_lockstep(answered_ns: list[int], latency_ns: int, n_steps: int):
    """The states an in-process SingleTrackPlant goes through when the command stamped t acts
    from the first step t_n >= t + latency (the lockstep rule), from (0, 0, 0, SPEED)."""
    plant = SingleTrackPlant(load_vehicle(config_dir() / "vehicle_sedan.yaml"))
    plant.reset(0.0, 0.0, 0.0, SPEED)
    queue = sorted(answered_ns)
    steer, states = 0.0, [plant.state]
    for n in range(n_steps):
        t_n = n * 10_000_000
        while queue and queue[0] + latency_ns <= t_n:
            steer = LockstepController.steer(queue.pop(0))
        states.append(plant.advance(steer, SPEED, STEP))
    return states


@pytest.mark.timeout(180)
def test_lockstep_gate_command_latency_and_step_timeout(tmp_path):
    """Lockstep: no simulated time before the first answer (t_0 re-sent meanwhile); then each
    control period waits for the command stamped at its start, which acts command_latency later
    (stamp-ordered, exact: the trajectory equals the in-process replay of the same rule, float
    rounding aside); a period left unanswered advances after step_timeout with the last command
    held, counted; its late answer is stale and dropped; the rate stays under the bound."""
    domain = new_domain_id()
    # timeout: long enough that this process answers every other period in time on a busy host
    # (0.5 s was not, at a load average of 18), short enough to keep the test short
    latency, timeout, rtf = 0.03, 3.0, 10.0
    proc = start_sim(domain, tmp_path, "publish_clock:=true", "lockstep:=true",
                     f"real_time_factor:={rtf}", f"initial_speed:={SPEED}",
                     f"command_latency:={latency}", f"step_timeout:={timeout}",
                     "diagnostics_period:=0.1")
    skip = 600_000_000  # 0.6 s
    try:
        with test_node(domain, "probe_lockstep") as node:
            clock = ClockRecorder(node)
            imu = Recorder(node, ImuMsg, "imu", QOS_IMU)
            gt = Recorder(node, Odometry, "ground_truth", QOS_DEFAULT)
            diags = Recorder(node, DiagnosticArray, "diagnostics", QOS_DEFAULT)
            Recorder(node, PoseWithCovarianceStamped, "lidar_pose", QOS_DEFAULT)  # the gate
            controller = LockstepController(node, skip={skip}, answer=False)
            # the gate: t_0 is published (and re-sent after RESEND_PERIOD = 1 s), time stands
            assert wait_for(lambda: len(clock.items) >= 2, 20.0), proc.log()
            time.sleep(0.3)
            assert {stamp_to_seconds(m.clock) for _, _, m in clock.snapshot()} == {0.0}
            assert {stamp_to_seconds(m.header.stamp) for _, _, m in imu.snapshot()} == {0.0}
            controller.answer = True
            controller.pub.publish(command_to_msg(Command(controller.steer(0), SPEED),
                                                  seconds_to_stamp(0.0)))
            controller.sent.append(0)
            t_start = time.monotonic()
            assert wait_for(lambda: clock.snapshot() and
                            stamp_to_seconds(clock.snapshot()[-1][2].clock) >= 2.0, 60.0), \
                proc.log()
            wall = time.monotonic() - t_start
            assert wait_for(lambda: any(int(diag_values(m)["steps"]) >= 200
                                        for _, _, m in diags.snapshot()), 5.0)
            controller.answer = False
            sent = list(controller.sent)
            rows = [(round(stamp_to_seconds(m.header.stamp) / STEP), m)
                    for _, _, m in gt.snapshot()]
            d = [diag_values(m) for _, _, m in diags.snapshot()
                 if int(diag_values(m)["steps"]) >= 200][0]
            clock_items = clock.snapshot()
            imu_items = imu.snapshot()
    finally:
        proc.stop()
    # every ground truth equals the replay of the lockstep rule with the answered stamps
    n_max = max(n for n, _ in rows)
    ref = replay_lockstep(sent, int(round(latency * 1e9)), n_max)
    err = max(max(abs(m.pose.pose.position.x - ref[n].x), abs(m.pose.pose.position.y - ref[n].y))
              for n, m in rows)
    assert len({n for n, _ in rows}) == n_max + 1  # one per step, none lost
    assert err < 1e-6, err
    assert abs(ref[n_max].y) > 0.01  # the commands did steer it
    # the unanswered period: one timeout, its late answer dropped, nothing else late
    assert d["mode"] == "lockstep" and int(d["step_timeouts"]) == 1, d
    assert int(d["commands_late"]) == 1 and int(d["commands_invalid"]) == 0, d
    # at most rtf x real time (2 s simulated; + the 0.5 s timeout)
    assert wall >= 2.0 / rtf + timeout - 0.05, wall
    # per step: /clock t_n published before the IMU sample stamped t_n (first publications;
    # the gate re-sends both)
    clock_pub, imu_pub = {}, {}
    for _, p, m in clock_items:
        clock_pub.setdefault(stamp_to_seconds(m.clock), p)
    for _, p, m in imu_items:
        imu_pub.setdefault(stamp_to_seconds(m.header.stamp), p)
    assert len(imu_pub) > 190
    assert all(clock_pub[t] <= p for t, p in imu_pub.items()), "an IMU sample before its /clock"
    print(f"\nlockstep: 2 s simulated in {wall:.2f} s wall (bound {rtf:g} x, one "
          f"{timeout:g} s timeout), max |x, y - replay| {err:.1e} m")
