"""The whole graph through CAN on a real vcan: vmpc_controller -> can_bridge -> vcan0 ->
mcu_emulator -> actuator_command -> chassis_sim (vmpc-bringup --can), in real processes, the
bridge driven through its lifecycle by vmpc-bringup's Graph (started unconfigured, configure and
activate over its lifecycle services; deactivate and shutdown at the end, before the signals).

The VM of make test-vcan emulates its CPUs in software (5-20x slower than the host), so the
graph runs in slow motion: sim time at 0.1x wall time (chassis_sim's /clock). The CAN nodes keep
their wall-clock timing (frames every 0.1 s: the CAN side's own slow motion, SCALE), and the
controller's command every 0.02 s of sim time comes every 0.2 s of wall time, right at the
bridge's 0.2 s command timeout: the bridge gets 1 s here. Bound on the tracking error: the
double-lane road at 15 km/h (the paper's Section 5 speed) starts straight, and the graph without
CAN tracks it within a few cm (test/test_graph.py: 25-30 mm at 50 km/h); 0.10 m allows for the
extra servo lag of the emulated MCU. Measured: 2.1-9.4 mm over 6 s of sim time (94-99 s of wall
time).

Then the controller dies (SIGKILL) and the graph must end in the MCU's stop: the bridge, still
running, sends stop frames once the last command is older than its command timeout, and the
MCU brakes its drive to 0; then the graph is stopped as vmpc-bringup stops it when a node has
died: the bridge's deactivate (its last two frames, stop frames, sent between the request and
the answer; nothing after them, no heartbeat either), its shutdown, then SIGINT to every node.
(A bridge that dies itself leaves the stop to the MCU's own command timeout:
test_can_bridge.py.)
"""

from __future__ import annotations

import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState

from can_frames import COMMAND_ID, HEARTBEAT_ID
from ros_graph import graph_env, new_domain_id, test_node
from vcan.bus import Frames, until
from vcan.raw_socket import exact_id_filter
from vmpc_ros.core.path import ReferencePath, tracking_error
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.tools.bringup import Graph, GraphError, GraphSpec, load_road

SPEED = 15 / 3.6
SIM_SECONDS = 6.0
COMMAND_TIMEOUT = 1.0   # s, the bridge's here (module docstring)
COMMAND_PERIOD = 0.2    # s of wall time: the controller's 0.02 s of sim time at 0.1x
# the CAN side in slow motion as in test_can_bridge.py (its module docstring): frames every
# 0.1 s (the DBC's 20 ms x 5), the bridge's feedback and enable timeouts and the MCU's own
# command timeout x 5
SCALE = 5.0
PERIOD = 0.02 * SCALE
CAN_PARAMS = {
    "can_bridge": ["-p", f"command_timeout:={COMMAND_TIMEOUT}", "-p", "diagnostics_period:=0.5",
                   "-p", f"command_period:={PERIOD}", "-p", f"heartbeat_period:={0.1 * SCALE}",
                   "-p", f"feedback_timeout:={0.1 * SCALE}",
                   "-p", f"enable_timeout:={0.5 * SCALE}"],
    "mcu_emulator": ["-p", f"feedback_period:={PERIOD}", "-p", f"command_timeout:={0.1 * SCALE}"],
}
SLACK = 0.25            # s: a thread's lateness in the VM (test_can_bridge.py)
# waits, not bounds: the bridge's lifecycle services appear when it has started (63-158 s in
# the guest at host load 7-14, README), a transition's answer crosses the guest's DDS
LIFECYCLE_STARTUP = 400.0
TRANSITION_ANSWER = 120.0
EXIT_WAIT = 90.0        # s: a wait for the nodes' exit after SIGINT, in the guest
STOP_DECEL = 3.0        # m/s^2: the emulated MCU's (config/mcu_emulator.yaml)
DDS_HOP = 1.5           # s: an emulator's message to this process in a guest on a busy host


