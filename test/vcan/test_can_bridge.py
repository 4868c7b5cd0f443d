"""can_bridge (and mcu_emulator) on a real SocketCAN interface, in real processes over DDS.

The bytes on the wire are read with a raw AF_CAN socket (test/vcan/raw_socket.py) and compared
with frames packed by hand (test/can_frames.py: struct + a CRC-8/SAE-J1850 written from its
definition), independently of the bridge's cantools codec. Time bounds come from the bridge's
parameters (config/can_bridge.yaml: 20 ms frames, command_timeout 0.2 s, feedback_timeout 0.1 s,
reconnect backoff <= 2 s) plus a stated allowance for scheduling in the test VM.
"""

from __future__ import annotations

import subprocess
import threading
import time

import pytest
from can_frames import (COMMAND_ID, FEEDBACK_ID, HEARTBEAT_ID, command_bytes, feedback_bytes,
                        heartbeat_bytes)
from diagnostic_msgs.msg import DiagnosticArray
from ros_graph import NodeProcess, new_domain_id, set_parameters, test_node, wait_for
from sensor_msgs.msg import JointState
from vcan.raw_socket import CAN_ERR_FLAG, CAN_FRAME, RawCanSocket

from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.tools.can_bench import run_bench

STARTUP = 60.0      # s: a node's start in the software-emulated VM
SLACK = 0.06        # s: scheduling allowance on top of a parameter's time bound (3 frames)
STEER, SPEED = 0.1234, 3.0
STEER_RAW, SPEED_RAW = 1234, 300  # / 0.0001 rad, / 0.01 m/s (DBC scales)


class FakeMcu:
    """The MCU's feedback frames at 50 Hz, packed by hand, from a raw socket."""

    def __init__(self, iface: str, steer_raw: int = 0):
        self.sock = RawCanSocket(iface)
        self.steer_raw = steer_raw
        self.last_sent = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        counter = 0
        while not self._stop.wait(0.02):
            try:
                self.sock.send(FEEDBACK_ID, feedback_bytes(self.steer_raw, 0, 1, 0b11, 0,
                                                           counter % 16))
                self.last_sent = time.monotonic()
                counter += 1
            except OSError:
                pass  # interface down: the MCU keeps trying

    def stop(self):
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class Frames:
    """Every frame on the bus with its receive time (monotonic), from a raw socket."""

    def __init__(self, iface: str):
        self.sock = RawCanSocket(iface)
        self.frames: list[tuple[float, object]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                f = self.sock.recv(0.05)
            except OSError:
                time.sleep(0.05)
                continue
            if f is not None:
                self.frames.append((time.monotonic(), f))

    def of(self, can_id: int, since: float = 0.0):
        return [(t, f) for t, f in list(self.frames) if f.can_id == can_id and t >= since]

    def stop(self):
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class Commands:
    """Publishes the command at 50 Hz from the test process until stopped."""

    def __init__(self, node, steer: float, speed: float):
        self.pub = node.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
        self.node, self.steer, self.speed = node, steer, speed
        self.sent: list[tuple[float, float]] = []  # (monotonic at publish, speed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(0.02):
            speed = self.speed() if callable(self.speed) else self.speed
            msg = ifc.command_to_msg(ifc.Command(self.steer, speed),
                                     self.node.get_clock().now().to_msg())
            self.sent.append((time.monotonic(), speed))
            self.pub.publish(msg)

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(2.0)
        return self.sent[-1][0]


class Diagnostics:
    def __init__(self, node, name: str):
        self.latest: dict | None = None
        self.level = None
        self.message = ""

        def on(msg: DiagnosticArray):
            for st in msg.status:
                if st.name == name:
                    self.level, self.message = st.level[0] if isinstance(st.level, bytes) \
                        else st.level, st.message
                    self.latest = {kv.key: kv.value for kv in st.values}
        node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, on, ifc.QOS_DEFAULT)

    def value(self, key: str, default: str = "") -> str:
        return (self.latest or {}).get(key, default)


def start_bridge(iface, domain, log_dir, *params):
    args = ["-p", f"channel:={iface}", "-p", "diagnostics_period:=0.2", *params]
    return NodeProcess("vmpc_can_bridge", domain, log_dir, *args)


def command_frames(frames, since=0.0):
    return [(t, f) for t, f in frames.of(COMMAND_ID, since)]


def expect_counter_sequence(datas):
    counters = [d[6] for d in datas]
    for a, b in zip(counters, counters[1:]):
        assert b == (a + 1) % 16, f"AliveCounter not consecutive: {counters}"


@pytest.fixture
def domain():
    return new_domain_id()


