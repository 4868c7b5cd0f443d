"""The lockstep ROS graph and the in-process sensed loop give the same trajectory for the same
seed (issue 10, item 3).

The graph: chassis_sim (single-track plant, lockstep), localization_bridge (`odom_trigger:
imu`), path_server and vmpc_controller (lockstep) in separate processes over real DDS, started
by vmpc_ros.tools.bringup as `make demo` does, on the double-lane road at 50 km/h. The test
records `ground_truth` (every plant step, stamped t_n) and `command` (stamped t_n) for the
first DRIVE seconds of simulated time.

The in-process loop: `run_like_graph` with `graph_setup` read from the same three params files
plus the overrides bringup gives on the command line (initial state, plant, command latency),
on the path and speed profile path_server loads from its own params file (`load_road`), for
the same simulated time.

Tolerance: none, the trajectories are bit-identical (measured: every compared pose and command
equal to the last bit). Both sides run the same arithmetic in the same order on the same float64
inputs: parameters pass as repr() strings (exact for a float64), messages carry float64, stamps
are integer nanoseconds read as sec + nanosec 1e-9 on both sides, chassis_sim and sensed_loop
form the sensors' time the same way (`seconds(n * h_ns)`), and sensed_loop passes a lidar yaw
through its message's quaternion round trip (`message_yaw`). A difference of one ulp anywhere
(e.g. the yaw read without the round trip: steering commands then differed by up to 1e-15 rad
from 7 s on) means the two loops are not the same loop, so the test allows none.
"""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from ros_graph import graph_env, new_domain_id, test_node, wait_for
from vmpc_ros.core.params import config_dir
from vmpc_ros.evaluation.graph_params import graph_setup, run_like_graph
from vmpc_ros.loop.params_file import read_ros_parameters
from vmpc_ros.nodes.path_server import PARAMS as PATH_SERVER_PARAMS, load_road
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.tools.bringup import Graph, GraphSpec, load_road as bringup_road

SPEED = 50 / 3.6
ROAD = "double_lane"
DRIVE = 8.0      # s of simulated time compared (the approach and the start of the lane change)
TOL = 0.0        # m, rad, m/s: bit-identical (module docstring)
NS = 1_000_000_000


def _in_process(spec: GraphSpec):
    """run_like_graph with the graph's parameters: the params files plus bringup's overrides."""
    cfg = config_dir()
    start = bringup_road(spec.road).path
    setup = graph_setup(
        cfg / "chassis_sim.yaml", cfg / "localization_bridge.yaml", cfg / "vmpc_controller.yaml",
        overrides={"chassis_sim": {"plant": spec.plant, "initial_x": float(start.x[0]),
                                   "initial_y": float(start.y[0]),
                                   "initial_yaw": float(start.heading[0]),
                                   "initial_speed": spec.speed,
                                   "command_latency": float(spec.command_latency)},
                   "localization_bridge": {"odom_trigger": "imu"},
                   "vmpc_controller": {"lockstep": True}})
    values = {p.name: p.default for p in PATH_SERVER_PARAMS}
    values.update(read_ros_parameters(cfg / "path_server.yaml", "path_server"))
    values.update(road=spec.road, speed=spec.speed)
    road = load_road(values)
    # DRIVE + half a control period: the tick at t = DRIVE is the last one
    return run_like_graph(setup, road.path, road.speed, max_time=DRIVE + 0.01)


