"""vmpc_controller over real DDS: the node in its own process, driven and observed by the test.

The test plays localization (odometry at 50 Hz of a vehicle sitting on the path start at
10 m/s) and the path server (the double-lane road, latched), and checks commands, diagnostics,
the odometry watchdog, live re-tuning and path refusal. Reference values: the node's
parameters (config/vmpc_controller.yaml) and the road's specification.
"""

import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry, Path as PathMsg
from sensor_msgs.msg import JointState, PointCloud2

from ros_graph import NodeProcess, new_domain_id, set_double_parameters, test_node, wait_for
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.sim.scenarios import built_in

CONFIG = Path(__file__).resolve().parents[1] / "config" / "vmpc_controller.yaml"
SPEED = 10.0


class Harness:
    def __init__(self, node):
        self.node = node
        self.commands: list[tuple[float, ifc.Command]] = []  # (receipt time, command)
        self.command_stamps: list[float] = []  # s: the commands' stamps (the controller's tick)
        self.diags: list = []
        self.pub_path = node.create_publisher(PathMsg, ifc.TOPIC_PATH, ifc.QOS_LATCHED)
        self.pub_prof = node.create_publisher(PointCloud2, ifc.TOPIC_PATH_PROFILE, ifc.QOS_LATCHED)
        self.pub_odom = node.create_publisher(Odometry, ifc.TOPIC_ODOM, ifc.QOS_DEFAULT)
        node.create_subscription(JointState, ifc.TOPIC_COMMAND, self._on_cmd, ifc.QOS_DEFAULT)
        node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                 lambda m: self.diags.append(m.status[0]), ifc.QOS_DEFAULT)
        self.odom_on = True
        self.odom_sent: list[float] = []
        self.road = built_in("double_lane").path
        self.timer = node.create_timer(0.02, self._odom)

    def _on_cmd(self, msg):
        self.commands.append((time.monotonic(), ifc.command_from_msg(msg)))
        self.command_stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)

    def send_path(self, path, speed=SPEED):
        m, c = ifc.path_to_msgs(path, speed, self.node.get_clock().now().to_msg())
        self.pub_path.publish(m)
        self.pub_prof.publish(c)

    def _odom(self):
        if not self.odom_on:
            return
        msg = Odometry()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id, msg.child_frame_id = ifc.MAP_FRAME, ifc.BASE_FRAME
        msg.pose.pose.position.x = float(self.road.x[0])
        msg.pose.pose.position.y = float(self.road.y[0]) + 0.2  # 0.2 m left of the path
        msg.pose.pose.orientation = ifc.yaw_to_quaternion(float(self.road.heading[0]))
        msg.twist.twist.linear.x = SPEED
        self.pub_odom.publish(msg)
        self.odom_sent.append(time.monotonic())

    def set_params(self, **values):
        return set_double_parameters(self.node, "vmpc_controller", **values)


@pytest.fixture(params=["odom", "timer"])
def graph(tmp_path, request):
    domain = new_domain_id()
    proc = NodeProcess("vmpc_controller", domain, tmp_path, "--params-file", str(CONFIG),
                       "-p", f"trigger:={request.param}")
    with test_node(domain) as node:
        h = Harness(node)
        h.proc = proc
        h.trigger = request.param
        assert wait_for(lambda: h.pub_path.get_subscription_count() > 0, 20.0), proc.log()
        h.send_path(h.road)
        yield h
    proc.stop()