def test_wire_bytes_stop_and_silent_mcu(can_interface, domain, tmp_path):
    """Known command -> exact bytes; commands stop -> stop frames after command_timeout;
    the MCU falls silent -> drive disabled after feedback_timeout."""
    frames, mcu = Frames(can_interface), FakeMcu(can_interface, steer_raw=-1000)
    bridge = start_bridge(can_interface, domain, tmp_path)
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node, "can_bridge")
            assert wait_for(lambda: diag.latest is not None, STARTUP), bridge.log()
            cmds = Commands(node, STEER, SPEED)
            # the bridge needs the command: the steering target then ramps from the measured
            # -0.1 rad at 0.8 rad/s (vehicle_chassis.yaml) and reaches 0.1234 rad in 0.28 s
            assert wait_for(lambda: diag.value("state") == "tracking", 20.0), bridge.log()
            time.sleep(1.5)
            t_last = cmds.stop()
            time.sleep(0.5)
            mcu.stop()
            t_silent = mcu.last_sent
            time.sleep(0.4)
        frames.stop()
        # before the command: the wheel stands at -0.1 rad (the fake MCU's feedback); no frame
        # may drive it elsewhere: steering disabled, or held at exactly -0.1 rad
        first_track = next(t for t, f in command_frames(frames) if not f.data[4] & 0b100)
        for t, f in command_frames(frames):
            if t < first_track and f.data[4] & 0b001:
                assert int.from_bytes(f.data[0:2], "little", signed=True) == -1000, f.data
        tracking = [f.data for t, f in command_frames(frames) if t <= t_last][-25:]
        assert len(tracking) == 25
        for data in tracking:
            assert data == command_bytes(STEER_RAW, SPEED_RAW, 0b011, data[6])
        expect_counter_sequence(tracking)
        # frame rate while tracking: the DBC's 20 ms cycle, commands every 20 ms
        times = [t for t, _ in command_frames(frames) if t_last - 1.0 <= t <= t_last]
        assert 45 <= len(times) <= 56, len(times)
        hb = [f.data for _, f in frames.of(HEARTBEAT_ID, t_last - 1.0) if _ <= t_last]
        assert 8 <= len(hb) <= 12  # 100 ms cycle
        assert hb[-1] == heartbeat_bytes(1, hb[-1][2])  # HostState tracking
        # stop frames: speed 0, steering held at the last target, StopRequest, both enabled
        after = command_frames(frames, t_last)
        first_stop = next(t for t, f in after if f.data[4] & 0b100)
        assert 0.2 - 0.02 <= first_stop - t_last <= 0.2 + SLACK
        stop = [f for t, f in after if first_stop <= t < t_silent]
        assert stop and all(f.data == command_bytes(STEER_RAW, 0, 0b111, f.data[6])
                            for f in stop)
        # MCU silent: DriveEnable 0 (steering held, stop requested)
        first_disabled = next(t for t, f in command_frames(frames, t_silent)
                              if not f.data[4] & 0b010)
        assert 0.1 - 0.02 <= first_disabled - t_silent <= 0.1 + SLACK
        last = command_frames(frames)[-1][1]
        assert last.data == command_bytes(STEER_RAW, 0, 0b101, last.data[6])
        assert diag.level == 2 and "MCU feedback silent" in diag.message
    finally:
        assert bridge.alive(), bridge.log()
        bridge.stop()


def test_round_trip_with_emulator_and_faults(can_interface, domain, tmp_path):
    """bridge <-> mcu_emulator over the bus: measured steering and speed come back; a fault
    bit and a muted MCU reach the bridge's diagnostics and frames."""
    bridge = start_bridge(can_interface, domain, tmp_path)
    mcu = NodeProcess("mcu_emulator", domain, tmp_path, "-p", f"channel:={can_interface}")
    fb: list[tuple[float, float]] = []
    try:
        with test_node(domain) as node:
            node.create_subscription(JointState, ifc.TOPIC_ACTUATOR_FEEDBACK,
                                     lambda m: fb.append((m.position[0], m.velocity[1])),
                                     ifc.QOS_DEFAULT)
            diag = Diagnostics(node, "can_bridge")
            assert wait_for(lambda: diag.value("mcu_mode") != "", STARTUP), \
                bridge.log() + mcu.log()
            cmds = Commands(node, 0.2, 2.0)
            # servo: 0.8 rad/s rate limit and 50 ms lag -> 0.2 rad after ~0.4 s; drive:
            # 1.5 m/s^2 -> 2 m/s after 1.33 s (config/mcu_emulator.yaml)
            assert wait_for(lambda: fb and abs(fb[-1][0] - 0.2) <= 1e-4
                            and abs(fb[-1][1] - 2.0) <= 0.01, 10.0), fb[-3:]
            assert diag.level == 0 and diag.value("mcu_mode") == "auto"
            assert (diag.value("unknown_frames"), diag.value("malformed_frames"),
                    diag.value("counter_errors")) == ("0", "0", "0")
            assert set_parameters(node, "mcu_emulator", faults="DriveFault")[0].successful
            assert wait_for(lambda: diag.message == "MCU fault: DriveFault", 5.0), diag.message
            assert wait_for(lambda: fb and fb[-1][1] < 1.0, 5.0)  # stopping at 3 m/s^2
            assert set_parameters(node, "mcu_emulator", faults="")[0].successful
            assert set_parameters(node, "mcu_emulator", mute=True)[0].successful
            assert wait_for(lambda: "MCU feedback silent" in diag.message, 5.0), diag.message
            assert diag.level == 2
            cmds.stop()
    finally:
        alive = bridge.alive(), mcu.alive()
        logs = bridge.log() + mcu.log()
        bridge.stop(), mcu.stop()
        assert alive == (True, True), logs


