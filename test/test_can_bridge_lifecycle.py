"""can_bridge as a managed (lifecycle) node, without a CAN interface (the bus here is
python-can's in-process `virtual` one; the real vcan's frames are test/vcan/'s).

- Over DDS, a real bridge process with `autostart: false` and a test client calling its
  lifecycle services (`~/change_state`, `~/get_state`, lifecycle_msgs): the states of the
  standard lifecycle (design.ros2.org "Managed nodes"), a configure that fails with its reason
  (a broken DBC file) and succeeds once the file is mended, frames sent (the bridge's own
  `frames_sent` diagnostics) only while active, two more after the deactivate (the stop
  frames), none while inactive; shutdown from inactive; Ctrl-C then exits 0.
- In the test process, the node on a virtual bus that the test reads too: the bytes of the
  deactivate's stop frames (test/can_frames.py packs the expected ones by hand), nothing on
  the bus while unconfigured or inactive, a command taken only while active.
"""

from __future__ import annotations

import threading
import time

import can
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from can_frames import COMMAND_ID, FEEDBACK_ID, command_bytes, feedback_bytes
from ros_graph import Lifecycle, NodeProcess, new_domain_id, test_node, wait_for
from vmpc_ros.core.params import config_dir
from vmpc_ros.ros import interfaces as ifc

STARTUP = 60.0  # s: a wait for a node's start (not a bound)
SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class Diagnostics:
    def __init__(self, node):
        self.statuses = []
        node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, self._on,
                                 ifc.QOS_DEFAULT)

    def _on(self, msg):
        self.statuses.extend(s for s in msg.status if s.name == "can_bridge")

    def after(self, count: int, timeout: float = 20.0) -> list:
        """The next `count` statuses published after this call."""
        start = len(self.statuses)
        assert wait_for(lambda: len(self.statuses) >= start + count, timeout)
        return self.statuses[start:start + count]

    @staticmethod
    def values(status) -> dict[str, str]:
        return {kv.key: kv.value for kv in status.values}


def virtual_bridge(domain, log_dir, *params) -> NodeProcess:
    """A bridge process on a virtual bus of its own, diagnostics every 0.1 s."""
    return NodeProcess("vmpc_can_bridge", domain, log_dir, "-p", "interface:=virtual",
                       "-p", f"channel:=lifecycle{domain}", "-p", "diagnostics_period:=0.1",
                       *params)


def test_lifecycle_over_dds(tmp_path):
    domain = new_domain_id()
    dbc = tmp_path / "mcu.dbc"
    dbc.write_text("BO_ 1 X: 8 Y\n")  # a DBC without the bridge's messages
    bridge = virtual_bridge(domain, tmp_path, "-p", "autostart:=false",
                            "-p", f"dbc_file:={dbc}")
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node)
            life = Lifecycle(node, "can_bridge", STARTUP)
            assert life.state() == "unconfigured"
            last = diag.after(3)[-1]
            assert Diagnostics.values(last)["lifecycle_state"] == "unconfigured"
            assert Diagnostics.values(last)["frames_sent"] == "0"
            assert last.message.startswith("unconfigured")

            # configure fails with the file's reason; the node stays unconfigured
            assert not life.set(Transition.TRANSITION_CONFIGURE)
            assert life.state() == "unconfigured"
            reason = f"configure failed: {dbc}: no message 'VMPC_COMMAND' (has: X)"
            last = diag.after(2)[-1]
            assert last.message == reason
            assert Diagnostics.values(last)["last_transition_error"] == reason
            assert not life.set(Transition.TRANSITION_ACTIVATE)  # not from unconfigured

            # the file mended: configure succeeds; inactive sends nothing
            dbc.write_text((config_dir() / "mcu_chassis.dbc").read_text())
            assert life.set(Transition.TRANSITION_CONFIGURE)
            assert life.state() == "inactive"
            inactive = diag.after(5)
            assert all(Diagnostics.values(s)["frames_sent"] == "0" for s in inactive)
            assert all(Diagnostics.values(s)["lifecycle_state"] == "inactive"
                       for s in inactive)
            assert inactive[-1].message.startswith("inactive")

            # active: frames go out (a command frame every 20 ms, the DBC's period)
            assert life.set(Transition.TRANSITION_ACTIVATE)
            assert life.state() == "active"
            assert wait_for(lambda: int(Diagnostics.values(
                diag.statuses[-1])["frames_sent"]) >= 20, 20.0)

            # deactivate: the stop frames, then nothing
            active_sent = int(Diagnostics.values(diag.after(1)[0])["frames_sent"])
            assert life.set(Transition.TRANSITION_DEACTIVATE)
            assert life.state() == "inactive"
            after = diag.after(6)
            sent = {Diagnostics.values(s)["frames_sent"] for s in after}
            assert len(sent) == 1, sent  # constant while inactive
            inactive_sent = int(sent.pop())
            assert inactive_sent >= active_sent + 2  # at least the two stop frames
            assert all(Diagnostics.values(s)["lifecycle_state"] == "inactive" for s in after)

            # activate again, then cleanup closes the bus; shutdown from unconfigured
            assert life.set(Transition.TRANSITION_ACTIVATE)
            assert wait_for(lambda: int(Diagnostics.values(
                diag.statuses[-1])["frames_sent"]) > inactive_sent + 10, 20.0)
            assert life.set(Transition.TRANSITION_DEACTIVATE)
            assert life.set(Transition.TRANSITION_CLEANUP)
            assert life.state() == "unconfigured"
            assert Diagnostics.values(diag.after(2)[-1])["lifecycle_state"] == "unconfigured"
            assert life.set(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
            assert life.state() == "finalized"
        assert bridge.alive()
        assert "configure failed" in bridge.log()
    finally:
        assert bridge.stop() == 0, bridge.log()


def test_shutdown_from_active_over_dds(tmp_path):
    """shutdown straight from active (autostart: the node configured and activated itself)."""
    domain = new_domain_id()
    bridge = virtual_bridge(domain, tmp_path)
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node)
            life = Lifecycle(node, "can_bridge", STARTUP)
            assert life.state() == "active"
            assert Diagnostics.values(diag.after(2)[-1])["lifecycle_state"] == "active"
            assert life.set(Transition.TRANSITION_ACTIVE_SHUTDOWN)
            assert life.state() == "finalized"
            last = diag.after(2)[-1]
            assert Diagnostics.values(last)["lifecycle_state"] == "unconfigured"
            assert Diagnostics.values(last)["frames_sent"] == "0"
    finally:
        assert bridge.stop() == 0, bridge.log()


