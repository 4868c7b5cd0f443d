"""vmpc_controller's callbacks in-process (the DDS behaviour is test_controller_node.py's):
a latched stop and a republished path, odometry from the future, refused paths, a live
use_sim_time change, a path and profile that never pair, the command rate and gap, each
checked on the commands the node publishes. Reference values:
the node's parameters (config/vmpc_controller.yaml): max_decel 3 m/s^2 and max_accel 1.5 m/s^2
per 0.02 s tick (0.06 / 0.03 m/s), steer_rate_limit 0.6 rad/s (0.012 rad per tick), a
steering limit of 0.5236 rad; the odometry below drives at 5 m/s on a 5 m/s path.
"""

import math
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from ros_graph import new_domain_id
from vmpc_ros.nodes.vmpc_controller import VmpcControllerNode
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.sim.scenarios import built_in

CONFIG = Path(__file__).resolve().parents[1] / "config" / "vmpc_controller.yaml"


def make_node(*params):
    # the path intake in a thread of this process: the tests offer it the path topics' bytes
    # (the child-process intake is tested through real processes, test_path_process.py)
    params = ("path_intake_process:=false", *params)
    rclpy.init(args=["--ros-args", "--params-file", str(CONFIG), *sum((["-p", p] for p in
                                                                       params), [])],
               domain_id=new_domain_id())
    n = VmpcControllerNode()
    sent = []
    # the node publishes the command serialized (control_cdr.CommandBytes)
    n.pub_cmd.publish = lambda m: sent.append(ifc.command_from_msg(deserialize_message(m,
                                                                                   JointState)))
    n.sent = sent
    return n


@pytest.fixture
def node():
    # trigger timer: each test calls the tick itself (with trigger odom, the default, an
    # odometry callback would tick on its own)
    n = make_node("trigger:=timer")
    yield n
    n.destroy_node()
    rclpy.try_shutdown()


@pytest.fixture
def odom_node():
    n = make_node("trigger:=odom", "diagnostics_every:=1")
    yield n
    n.destroy_node()
    rclpy.try_shutdown()


def odom(n, path, offset=0.0, stamp=None):
    o = Odometry()
    o.header.stamp = n.get_clock().now().to_msg() if stamp is None else ifc.seconds_to_stamp(stamp)
    o.pose.pose.position.x = float(path.x[10])
    o.pose.pose.position.y = float(path.y[10]) + offset
    o.pose.pose.orientation = ifc.yaw_to_quaternion(float(path.heading[10]))
    o.twist.twist.linear.x = 5.0
    return o


def deliver(n, m, c):
    """The path topics as the node gets them (serialized), processed by its intake thread
    and installed as the guard condition's callback would between two ticks."""
    n._intake.offer_path(serialize_message(m))
    n._intake.offer_profile(serialize_message(c))
    assert n._intake.wait_idle(30.0)
    n._on_path_ready()


def send_path(n, path, stamp, frame="map"):
    deliver(n, *ifc.path_to_msgs(path, 5.0, ifc.seconds_to_stamp(stamp), frame))


def test_a_republished_path_does_not_clear_a_latched_stop(node):
    path = built_in("double_lane").path
    send_path(node, path, 100.0)
    node._on_odom(serialize_message(odom(node, path, offset=3.0)))  # beyond max_lateral_error (2 m)
    node._tick()
    assert node.loop.latched is not None and "beyond the bound" in node.loop.latched
    # taken over at 5 m/s and ramped down at max_decel, the steering held at 0
    assert node.sent == [ifc.Command(0.0, pytest.approx(5.0 - 0.06, abs=1e-12))]
    send_path(node, path, 100.0)  # the same path again (path_server's publish_period)
    node._on_odom(serialize_message(odom(node, path, offset=0.0)))
    node._tick()
    assert node.loop.latched is not None
    assert node.sent[-1] == ifc.Command(0.0, pytest.approx(5.0 - 0.12, abs=1e-12))
    send_path(node, path, 101.0)  # a new path releases it
    node._on_odom(serialize_message(odom(node, path, offset=0.0)))
    node._tick()
    assert node.loop.latched is None
    # tracking again: the speed rises at max_accel towards 5 m/s, the steering moves by at
    # most one tick's rate limit from the held 0 rad
    assert len(node.sent) == 3 and node.sent[-1].speed == pytest.approx(4.88 + 0.03, abs=1e-12)
    assert abs(node.sent[-1].steer) <= 0.6 * 0.02 + 1e-12
    assert node.sent[-1].steer == node.last_tick.steer and node.last_tick.step.used_solution