def test_interface_down_and_up(can_interface, domain, tmp_path):
    """`ip link set down` / `up`: the bridge reports the bus down, keeps running, and sends
    again within the longest reconnect backoff (2 s) after the interface is back."""
    frames, mcu = Frames(can_interface), FakeMcu(can_interface)
    bridge = start_bridge(can_interface, domain, tmp_path)
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node, "can_bridge")
            cmds = Commands(node, STEER, SPEED)
            assert wait_for(lambda: diag.value("state") == "tracking", STARTUP), bridge.log()
            subprocess.run(["ip", "link", "set", "down", "dev", can_interface], check=True)
            assert wait_for(lambda: diag.value("link_up") == "False", 5.0), diag.latest
            assert "Network is down" in diag.value("last_link_error")
            time.sleep(1.0)
            subprocess.run(["ip", "link", "set", "up", "dev", can_interface], check=True)
            t_up = time.monotonic()
            assert wait_for(lambda: command_frames(frames, t_up), 2.0 + 0.5), bridge.log()
            resumed = command_frames(frames, t_up)[0][0] - t_up
            assert wait_for(lambda: diag.value("state") == "tracking", 5.0), diag.latest
            assert int(diag.value("link_opens")) >= 2
            cmds.stop()
        assert resumed <= 2.0 + 0.5
        frames.stop()
        mcu.stop()
    finally:
        assert bridge.alive(), bridge.log()
        bridge.stop()


def test_malformed_and_unknown_frames_counted(can_interface, domain, tmp_path):
    mcu = FakeMcu(can_interface)
    injector = RawCanSocket(can_interface)
    bridge = start_bridge(can_interface, domain, tmp_path)
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node, "can_bridge")
            assert wait_for(lambda: diag.value("mcu_mode") == "auto", STARTUP), bridge.log()
            good = feedback_bytes(0, 0, 1, 0b11, 0, 0)
            for i in range(7):
                injector.send(0x7A0 + i, bytes(8))                 # unknown ids
            for _ in range(3):
                injector.send(FEEDBACK_ID, good[:7])                # wrong length
            for _ in range(5):
                injector.send(FEEDBACK_ID, good[:7] + bytes([good[7] ^ 0x5A]))  # bad CRC
            injector.send(FEEDBACK_ID, good, extended=True)         # extended id: unknown
            error_frame_sent = True
            try:
                injector.send_raw(CAN_FRAME.pack(CAN_ERR_FLAG | 0x004, 8, bytes(8)))  # CRTL
            except OSError:
                error_frame_sent = False
            assert wait_for(lambda: diag.value("unknown_frames") == "8"
                            and diag.value("malformed_frames") == "8", 5.0), diag.latest
            assert "bad checksum" in diag.value("last_problem") or \
                "error frame" in diag.value("last_problem")
            assert diag.value("error_frames") == ("1" if error_frame_sent else "0")
            assert diag.value("state") != "error"  # the good feedback still flows
    finally:
        injector.close()
        mcu.stop()
        assert bridge.alive(), bridge.log()
        bridge.stop()


def test_foreign_traffic_does_not_delay_commands(can_interface, tmp_path):
    """1 kHz of foreign frames on the bus: the command-to-frame latency (publish -> frame on
    the wire, matched by a unique speed per command; vmpc-can-bench's measurement) does not
    grow."""
    quiet, busy = run_bench(can_interface, 4.0, 1000.0, tmp_path, startup_timeout=STARTUP)
    print(f"command-to-frame latency: {quiet}\n{busy}")
    assert quiet.matched >= 0.9 * quiet.commands and busy.matched >= 0.9 * busy.commands
    assert busy.foreign_frames >= 0.8 * 4000  # 1 kHz for 4 s, less the generator's timer slack
    # no growth. The VM emulates its CPUs, so the figures are noisy: over runs the quiet
    # median was 10-13 ms and the busy one 11.6-12.4 ms, the p99s 24-34 ms with one busy p99 of
    # 91 ms. What the bounds must catch is the bridge handling every foreign frame in Python
    # (before its kernel filter): median 130 ms to 0.9 s with 1 kHz of traffic.
    assert busy.median <= 1.5 * quiet.median + 0.002
    assert busy.p99 <= quiet.p99 + 0.1
    # With two vCPUs even a bridge that reads every foreign frame in Python keeps these bounds
    # (measured: median 11.8 ms); what its kernel filter saves shows in its CPU time, which the
    # foreign traffic must not raise by more than 30 % (+0.2 s for the /proc tick resolution)
    assert busy.bridge_cpu <= 1.3 * quiet.bridge_cpu + 0.2
