"""The whole graph through CAN on a real vcan: vmpc_controller -> can_bridge -> vcan0 ->
mcu_emulator -> actuator_command -> chassis_sim (vmpc-bringup --can), in real processes.

The VM of make test-vcan emulates its CPUs in software (about 10x slower than the host), so the
graph runs in slow motion: sim time at 0.1x wall time (chassis_sim's /clock). The CAN nodes keep
their wall-clock timing (20 ms frames), and the controller's command every 0.02 s of sim time
comes every 0.2 s of wall time, right at the bridge's 0.2 s command timeout: the bridge gets
1 s here. Bound on the tracking error: the double-lane
road at 15 km/h (the paper's Section 5 speed) starts straight, and the graph without CAN tracks
it within a few cm (test/test_graph.py: 25-30 mm at 50 km/h); 0.10 m allows for the extra
servo lag of the emulated MCU. Measured: 2.1-9.4 mm over 6 s of sim time (94-99 s of wall
time).
"""

from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from ros_graph import graph_env, new_domain_id, test_node, wait_for
from sensor_msgs.msg import JointState

from vmpc_ros.core.path import ReferencePath, tracking_error
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.tools.bringup import Graph, GraphSpec, load_road

SPEED = 15 / 3.6
SIM_SECONDS = 6.0


def test_graph_tracks_through_can(can_interface, tmp_path):
    domain = new_domain_id()
    spec = GraphSpec(road="double_lane", speed=SPEED, plant="st", real_time_factor=0.1,
                     can_channel=can_interface,
                     extra={"can_bridge": ["-p", "command_timeout:=1.0",
                                           "-p", "diagnostics_period:=0.5"]})
    road = load_road("double_lane")
    ref = ReferencePath.from_points(road.path.x, road.path.y)
    truth, actuator, bridge = [], [], {}
    graph = Graph(spec, env=graph_env(domain), log_dir=tmp_path / "logs")
    try:
        with test_node(domain) as node:
            node.create_subscription(
                Odometry, ifc.TOPIC_GROUND_TRUTH,
                lambda m: truth.append((ifc.stamp_to_seconds(m.header.stamp),
                                        m.pose.pose.position.x, m.pose.pose.position.y,
                                        ifc.quaternion_to_yaw(m.pose.pose.orientation),
                                        m.twist.twist.linear.x)), ifc.QOS_DEFAULT)
            node.create_subscription(JointState, ifc.TOPIC_ACTUATOR_COMMAND,
                                     lambda m: actuator.append(m), ifc.QOS_DEFAULT)

            def on_diag(msg: DiagnosticArray):
                for st in msg.status:
                    if st.name == "can_bridge":
                        bridge.update({kv.key: kv.value for kv in st.values})
            node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, on_diag,
                                     ifc.QOS_DEFAULT)
            graph.start()
            started = time.monotonic()
            assert wait_for(lambda: graph.dead() is not None
                            or (truth and truth[-1][0] >= SIM_SECONDS), 400.0), \
                (truth[-1:] if truth else "no ground truth", bridge)
            wall = time.monotonic() - started
            assert graph.dead() is None, graph.dead()
            states = bridge.get("state"), bridge.get("mcu_mode")
    finally:
        graph.stop()
    logs = {p.name: p.read_text()[-2000:] for p in (tmp_path / "logs").glob("*.log")}
    print(f"{truth[-1][0]:.1f} s simulated in {wall:.0f} s wall; bridge: {bridge}")
    assert states == ("tracking", "auto"), (states, logs.get("can_bridge.log"))
    assert int(bridge["frames_sent"]) > 100 and bridge["malformed_frames"] == "0"
    assert len(actuator) > 100  # the emulator drove the plant
    errors = [abs(tracking_error(ref, x, y, yaw, v, 0.0, 0.0).e_y)
              for _, x, y, yaw, v in truth if _ >= 1.0]
    print(f"max |e_y| {max(errors):.4f} m over {len(errors)} poses, final speed "
          f"{truth[-1][4]:.2f} m/s")
    assert max(errors) < 0.10
    # the speed goes through the MCU too: until the controller's first command the bridge asks
    # for a stop, and the emulated MCU brakes the rolling car (as the real one would; at its
    # 3 m/s^2 of wall time, 30 m/s^2 of this slow-motion sim time); then the controller's speed
    # command ramps up (max_accel 1.5 m/s^2, config/vmpc_controller.yaml) through the bridge
    # and the MCU's drive. When in the 6 s the ramp starts depends on the VM's start-up
    # timing (measured end speeds 0.58-2.04 m/s), so the check is that the car accelerates
    # under CAN control by the end, and never beyond the reference speed.
    v_min = min(v for t, *_, v in truth if t >= 1.0)
    v_end = truth[-1][4]
    print(f"speed: lowest {v_min:.2f} m/s after 1 s, {v_end:.2f} m/s at the end")
    assert v_end >= v_min + 0.2 and max(v for *_, v in truth) <= SPEED + 0.3
