"""What the SocketCAN tests put on and read from the bus and the graph: a fake MCU, a recorder
of every frame with the kernel's timestamp, a command publisher, the bridge's diagnostics.

Times. Every time a test compares is on the guest's monotonic clock (time.monotonic() in the
test process). A frame's time is the kernel's receive timestamp of the recorder's raw socket
(SO_TIMESTAMPNS): for a vcan it is taken inside the sender's send call, so it is when the
frame went on the bus, not when this process, busy with DDS or not scheduled at all, got to
read it. The kernel stamps are CLOCK_REALTIME; they are moved onto the monotonic clock by the
offset between the two clocks measured when the recorder starts (the test VM runs no time
service that could step the realtime clock during a test).
"""

from __future__ import annotations

import bisect
import socket
import statistics
import struct
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from can_frames import FEEDBACK_ID, feedback_bytes
from ros_graph import wait_for
from vcan.raw_socket import RawCanSocket
from vmpc_ros.ros import interfaces as ifc

MODES = {"standby": 0, "auto": 1, "manual_override": 2, "stopping": 3, "fault": 4}  # McuMode
COMMAND_TIMEOUT_BIT = 0b1000   # MCU_FEEDBACK byte 5: SteerFault 1, DriveFault 2,
                               # EmergencyStop 4, CommandTimeout 8, CommandChecksumError 16


def periodic(period: float, stop: threading.Event):
    """Yields every `period` s on an absolute schedule (a late iteration does not shift the
    next ones; one late by more than a period restarts the schedule, no burst) until `stop`."""
    t_next = time.monotonic()
    while True:
        t_next += period
        if stop.wait(max(0.0, t_next - time.monotonic())):
            return
        now = time.monotonic()
        if now - t_next > period:
            t_next = now
        yield now


def until(predicate, timeout: float) -> bool:
    """wait_for at 10 Hz: the tests' predicates scan frames, and polling them at 50 Hz took
    guest CPU the bridge needed."""
    return wait_for(predicate, timeout, interval=0.1)


class FakeMcu:
    """The MCU's feedback frames every `period`, packed by hand, from a raw socket."""

    def __init__(self, iface: str, steer_raw: int = 0, period: float = 0.02):
        self.sock = RawCanSocket(iface)
        self.steer_raw, self.period = steer_raw, period
        self.last_sent = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        counter = 0
        for _ in periodic(self.period, self._stop):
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
    """Every frame on the bus (or those `filters` pass) with the kernel's timestamp on the
    monotonic clock (module docstring)."""

    def __init__(self, iface: str, filters: list[tuple[int, int]] | None = None):
        self.sock = RawCanSocket(iface, filters, timestamps=True)
        # room for ~minutes of frames: a recorder starved by a busy host must not drop any
        # (the default buffer holds a few hundred); SO_RCVBUFFORCE (33) needs root, as here
        try:
            self.sock.sock.setsockopt(socket.SOL_SOCKET, 33, 16 << 20)
        except OSError:
            self.sock.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16 << 20)
        self.offset = time.time() - time.monotonic()
        self.frames: list[tuple[float, object]] = []
        # per id: the frames' times and the frames, in arrival order (kernel stamps of one
        # socket's queue increase), so that a window is found by bisection: a test polling
        # for frames must not copy a list of thousands each time (it shares the guest's CPU
        # with the bridge)
        self._times: dict[int, list[float]] = {}
        self._by_id: dict[int, list[object]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                got = self.sock.recv_stamped(0.05)
            except OSError:
                time.sleep(0.05)
                continue
            if got is not None:
                t, f = got[0] - self.offset, got[1]
                self.frames.append((t, f))
                self._by_id.setdefault(f.can_id, []).append(f)
                self._times.setdefault(f.can_id, []).append(t)

    def of(self, can_id: int, since: float = -float("inf"), until: float = float("inf")):
        times, frames = self._times.get(can_id, []), self._by_id.get(can_id, [])
        n = min(len(times), len(frames))  # the reading thread appends times last
        lo = bisect.bisect_left(times, since, 0, n)
        hi = bisect.bisect_right(times, until, lo, n)
        return list(zip(times[lo:hi], frames[lo:hi]))

    def count(self, can_id: int, since: float = -float("inf")) -> int:
        times = self._times.get(can_id, [])
        return len(times) - bisect.bisect_left(times, since)

    def stop(self):
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


class Commands:
    """Publishes the command every `period` from the test process until stopped."""

    def __init__(self, node, steer: float, speed, period: float = 0.02):
        self.pub = node.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
        self.node, self.steer, self.speed, self.period = node, steer, speed, period
        self.sent: list[tuple[float, float]] = []  # (monotonic at publish, speed)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _publish(self, speed: float) -> None:
        msg = ifc.command_to_msg(ifc.Command(self.steer, speed),
                                 self.node.get_clock().now().to_msg())
        self.sent.append((time.monotonic(), speed))
        self.pub.publish(msg)

    def _run(self):
        for _ in periodic(self.period, self._stop):
            self._publish(self.speed() if callable(self.speed) else self.speed)

    def stop(self, last_speed: float | None = None) -> float:
        """Stop (again: no-op); with `last_speed`, one last command of that speed (a value no
        other command has, so that the frame carrying it can be found on the wire). Returns
        the time of the last publish (None: nothing published)."""
        self._stop.set()
        self._thread.join(5.0)
        if last_speed is not None:
            self._publish(last_speed)
        return self.sent[-1][0] if self.sent else None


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


def call_trigger(node, service: str, timeout: float = 30.0):
    """Call a std_srvs/Trigger service; returns (success, message)."""
    client = node.create_client(Trigger, service)
    assert client.wait_for_service(timeout_sec=timeout), f"no {service} service"
    future = client.call_async(Trigger.Request())
    assert wait_for(future.done, timeout), f"{service}: no answer in {timeout} s"
    node.destroy_client(client)
    return future.result().success, future.result().message


def feedback_fields(data: bytes) -> tuple[float, float, int, int, int]:
    """MCU_FEEDBACK decoded by hand (config/mcu_chassis.dbc): steer [rad], speed [m/s], McuMode
    code, enables (SteerEnabled 1, DriveEnabled 2), fault bits (byte 5)."""
    steer_raw, speed_raw = struct.unpack_from("<hh", data)
    return steer_raw * 1e-4, speed_raw * 0.01, data[4] & 0b111, data[4] >> 3 & 0b11, data[5]


def intervals(times: list[float]) -> list[float]:
    return [b - a for a, b in zip(times, times[1:])]


def median_interval(times: list[float]) -> float:
    return statistics.median(intervals(times))
