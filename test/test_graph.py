"""The whole graph in separate processes over real DDS: chassis_sim (single-track plant, in
lockstep: the time source, one control period per answered command), localization_bridge,
path_server and vmpc_controller, on the double-lane road at 50 km/h; then the localization
process is killed.

The localization is localization_bridge in its lockstep mode (`odom_trigger: imu`: one
odometry after every IMU message).

Bounds and their sources:
- max |e_y| < 0.10 m: the evaluation (no ROS, noise-free) gives 4.4 mm for vmpc_nc16 at
  50 km/h; in the graph the localization adds pose noise (2 cm sigma, 50 ms latency, filtered to
  ~8 mm) and the node R = 5000 (config/vmpc_controller.yaml); measured 25-30 mm. 0.10 m leaves
  room for a loaded CI machine (late timers) while still failing on any instability (the
  unstable graph oscillated to metres).
- lockstep: no control period advances without its command while the graph is whole
  (step_timeouts 0: the outcome does not depend on this host's load); after the kill exactly
  one does (the simulator times out once, then the controller's /clock watchdog answers).
- after the kill, the commanded speed falls within odom_timeout (0.2 s) + one tick (0.02 s) of
  the last odometry, at the deceleration limit (3 m/s^2), and reaches 0 after v / a = 4.6 s.
"""



import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from ros_graph import graph_env, new_domain_id, test_node, wait_for
from vmpc_ros.core.path import tracking_error
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.sim.scenarios import built_in
from vmpc_ros.tools.bringup import Graph, GraphSpec

SPEED = 50 / 3.6


@pytest.mark.timeout(600)
def test_graph_tracks_the_double_lane_road_and_stops_without_localization(tmp_path):
    domain = new_domain_id()
    spec = GraphSpec(road="double_lane", speed=SPEED, plant="st", real_time_factor=0.0,
                     lockstep=True)
    graph = Graph(spec, env=graph_env(domain), log_dir=tmp_path / "logs")
    road = built_in("double_lane").path
    truth, commands, clock, sim = [], [], [0.0], {}
    with test_node(domain) as node:
        node.create_subscription(
            DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
            lambda m: sim.update({kv.key: kv.value for kv in m.status[0].values})
            if m.status[0].name.startswith("chassis_sim") else None, ifc.QOS_DEFAULT)
        node.create_subscription(
            Odometry, ifc.TOPIC_GROUND_TRUTH,
            lambda m: truth.append((ifc.stamp_to_seconds(m.header.stamp), m.pose.pose.position.x,
                                    m.pose.pose.position.y,
                                    ifc.quaternion_to_yaw(m.pose.pose.orientation))),
            ifc.QOS_DEFAULT)
        node.create_subscription(
            JointState, ifc.TOPIC_COMMAND,
            lambda m: commands.append((ifc.stamp_to_seconds(m.header.stamp),
                                       ifc.command_from_msg(m))), ifc.QOS_DEFAULT)
        node.create_subscription(Clock, "/clock",
                                 lambda m: clock.__setitem__(0, ifc.stamp_to_seconds(m.clock)),
                                 ifc.QOS_DEFAULT)
        graph.start()
        try:
            def logs():
                return "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}"
                                 for p in sorted((tmp_path / "logs").glob("*.log")))

            # drive until 380 m of the 440 m road (past the S-bend)
            def far_enough():
                assert graph.dead() is None, logs()
                if not truth:
                    return False
                x, y = truth[-1][1], truth[-1][2]
                return tracking_error(road, x, y, truth[-1][3], SPEED, 0.0, 0.0).s > 380.0

            # lockstep runs as fast as the graph answers: 27 s simulated took 10 s idle and
            # over 150 s with the 2 cores at a load average of 20
            assert wait_for(far_enough, 400.0, interval=0.2), logs()
            gt = np.array(truth)
            e_y, s_hint = [], None
            for _, x, y, yaw in gt:
                err = tracking_error(road, x, y, yaw, SPEED, 0.0, 0.0, s_hint=s_hint,
                                     window=None if s_hint is None else 30.0)
                s_hint = err.s
                e_y.append(err.e_y)
            assert np.max(np.abs(e_y)) < 0.10, f"max |e_y| {np.max(np.abs(e_y)):.3f} m"
            speeds = [c.speed for t, c in commands if t > 5.0]
            assert np.median(speeds) == pytest.approx(SPEED, abs=0.2)
            assert sim["mode"] == "lockstep" and sim["step_timeouts"] == "0", sim

            # kill the localization: the controller must stop the vehicle
            graph.procs["localization_bridge"].kill()
            t_kill = clock[0]
            # one step timeout (10 s of wall time), then 4.6 s simulated at the graph's pace
            assert wait_for(lambda: commands and commands[-1][1].speed == 0.0, 120.0), logs()
            after = [(t, c) for t, c in commands if t >= t_kill]
            v0 = after[0][1].speed
            first_drop = next(t for t, c in after if c.speed < v0 - 1e-6)
            # the last odometry is at most one odom period (0.02 s) older than the kill
            assert first_drop - t_kill <= 0.2 + 0.02 + 0.02 + 0.03  # + kill delivery at 2x
            t_zero = next(t for t, c in after if c.speed == 0.0)
            assert t_zero - first_drop == pytest.approx(v0 / 3.0, abs=0.1)
            # steering held during the stop
            held = {round(c.steer, 12) for t, c in after if t > first_drop}
            assert len(held) == 1
            assert wait_for(lambda: float(sim["sim_time"]) > t_zero, 30.0)
            assert sim["step_timeouts"] == "1", sim
        finally:
            graph.stop()