# -- in the test process: the frames themselves ----------------------------------------------

@pytest.fixture
def bridge_on_virtual_bus():
    """The node (autostart false) in this process on a virtual bus, spun in a thread; the
    test's own bus on the same channel and a command publisher."""
    from vmpc_ros.nodes.can_bridge import CanBridgeNode

    channel = f"lifecycle-unit-{new_domain_id()}"
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=new_domain_id())
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    node = CanBridgeNode(context=context, parameter_overrides=[
        Parameter("autostart", value=False), Parameter("interface", value="virtual"),
        Parameter("channel", value=channel), Parameter("command_timeout", value=5.0),
        Parameter("feedback_timeout", value=5.0)])
    probe = rclpy.create_node("probe", context=context)
    publisher = probe.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
    executor = SingleThreadedExecutor(context=context)
    for n in (node, probe):
        executor.add_node(n)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.02)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield node, bus, publisher
    finally:
        stop.set()
        thread.join(2.0)
        executor.shutdown()
        node.destroy_node()
        probe.destroy_node()
        bus.shutdown()
        rclpy.try_shutdown(context=context)


def _frames(bus, seconds: float) -> list[can.Message]:
    out, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        msg = bus.recv(0.01)
        if msg is not None:
            out.append(msg)
    return out


def _command(steer: float, speed: float) -> JointState:
    msg = JointState()
    msg.name = [ifc.STEER_JOINT, ifc.DRIVE_JOINT]
    msg.position, msg.velocity = [steer, 0.0], [0.0, speed]
    return msg


def test_deactivate_sends_the_stop_frames_then_nothing(bridge_on_virtual_bus):
    node, bus, publisher = bridge_on_virtual_bus
    assert _frames(bus, 0.3) == []                        # unconfigured: nothing
    assert node.trigger_configure() == SUCCESS
    publisher.publish(_command(0.05, 2.0))               # dropped: not active
    assert _frames(bus, 0.3) == []                        # inactive: nothing
    # the MCU's feedback: auto mode, both enabled, measured -0.1 rad, 1 m/s
    for counter in range(3):
        bus.send(can.Message(arbitration_id=FEEDBACK_ID, is_extended_id=False,
                             data=feedback_bytes(-1000, 100, 1, 0b11, 0, counter)))
    assert wait_for(lambda: node.supervisor.feedback_age(time.monotonic()) < 5.0, 5.0)
    assert node.trigger_activate() == SUCCESS
    first = _frames(bus, 0.2)
    commands = [m for m in first if m.arbitration_id == COMMAND_ID]
    assert commands, first
    # the command received while inactive was dropped: the frames hold the measured angle
    # and ask for a stop (rule 5, "no command yet")
    assert bytes(commands[0].data)[:5] == command_bytes(-1000, 0, 0b111, 0)[:5]
    publisher.publish(_command(-0.1, 2.0))
    assert wait_for(lambda: node.supervisor.command_age(time.monotonic()) < 1.0, 5.0)
    tracking = [m for m in _frames(bus, 0.2) if m.arbitration_id == COMMAND_ID]
    assert tracking and bytes(tracking[-1].data)[:5] == command_bytes(-1000, 200, 0b011, 0)[:5]
    assert node.trigger_deactivate() == SUCCESS
    stops = [m for m in _frames(bus, 0.5) if m.arbitration_id == COMMAND_ID]
    # the frames sent since the last one read: at most one more tracking frame, then the two
    # stop frames (stop request, speed 0, steering held at -0.1 rad, both enabled), the
    # AliveCounter stepping on, checksums right, and nothing after them
    assert 2 <= len(stops) <= 3, stops
    assert all(bytes(m.data)[:5] == command_bytes(-1000, 200, 0b011, 0)[:5]
               for m in stops[:-2])
    counter = (tracking[-1].data[6] + len(stops) - 2) % 16
    assert [bytes(m.data) for m in stops[-2:]] == [
        command_bytes(-1000, 0, 0b111, (counter + 1) % 16),
        command_bytes(-1000, 0, 0b111, (counter + 2) % 16)]
    assert _frames(bus, 0.5) == []                        # inactive again: nothing
    assert node.trigger_cleanup() == SUCCESS
    assert node.link is None
    assert node.trigger_shutdown() == SUCCESS