def test_odometry_from_the_future_does_not_keep_the_vehicle_going(node):
    path = built_in("double_lane").path
    send_path(node, path, 100.0)
    now = node.get_clock().now().nanoseconds * 1e-9
    node._on_odom(serialize_message(odom(node, path, stamp=now + 100.0)))
    node._tick()
    assert "in the future" in node.last_tick.stop_reason
    assert node.sent == [ifc.Command(0.0, pytest.approx(5.0 - 0.06, abs=1e-12))]


def test_a_path_in_another_frame_or_too_fast_is_refused(node):
    path = built_in("double_lane").path
    send_path(node, path, 5.0, frame="odom")
    assert node.loop.path is None
    deliver(node, *ifc.path_to_msgs(path, 1e6, ifc.seconds_to_stamp(6.0)))
    assert node.loop.path is None
    send_path(node, path, 7.0)
    assert node.loop.path is not None and node.loop.path_stamp_ns == 7_000_000_000
    # the good path is tracked: a command at the profile speed, 0.5 m left of it steers right
    for _ in range(5):
        node._on_odom(serialize_message(odom(node, path, offset=0.5)))
        node._tick()
    assert [c.speed for c in node.sent] == pytest.approx([5.0] * 5, abs=1e-12)
    steer = [c.steer for c in node.sent]
    assert all(-0.5236 <= u < 0.0 for u in steer)
    assert np.all(np.abs(np.diff([0.0] + steer)) <= 0.6 * 0.02 + 1e-12)


def test_a_live_use_sim_time_change_is_refused_and_the_commands_go_on(node):
    """use_sim_time:=true on the running node was accepted, and without a /clock the node's
    timer then stopped: no command until it was set back."""
    from rclpy.parameter import Parameter
    (res,) = node.set_parameters([Parameter("use_sim_time", value=True)])
    assert not res.successful
    assert res.reason == ("use_sim_time cannot change on a running node (restart it with "
                          "-p use_sim_time:=true)")
    assert node.get_parameter("use_sim_time").value is False
    assert not node.get_clock().ros_time_is_active
    (res,) = node.set_parameters([Parameter("use_sim_time", value=False)])   # its value: a no-op
    assert res.successful
    # the timer keeps firing: 0.3 s of spinning gives commands at 50 Hz (a busy machine may
    # skip periods, hence a bound well below the 15 expected)
    n = len(node.sent)
    t_end = time.monotonic() + 0.3
    while time.monotonic() < t_end:
        rclpy.spin_once(node, timeout_sec=0.05)
    assert len(node.sent) - n >= 5


def test_a_path_and_profile_that_never_pair_are_a_warn_after_the_timeout(node):
    """Stamps that never match were ignored without a word."""
    diags = []
    node.pub_diag.publish = lambda m: diags.append(m.status[0])
    path = built_in("double_lane").path
    m, _ = ifc.path_to_msgs(path, 5.0, ifc.seconds_to_stamp(10.0))
    _, c = ifc.path_to_msgs(path, 5.0, ifc.seconds_to_stamp(11.0))
    node._intake.offer_path(serialize_message(m))
    node._intake.offer_profile(serialize_message(c))
    assert node._intake.wait_idle(30.0) and node.loop.path is None
    every = node.settings["diagnostics_every"]
    for _ in range(every):
        node._tick()
    node.publish_reports()  # the guard condition's callback, after the commands
    assert diags[-1].level == DiagnosticStatus.WARN and diags[-1].message == "stopping: no path"
    time.sleep(node._intake.pair_timeout + 0.1)
    for _ in range(every):
        node._tick()
    node.publish_reports()
    st = diags[-1]
    values = {kv.key: kv.value for kv in st.values}
    assert st.level == DiagnosticStatus.WARN and st.message.startswith(
        "stopping: no path; path and path_profile stamps differ for 1.")
    assert values["path_pairing"].endswith("(path 10.000000000 s, profile 11.000000000 s): "
                                           "no pair to use")
    assert float(values["command_rate_hz"]) > 0.0 and float(values["command_max_gap_s"]) >= 0.0