def test_commands_diagnostics_watchdog_retune_and_bad_path(graph):
    h = graph
    # the path taken (its intake is a child process, at a lower priority once started: on a
    # host with both cores busy it arrives later than the first commands), then 20 commands
    # computed with it
    assert wait_for(lambda: any(d.message == "tracking" for d in h.diags), 30.0), h.proc.log()
    n = len(h.commands)
    assert wait_for(lambda: len(h.commands) >= max(n + 20, 60), 20.0), h.proc.log()
    # rate: one command per 0.02 s tick (trigger timer), per odometry (trigger odom: this
    # process's 50 Hz timer, which a busy host delays), by the commands' stamps (the
    # controller's tick times: a busy host also delays this process's receipt of them, and a
    # late batch received at once has receipt gaps near 0)
    t = np.array(h.command_stamps[-50:])
    period = 0.02 if h.trigger == "timer" else np.median(np.diff(h.odom_sent[-50:]))
    assert np.median(np.diff(t)) == pytest.approx(period, abs=0.004)
    # 0.2 m left of the path: steers right, inside the limits; speed held near the profile
    steer = np.array([c[1].steer for c in h.commands[-20:]])
    assert np.all(steer < 0.0) and np.all(np.abs(steer) <= 0.5236)
    # (waited for: an odometry stall beyond odom_timeout on a busy host is a safe stop that
    # ramps the speed down at max_decel until the odometry is back)
    assert wait_for(lambda: abs(h.commands[-1][1].speed - SPEED) <= 0.05, 10.0), \
        h.commands[-1][1].speed
    assert wait_for(lambda: any(d.message == "tracking" for d in h.diags), 5.0)
    ok = [d for d in h.diags if d.message == "tracking"][-1]
    values = {kv.key: kv.value for kv in ok.values}
    assert float(values["e_y_m"]) == pytest.approx(0.2, abs=0.01)
    assert values["status"] in ("solved", "solved_inaccurate")

    # live re-tune: a bad value is rejected with its reason, a good one is taken
    (res,) = h.set_params(weight_steer_increment=-5.0)
    assert not res.successful and "out of range" in res.reason
    (res,) = h.set_params(weight_steer_increment=50.0)
    assert res.successful
    # ... and changes behaviour: a tighter steering limit bounds the next commands
    before = abs(h.commands[-1][1].steer)
    assert before > 0.02
    (res,) = h.set_params(steer_angle_limit=0.01)
    assert res.successful
    n_cmd = len(h.commands)
    assert wait_for(lambda: len(h.commands) > n_cmd + 30, 5.0)
    assert max(abs(c.steer) for _, c in h.commands[-10:]) <= 0.01 + 1e-12
    (res,) = h.set_params(steer_angle_limit=0.5236)
    assert res.successful

    # a bad path (two coincident points) is refused; the old one keeps being tracked
    n = len(h.diags)
    bad_msg, bad_prof = ifc.path_to_msgs(built_in("double_lane").path, SPEED,
                                         h.node.get_clock().now().to_msg())
    bad_msg.poses[3].pose.position = bad_msg.poses[2].pose.position
    h.pub_path.publish(bad_msg)
    h.pub_prof.publish(bad_prof)
    assert wait_for(lambda: any("path refused" in d.message for d in h.diags[n:]), 5.0)
    count = len(h.commands)
    assert wait_for(lambda: len(h.commands) > count + 10, 5.0)
    # at the path's speed (a busy test process whose odometry stalls past odom_timeout makes
    # the controller slow down for a moment and come back at max_accel: waited for)
    assert wait_for(lambda: h.commands[-1][1].speed == pytest.approx(SPEED, abs=0.05), 5.0), \
        h.commands[-1]

    # odometry stops: within odom_timeout (0.2 s) + one tick the speed command starts to fall
    # at the deceleration limit (3 m/s^2 -> 0.06 m/s a tick) and the steering is held
    h.odom_on = False
    t_off = time.monotonic()
    assert wait_for(lambda: h.commands[-1][1].speed < SPEED - 0.1, 3.0)
    first_drop = next(c for c in h.commands if c[0] > t_off and c[1].speed < SPEED - 1e-6)
    assert first_drop[0] - t_off < 0.2 + 0.02 + 0.1  # + DDS and scheduling slack
    assert wait_for(lambda: h.commands[-1][1].speed == 0.0, 6.0)
    held = [c[1].steer for c in h.commands if c[0] > t_off + 0.3]
    assert len(held) > 100 and len(set(held)) == 1
    assert any(d.message.startswith("stopping: odometry") for d in h.diags)


# ---------------------------------------------------------------------------------------------
# lockstep: the test plays chassis_sim (/clock) and localization_bridge (odom at every 10 ms)

from rosgraph_msgs.msg import Clock  # noqa: E402

from vmpc_ros.estimation.localizer import UNESTIMATED_VARIANCE  # noqa: E402