@pytest.mark.timeout(300)
def test_lockstep_graph_and_in_process_loop_give_the_same_trajectory(tmp_path):
    domain = new_domain_id()
    # gate_subscribers: the start waits for this probe's ground_truth subscription (whole record)
    spec = GraphSpec(road=ROAD, speed=SPEED, plant="st", real_time_factor=0.0, lockstep=True,
                     gate_subscribers=1)
    graph = Graph(spec, env=graph_env(domain), log_dir=tmp_path / "logs")
    truth: dict[int, tuple[float, float]] = {}  # stamp ns -> (x, y)
    commands: dict[int, tuple[float, float]] = {}
    sim = {}

    def on_truth(m):
        t = m.header.stamp.sec * NS + m.header.stamp.nanosec
        truth[t] = (m.pose.pose.position.x, m.pose.pose.position.y)

    def on_command(m):
        c = ifc.command_from_msg(m)
        commands[m.header.stamp.sec * NS + m.header.stamp.nanosec] = (c.steer, c.speed)

    with test_node(domain) as node:
        node.create_subscription(Odometry, ifc.TOPIC_GROUND_TRUTH, on_truth, ifc.QOS_DEFAULT)
        node.create_subscription(JointState, ifc.TOPIC_COMMAND, on_command, ifc.QOS_DEFAULT)
        node.create_subscription(
            DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
            lambda m: sim.update({kv.key: kv.value for kv in m.status[0].values})
            if m.status[0].name.startswith("chassis_sim") else None, ifc.QOS_DEFAULT)
        graph.start()
        try:
            def logs():
                return "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}"
                                 for p in sorted((tmp_path / "logs").glob("*.log")))

            end_ns = int(round(DRIVE * NS))

            def done():
                assert graph.dead() is None, logs()
                # by stamp, not the message of end_ns itself (the probe may miss one)
                return (bool(truth) and max(truth) >= end_ns and bool(commands)
                        and max(commands) >= end_ns)

            # lockstep: 8 s simulated take about 3 s idle; the bound allows a host ~50x slower
            # (the graph test measured 27 s simulated in 150 s at load average 20)
            assert wait_for(done, 200.0, interval=0.1), logs()
            # the last diagnostics before the stop: no period advanced without its command
            assert wait_for(lambda: "step_timeouts" in sim, 30.0), logs()
            assert sim["mode"] == "lockstep" and sim["step_timeouts"] == "0", sim
        finally:
            graph.stop()

    trace = _in_process(spec)
    assert trace.outcome == "timeout", trace.outcome  # still driving at DRIVE
    ticks = np.rint(trace.time * NS).astype(np.int64)
    assert ticks[0] == 0 and ticks[-1] == end_ns and len(ticks) == round(DRIVE / 0.02) + 1
    # the probe may lose a message (reliable, depth 10: a probe starved by a busy host misses
    # some of a burst): every tick recorded on both topics is compared, at least half of them
    # and one in the last second (a difference at any tick persists to the end)
    kept = np.array([t in truth and t in commands for t in ticks])
    assert kept.sum() >= 0.5 * len(ticks) and kept[-50:].any(), f"{kept.sum()} of {len(ticks)}"
    ticks = ticks[kept]
    graph_pose = np.array([truth[t] for t in ticks])
    graph_cmd = np.array([commands[t] for t in ticks])
    trace_x, trace_y = trace.x[kept], trace.y[kept]
    trace_steer, trace_speed = trace.steer_command[kept], trace.speed_command[kept]
    dx = np.abs(graph_pose[:, 0] - trace_x)
    dy = np.abs(graph_pose[:, 1] - trace_y)
    dsteer = np.abs(graph_cmd[:, 0] - trace_steer)
    dspeed = np.abs(graph_cmd[:, 1] - trace_speed)
    worst = {"x": dx.max(), "y": dy.max(), "steer_command": dsteer.max(),
             "speed_command": dspeed.max()}
    first = int(np.argmax((dx > TOL) | (dy > TOL) | (dsteer > TOL) | (dspeed > TOL)))
    assert max(worst.values()) <= TOL, (
        f"largest differences {worst}; first beyond {TOL:g} at t = {ticks[first] * 1e-9:.2f} s")
    print(f"{len(ticks)} of {len(kept)} ticks compared; largest differences {worst}")
    # the drive is not trivial: it covered most of DRIVE * SPEED (the speed loop starts at the
    # reference with a lag) and steered. Measured on the in-process trace, equal to the graph's
    # on every tick compared: the probe's record may lack a part of the drive (in two runs
    # under CI's load its kept ticks covered 58.5 of the 108.5 m, the same figure both times)
    travelled = np.sum(np.hypot(np.diff(trace.x), np.diff(trace.y)))
    assert travelled > 0.8 * DRIVE * SPEED, travelled
    assert np.max(np.abs(trace.steer_command)) > 1e-3


def test_message_yaw_is_the_yaw_localization_bridge_reads_from_a_lidar_pose():
    """sensed_loop.message_yaw against the graph's own path: chassis_sim's quaternion, read by
    localization_bridge.pose_input_from_msg; equal to the last bit (reference: the node code)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from vmpc_ros.nodes.localization_bridge import pose_input_from_msg
    from vmpc_ros.sim.sensed_loop import message_yaw

    yaws = np.concatenate([np.linspace(-2 * np.pi, 2 * np.pi, 2001),
                           np.random.default_rng(1).uniform(-4.0, 4.0, 2000)])
    changed = 0
    for yaw in yaws:
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = ifc.MAP_FRAME
        msg.pose.pose.orientation = ifc.yaw_to_quaternion(float(yaw))
        read = pose_input_from_msg(msg, ifc.MAP_FRAME, False).yaw
        assert message_yaw(float(yaw)) == read, yaw
        changed += read != yaw
    assert changed > 0  # the round trip does change some yaws (wrapping, last bits)