def test_the_command_rate_and_largest_gap_match_their_direct_computation(node):
    """The diagnostics' command_rate_hz and command_max_gap_s (kept as a sliding-window
    maximum) against numpy on the commands within the last COMMAND_WINDOW s: irregular gaps,
    a long one leaving the window, equal times, and a clock that jumps back."""
    from vmpc_ros.nodes.vmpc_controller import COMMAND_WINDOW
    rng = np.random.default_rng(3)
    gaps = np.concatenate((rng.integers(5, 40, 300), [900], rng.integers(0, 30, 400),
                           [2000], rng.integers(10, 25, 300))) * 1_000_000
    times = np.cumsum(gaps).tolist()
    times[600:] = [t - 30_000_000_000 for t in times[600:]]  # back by 30 s: starts over
    node._command_times.clear()
    node._gaps.clear()
    start = 0
    for i, t in enumerate(times):
        if i == 600:
            start = 600
        node._note_command(t)
        window = np.array(times[start:i + 1])
        window = window[t - window <= COMMAND_WINDOW * 1e9]
        rate, gap = node._command_rate()
        if len(window) < 2:
            assert np.isnan(rate) and np.isnan(gap)
            continue
        assert gap == float(np.max(np.diff(window))) / 1e9
        assert rate == (len(window) - 1) / ((window[-1] - window[0]) / 1e9)


def test_a_watchdog_tick_does_not_hold_back_the_odometry_that_comes_after_it(odom_node):
    # trigger odom: a tick on each odometry, at most one per half period (10 ms) of odometry
    # ticks; the watchdog ticks 1.5 periods after the last odometry tick on the latest
    # odometry. odom_to_command is measured for each odometry's first command only.
    node, path = odom_node, built_in("double_lane").path
    send_path(node, path, 100.0)
    node._on_odom(serialize_message(odom(node, path)))
    assert len(node.sent) == 1 and node._reports[-1].trigger == "odom"
    first = node._reports[-1].odom_latency
    assert 0.0 <= first < 1.0
    # the odometry goes missing: 30 ms after the last odometry tick the timer is the watchdog
    node._last_odom_tick -= 0.03
    node._on_timer()
    assert len(node.sent) == 2 and node._reports[-1].trigger == "watchdog"
    assert math.isnan(node._reports[-1].odom_latency)  # that odometry was answered already
    # the late odometry, right after the watchdog's tick: answered at once
    node._on_odom(serialize_message(odom(node, path)))
    assert len(node.sent) == 3 and node._reports[-1].trigger == "odom"
    assert 0.0 <= node._reports[-1].odom_latency < 1.0
    # another one within half a period of that odometry tick: no tick (checked only when the
    # calls were that close: a busy machine may take longer between them)
    before = node._now()
    node._on_odom(serialize_message(odom(node, path)))
    if before - node._last_odom_tick < 0.5 * node.period:
        assert len(node.sent) == 3
    assert node.odom_latencies == [r.odom_latency for r in node._reports
                                   if not math.isnan(r.odom_latency)]


def test_lockstep_counts_an_odometry_latency_once_when_the_watchdog_reuses_it():
    """Lockstep: the odometry of t_n is answered (its latency measured); the clock then passes
    t_{n+1} without its odometry, and the /clock watchdog ticks on the latest odometry, the
    same one: no second latency for it (it would be the age of the data, not the node's
    reaction: 20 ms and more)."""
    from rosgraph_msgs.msg import Clock as ClockMsg

    n = make_node("lockstep:=true", "use_sim_time:=true", "diagnostics_every:=1")
    try:
        path = built_in("double_lane").path
        send_path(n, path, 100.0)
        t0 = 100_000_000_000  # ns, a control instant (a multiple of the 20 ms period)
        n._on_clock(ClockMsg(clock=ifc.ns_to_stamp(t0)))
        n._on_odom(serialize_message(odom(n, path, stamp=t0 * 1e-9)))
        assert len(n.sent) == 1 and n._reports[-1].trigger == "lockstep"
        assert 0.0 <= n._reports[-1].odom_latency < 1.0
        n._on_clock(ClockMsg(clock=ifc.ns_to_stamp(t0 + 2 * n._period_ns)))
        assert len(n.sent) == 2 and n._reports[-1].trigger == "watchdog"
        assert math.isnan(n._reports[-1].odom_latency)
        assert len(n.odom_latencies) == 1
    finally:
        n.destroy_node()
        rclpy.try_shutdown()