@pytest.mark.timeout(120)
def test_lockstep_answers_each_control_instant_once_after_clock_and_path(tmp_path):
    """Reference values: the lockstep rule of the node's docstring; the deceleration limit of
    config/vmpc_controller.yaml (3 m/s^2: 0.06 m/s per 0.02 s tick)."""
    domain = new_domain_id()
    proc = NodeProcess("vmpc_controller", domain, tmp_path, "--params-file", str(CONFIG),
                       "-p", "lockstep:=true", "-p", "use_sim_time:=true",
                       "-p", "diagnostics_every:=1")
    ms = 1_000_000
    with test_node(domain, "probe_lockstep") as node:
        commands, diags = [], []
        node.create_subscription(JointState, ifc.TOPIC_COMMAND, lambda m: commands.append(
            (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, ifc.command_from_msg(m))),
            ifc.QOS_DEFAULT)
        node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                 lambda m: diags.append(m.status[0]), ifc.QOS_DEFAULT)
        pub_clock = node.create_publisher(Clock, "/clock", ifc.QOS_DEFAULT)
        pub_odom = node.create_publisher(Odometry, ifc.TOPIC_ODOM, ifc.QOS_DEFAULT)
        pub_path = node.create_publisher(PathMsg, ifc.TOPIC_PATH, ifc.QOS_LATCHED)
        pub_prof = node.create_publisher(PointCloud2, ifc.TOPIC_PATH_PROFILE, ifc.QOS_LATCHED)
        road = built_in("double_lane").path
        try:
            # (a node's start on a busy 2-core host has taken over 20 s)
            assert wait_for(lambda: pub_odom.get_subscription_count() > 0 and
                            pub_clock.get_subscription_count() >= 2, 60.0), proc.log()

            def clock(ns):
                pub_clock.publish(Clock(clock=ifc.seconds_to_stamp(ns * 1e-9)))

            def odom(ns, unusable=False):
                msg = Odometry()
                msg.header.stamp = ifc.seconds_to_stamp(ns * 1e-9)
                msg.header.frame_id, msg.child_frame_id = ifc.MAP_FRAME, ifc.BASE_FRAME
                msg.pose.pose.position.x = float(road.x[0]) + SPEED * ns * 1e-9
                msg.pose.pose.position.y = float(road.y[0])
                msg.pose.pose.orientation = ifc.yaw_to_quaternion(float(road.heading[0]))
                msg.twist.twist.linear.x = SPEED
                if unusable:
                    msg.pose.covariance = [UNESTIMATED_VARIANCE if i % 7 == 0 else 0.0
                                           for i in range(36)]
                pub_odom.publish(msg)

            # t_0 before the path: no answer (it waits for the path), the diagnostics say why;
            # re-sent as chassis_sim's start gate does (the node's side may match later)
            def waiting():
                clock(0)
                odom(0)
                return any("waiting for the path" in d.message for d in diags)

            assert wait_for(waiting, 10.0, interval=0.3), proc.log()
            assert not commands
            m, c = ifc.path_to_msgs(road, SPEED, ifc.seconds_to_stamp(0.0))
            pub_path.publish(m)
            pub_prof.publish(c)
            assert wait_for(lambda: len(commands) == 1, 5.0), proc.log()
            assert commands[0][0] == 0 and commands[0][1].speed == pytest.approx(SPEED)
            # an odometry before its /clock waits for it; one between instants is not answered
            odom(10 * ms)
            odom(20 * ms)
            time.sleep(0.5)
            assert len(commands) == 1
            clock(10 * ms)
            time.sleep(0.3)
            assert len(commands) == 1
            clock(20 * ms)
            assert wait_for(lambda: len(commands) == 2, 5.0)
            assert commands[1][0] == 20 * ms
            # a repeated odometry of 20 ms: the same command again, no new tick
            odom(20 * ms)
            assert wait_for(lambda: len(commands) == 3, 5.0)
            assert commands[2] == commands[1]
            # no odometry for 40 ms (the simulator timed out): /clock 60 ms ticks (watchdog)
            for t in (30, 40, 50, 60):
                clock(t * ms)
            assert wait_for(lambda: len(commands) == 4, 5.0)
            assert commands[3][0] == 60 * ms
            clock(80 * ms)  # still no odometry: the watchdog answers each instant
            assert wait_for(lambda: len(commands) == 5, 5.0)
            assert commands[4][0] == 80 * ms
            odom(80 * ms)   # its odometry comes later: answered already, same command
            assert wait_for(lambda: len(commands) == 6, 5.0)
            assert commands[5] == commands[4]
            # an odometry without an estimate is answered, as none: a controlled stop
            for t in (90, 100):
                clock(t * ms)
            odom(100 * ms, unusable=True)
            assert wait_for(lambda: len(commands) == 7, 5.0)
            assert commands[6][0] == 100 * ms
            assert commands[6][1].speed == pytest.approx(commands[5][1].speed - 0.06, abs=1e-6)
            assert wait_for(lambda: any(d.message == "stopping: no odometry" for d in diags), 15.0)
            triggers = [{kv.key: kv.value for kv in d.values}.get("trigger") for d in diags]
            assert "lockstep" in triggers and "watchdog" in triggers
        finally:
            proc.stop()