# the graph's own waits: the bridge active (LIFECYCLE_STARTUP + two TRANSITION_ANSWERs: six
# processes starting in the software-emulated guest; measured 349 s at host load 5-7), then
# 400 s for SIM_SECONDS of tracking after that: pytest-timeout's 300 s default would cut it short
@pytest.mark.timeout(LIFECYCLE_STARTUP + 4 * TRANSITION_ANSWER + 400.0 + EXIT_WAIT + 120.0)
def test_graph_tracks_through_can(can_interface, tmp_path):
    domain = new_domain_id()
    spec = GraphSpec(road="double_lane", speed=SPEED, plant="st", real_time_factor=0.1,
                     can_channel=can_interface, extra=CAN_PARAMS,
                     lifecycle_timeout=LIFECYCLE_STARTUP, transition_timeout=TRANSITION_ANSWER)
    road = load_road("double_lane")
    ref = ReferencePath.from_points(road.path.x, road.path.y)
    truth, actuator, bridge = [], [], {}
    lines: list[str] = []
    graph = Graph(spec, env=graph_env(domain), log_dir=tmp_path / "logs", log=lines.append)
    try:
        with test_node(domain) as node:
            node.create_subscription(
                Odometry, ifc.TOPIC_GROUND_TRUTH,
                lambda m: truth.append((ifc.stamp_to_seconds(m.header.stamp),
                                        m.pose.pose.position.x, m.pose.pose.position.y,
                                        ifc.quaternion_to_yaw(m.pose.pose.orientation),
                                        m.twist.twist.linear.x)), ifc.QOS_DEFAULT)
            node.create_subscription(JointState, ifc.TOPIC_ACTUATOR_COMMAND,
                                     lambda m: actuator.append((time.monotonic(),
                                                                m.velocity[1])),
                                     ifc.QOS_DEFAULT)

            def on_diag(msg: DiagnosticArray):
                for st in msg.status:
                    if st.name == "can_bridge":
                        bridge.update({kv.key: kv.value for kv in st.values})
            node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, on_diag,
                                     ifc.QOS_DEFAULT)
            started = time.monotonic()
            # the whole graph starts at once; start() returns once the bridge is active
            try:
                graph.start()
            except GraphError as exc:  # the graph is stopped: its logs say why
                log = tmp_path / "logs" / "can_bridge.log"
                pytest.fail(f"{exc}\n{lines}\ncan_bridge.log:\n{log.read_text()[-3000:]}",
                            pytrace=False)
            print(f"bring-up: {lines}")
            brought_up = [(t.transition, t.error) for t in graph.transitions]
            active_after = time.monotonic() - started
            # simulated time runs from chassis_sim's start gate, which does not wait for the
            # bridge (the MCU brakes the car until commands come): SIM_SECONDS of tracking are
            # counted from the bridge's activation
            sim_at_active = truth[-1][0] if truth else 0.0
            assert until(lambda: graph.dead() is not None
                            or (truth and truth[-1][0] >= sim_at_active + SIM_SECONDS), 400.0), \
                (truth[-1:] if truth else "no ground truth", bridge,
                 (tmp_path / "logs" / "can_bridge.log").read_text()[-2000:])
            wall = time.monotonic() - started
            dead = graph.dead()
            assert dead is None, (dead, (tmp_path / "logs" / f"{dead[0]}.log").read_text()[-3000:]
                                  if dead else "")
            states = bridge.get("state"), bridge.get("mcu_mode")
            frames_sent, malformed = bridge["frames_sent"], bridge["malformed_frames"]
            # the controller dies
            frames = Frames(can_interface, [exact_id_filter(COMMAND_ID)])
            assert until(lambda: frames.count(COMMAND_ID) >= 5, 10.0)
            speed_at_kill = actuator[-1][1]
            n_truth = len(truth)
            graph.procs["vmpc_controller"].kill()
            t_kill = time.monotonic()
            stops = lambda: [t for t, f in frames.of(COMMAND_ID, t_kill)  # noqa: E731
                             if f.data[4] & 0b100]
            assert until(stops, 10.0), bridge
            first_stop = stops()[0]
            assert until(lambda: actuator[-1][0] > first_stop and actuator[-1][1] == 0.0,
                            10.0), actuator[-3:]
            t_rest = next(t for t, v in actuator if t > first_stop and v == 0.0)
            # a wait for the next diagnostics (every 0.5 s) across the guest's DDS: the stop
            # itself was checked on the wire above; 5 s ran out at host load 5-6
            assert until(lambda: bridge.get("state") == "stopping", 30.0), \
                {k: bridge.get(k) for k in ("state", "reason", "lifecycle_state")}
            stopping = bridge.get("state"), bridge.get("reason")
            # as vmpc-bringup does when a node died: deactivate, shutdown, SIGINT; then a wait
            # for the processes to exit (a node's exit takes 0.4 s on the host and more than
            # Graph.stop's default 10 s in the guest at host load 2-3, six exiting at once)
            graph.stop(timeout=EXIT_WAIT)
            exit_code = graph.procs["can_bridge"].returncode
            frames.stop()
    finally:
        graph.stop()
    logs = {p.name: p.read_text()[-2000:] for p in (tmp_path / "logs").glob("*.log")}
    truth = truth[:n_truth]  # tracking is judged up to the controller's death
    print(f"{truth[-1][0]:.1f} s simulated in {wall:.0f} s wall; bridge active "
          f"{active_after:.0f} s after the start, at {sim_at_active:.2f} s of sim time; "
          f"bridge: {bridge}")
    assert brought_up == [("configure", ""), ("activate", "")], (lines, logs.get("can_bridge.log"))
    assert "autostart:=false" in graph.ros_args("can_bridge")
    assert states == ("tracking", "auto"), (states, logs.get("can_bridge.log"))
    assert int(frames_sent) > 100 and malformed == "0"
    # the controller's death: its last command came at most a command period before the
    # kill; the stop frames start a command timeout after it (within a frame period and the
    # send thread's lateness)
    print(f"controller killed at {speed_at_kill:.2f} m/s: stop frames after "
          f"{first_stop - t_kill:.3f} s, the MCU's drive at 0 after {t_rest - first_stop:.3f} s")
    assert COMMAND_TIMEOUT - COMMAND_PERIOD - SLACK <= first_stop - t_kill \
        <= COMMAND_TIMEOUT + PERIOD + SLACK
    assert all(f.data[4] & 0b100 for t, f in frames.of(COMMAND_ID, first_stop))
    # the MCU brakes its drive setpoint at stop_decel; then its step thread publishes
    # actuator_command and the message crosses DDS to this process, both in the guest
    # (measured 1.22 s at host load 4-6 where the braking itself takes 0.013 s: DDS_HOP)
    assert t_rest - first_stop <= speed_at_kill / STOP_DECEL + PERIOD + SLACK + DDS_HOP
    assert stopping[0] == "stopping" and "s old (timeout 1.0 s)" in stopping[1], stopping
    # the graph's stop: the bridge's deactivate, then its shutdown, both answered, before the
    # SIGINT; the deactivate's two stop frames (speed 0, StopRequest, both enabled) are its
    # last frames, sent between the request and the answer, and nothing follows them
    ends = {t.transition: t for t in graph.transitions[2:]}
    assert [t.transition for t in graph.transitions[2:]] == ["deactivate", "shutdown"], lines
    assert all(not t.error for t in graph.transitions), lines
    assert exit_code == 0, logs.get("can_bridge.log")
    sent = frames.of(COMMAND_ID)
    last = [f.data for _, f in sent[-2:]]
    assert all(d[2:4] == b"\x00\x00" and d[4] & 0b111 == 0b111 for d in last), last
    deactivate = ends["deactivate"]
    assert deactivate.requested <= sent[-2][0] and sent[-1][0] <= deactivate.answered, \
        (deactivate, [t for t, _ in sent[-3:]])
    assert frames.of(HEARTBEAT_ID, deactivate.answered) == []
    print(f"deactivate: answered {deactivate.answered - deactivate.requested:.3f} s after the "
          f"request, its stop frames {sent[-2][0] - deactivate.requested:.3f} s and "
          f"{sent[-1][0] - deactivate.requested:.3f} s after it")
    assert len([a for a in actuator if a[0] < t_kill]) > 100  # the emulator drove the plant
    errors = [abs(tracking_error(ref, x, y, yaw, v, 0.0, 0.0).e_y)
              for _, x, y, yaw, v in truth if _ >= 1.0]
    print(f"max |e_y| {max(errors):.4f} m over {len(errors)} poses, final speed "
          f"{truth[-1][4]:.2f} m/s")
    assert max(errors) < 0.10
    # the speed goes through the MCU too: until the bridge is active and the controller's first
    # command has come the MCU gets no command or a stop request, and brakes the rolling car (as the
    # real one would; at its 3 m/s^2 of wall time, 30 m/s^2 of this slow-motion sim time); then the
    # controller's speed command ramps up (max_accel 1.5 m/s^2, config/vmpc_controller.yaml) through
    # the bridge and the MCU's drive. When in the 6 s the ramp starts depends on the VM's start-up
    # timing (measured end speeds 0.40-3.53 m/s; 0.17 m/s above the lowest when the first command
    # came late), so the check is that the car accelerates under CAN control by the end, and never
    # beyond the reference speed.
    v_min = min(v for t, *_, v in truth if t >= 1.0)
    v_end = truth[-1][4]
    print(f"speed: lowest {v_min:.2f} m/s after 1 s, {v_end:.2f} m/s at the end")
    assert v_end >= v_min + 0.1 and max(v for *_, v in truth) <= SPEED + 0.3
