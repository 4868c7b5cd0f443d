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
from diagnostic_msgs.msg import DiagnosticArray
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
        self.commands: list[tuple[float, ifc.Command]] = []
        self.diags: list = []
        self.pub_path = node.create_publisher(PathMsg, ifc.TOPIC_PATH, ifc.QOS_LATCHED)
        self.pub_prof = node.create_publisher(PointCloud2, ifc.TOPIC_PATH_PROFILE, ifc.QOS_LATCHED)
        self.pub_odom = node.create_publisher(Odometry, ifc.TOPIC_ODOM, ifc.QOS_DEFAULT)
        node.create_subscription(JointState, ifc.TOPIC_COMMAND, self._on_cmd, ifc.QOS_DEFAULT)
        node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                 lambda m: self.diags.append(m.status[0]), ifc.QOS_DEFAULT)
        self.odom_on = True
        self.road = built_in("double_lane").path
        self.timer = node.create_timer(0.02, self._odom)

    def _on_cmd(self, msg):
        self.commands.append((time.monotonic(), ifc.command_from_msg(msg)))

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

    def set_params(self, **values):
        return set_double_parameters(self.node, "vmpc_controller", **values)


@pytest.fixture
def graph(tmp_path):
    domain = new_domain_id()
    proc = NodeProcess("vmpc_controller", domain, tmp_path, "--params-file", str(CONFIG))
    with test_node(domain) as node:
        h = Harness(node)
        h.proc = proc
        assert wait_for(lambda: h.pub_path.get_subscription_count() > 0, 20.0), proc.log()
        h.send_path(h.road)
        yield h
    proc.stop()


def test_commands_diagnostics_watchdog_retune_and_bad_path(graph):
    h = graph
    assert wait_for(lambda: len(h.commands) > 60, 20.0), h.proc.log()
    # rate: one command per 0.02 s tick
    t = np.array([c[0] for c in h.commands[-50:]])
    assert np.median(np.diff(t)) == pytest.approx(0.02, abs=0.004)
    # 0.2 m left of the path: steers right, inside the limits; speed held near the profile
    steer = np.array([c[1].steer for c in h.commands[-20:]])
    assert np.all(steer < 0.0) and np.all(np.abs(steer) <= 0.5236)
    assert h.commands[-1][1].speed == pytest.approx(SPEED, abs=0.05)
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
    assert h.commands[-1][1].speed == pytest.approx(SPEED, abs=0.05)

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