# ---------------------------------------------------------------------------------------------
# odometry bytes the node's fast reader (control_cdr) cannot read

import struct  # noqa: E402

from rclpy.serialization import serialize_message  # noqa: E402


def big_endian_odometry(sec: int, nanosec: int, values) -> bytes:
    """A nav_msgs/Odometry in big-endian CDR (encapsulation 0x00 0x00), written by hand from
    the OMG CDR rules (each field aligned to its size after the 4-byte header): valid bytes
    that rclpy reads and control_cdr, little-endian only, does not."""
    out = bytearray(b"\x00\x00\x00\x00")

    def align(n):
        out.extend(bytes((-(len(out) - 4)) % n))

    def string(text):
        align(4)
        raw = text.encode() + b"\x00"
        out.extend(struct.pack(">I", len(raw)) + raw)

    out.extend(struct.pack(">iI", sec, nanosec))
    string(ifc.MAP_FRAME)
    string(ifc.BASE_FRAME)
    align(8)
    out.extend(struct.pack(">85d", *values))
    return bytes(out)


@pytest.mark.timeout(120)
def test_odometry_control_cdr_cannot_read_is_decoded_by_rclpy_or_counted(tmp_path):
    """Big-endian odometry is tracked like any other (rclpy's deserialization, counted as
    odom_fallback_decoded); bytes neither reads are counted (odom_undecodable, with the reason),
    the diagnostics WARN, and the odometry timeout stops the vehicle. Reference values: the
    odometry's 0.2 m lateral offset; config/vmpc_controller.yaml's odom_timeout (0.2 s)."""
    domain = new_domain_id()
    proc = NodeProcess("vmpc_controller", domain, tmp_path, "--params-file", str(CONFIG),
                       "-p", "diagnostics_every:=1")
    with test_node(domain, "probe_odom_bytes") as node:
        h = Harness(node)
        h.odom_on = False
        mode = ["big_endian"]
        road = h.road

        def raw_odom():
            stamp = node.get_clock().now().nanoseconds
            values = [0.0] * 85
            values[0], values[1] = float(road.x[0]), float(road.y[0]) + 0.2
            q = ifc.yaw_to_quaternion(float(road.heading[0]))
            values[3:7] = [q.x, q.y, q.z, q.w]
            values[43] = SPEED
            data = big_endian_odometry(stamp // 10**9, stamp % 10**9, values)
            if mode[0] == "garbage":   # a little-endian odometry cut short
                data = serialize_message(Odometry())[:100]
            h.pub_odom.publish(data)   # bytes: published as they are

        node.create_timer(0.02, raw_odom)
        try:
            assert wait_for(lambda: h.pub_path.get_subscription_count() > 0, 60.0), proc.log()
            h.send_path(road)

            def last_values(pred=lambda d: True):
                for d in reversed(h.diags):
                    v = {kv.key: kv.value for kv in d.values}
                    if "odom_undecodable" in v and pred(d):
                        return d, v
                return None, {}

            assert wait_for(lambda: last_values(lambda d: d.message == "tracking")[0], 30.0), \
                proc.log()
            d, v = last_values(lambda d: d.message == "tracking")
            assert float(v["e_y_m"]) == pytest.approx(0.2, abs=0.01)
            assert int(v["odom_fallback_decoded"]) > 0 and v["odom_undecodable"] == "0"
            # main froze the start-up's objects out of the garbage collector's full collections
            # (tens of thousands in this process; 0 without gc.freeze)
            assert int(v["gc_frozen_objects"]) > 10_000
            # the loop's part of the tick's CPU time (both from the same thread clock start)
            assert 0.0 < float(v["loop_cpu_time_s"]) <= float(v["tick_cpu_time_s"])
            assert h.commands[-1][1].steer < 0.0
            # at the path's speed (after a stall of this busy process: back at max_accel)
            assert wait_for(lambda: h.commands[-1][1].speed == pytest.approx(SPEED, abs=0.05),
                            10.0), h.commands[-1]

            mode[0] = "garbage"
            assert wait_for(lambda: h.commands[-1][1].speed < SPEED - 0.5, 10.0)
            d, v = last_values(lambda d: "undecodable" in d.message)
            assert d is not None and d.level == DiagnosticStatus.WARN
            assert d.message.startswith("stopping: odometry")  # the timeout stops the vehicle
            assert int(v["odom_undecodable"]) > 0
            assert "inside the pose and twist" in v["odom_undecodable_reason"]
            assert "rclpy" in v["odom_undecodable_reason"]
        finally:
            proc.stop()
