"""A python-can bus that survives bus faults: send and receive never raise; a failure closes the
bus and it is reopened with exponential backoff (no rclpy).

Interface `socketcan` on `can0` / `vcan0` on the chassis and in the vcan tests; `virtual` (the
python-can in-process bus) only in unit tests. A failed send or receive (interface down:
ENETDOWN, interface gone: ENODEV, tx queue full: ENOBUFS, ...) marks the link down; the next
attempt to open it comes after `backoff_initial`, doubling up to `backoff_max`, and resets to
`backoff_initial` once a frame was sent again. While down, `send` returns False and `recv`
sleeps for its timeout and returns None. Safe to use from one sending and one receiving thread.

`open_checked` is the start's check (the bridge's lifecycle configure): it opens the bus at
once, without the backoff wait, and on socketcan also asks the kernel whether the interface is
up (SIOCGIFFLAGS, IFF_UP, in the process's own network namespace); it returns why the bus is
not usable, or None.
"""

from __future__ import annotations

import fcntl
import socket
import struct
import threading
import time
from dataclasses import dataclass

import can

from vmpc_ros.can.codec import Frame
from vmpc_ros.core.params import ParamSpec

# the parameters of every node on the MCU's bus (can_bridge, mcu_emulator): the link's
# interface and channel, the DBC file and its three messages
BUS_PARAMS = (
    ParamSpec("interface", "socketcan", "python-can interface (socketcan on the chassis and in the "
              "vcan tests; virtual for in-process tests only)", read_only=True),
    ParamSpec("channel", "can0", "CAN channel (can0, vcan0)", read_only=True),
    ParamSpec("dbc_file", "mcu_chassis.dbc", "the MCU protocol (a name in config/ or a path)",
              read_only=True),
    ParamSpec("command_message", "VMPC_COMMAND", "DBC message of the command frame",
              read_only=True),
    ParamSpec("heartbeat_message", "VMPC_HEARTBEAT", "DBC message of the heartbeat frame",
              read_only=True),
    ParamSpec("feedback_message", "MCU_FEEDBACK", "DBC message of the MCU's feedback frame",
              read_only=True),
)


SIOCGIFFLAGS = 0x8913  # <linux/sockios.h>: get an interface's flags
IFF_UP = 0x1           # <linux/if.h>


def interface_problem(channel: str) -> str | None:
    """Why the network interface `channel` cannot carry frames (missing, or down), or None
    when it is up."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            answer = fcntl.ioctl(sock, SIOCGIFFLAGS,
                                 struct.pack("16sH14x", channel.encode()[:15], 0))
    except OSError as exc:
        return f"interface {channel}: {exc.strerror or exc}"
    flags = struct.unpack_from("16sH", answer)[1]
    return None if flags & IFF_UP else f"interface {channel} is down"


@dataclass(frozen=True)
class LinkStatus:
    up: bool
    interface: str
    channel: str
    opens: int           # successful (re)opens
    failures: int        # failed sends/receives/opens
    last_error: str
    frames_sent: int


class CanLink:
    def __init__(self, interface: str, channel: str, backoff_initial: float = 0.1,
                 backoff_max: float = 2.0, clock=time.monotonic, **bus_kwargs):
        self.interface, self.channel = interface, channel
        self.backoff_initial, self.backoff_max = backoff_initial, backoff_max
        self._clock = clock
        self._kwargs = bus_kwargs
        self._lock = threading.Lock()
        self._bus: can.BusABC | None = None
        self._backoff = backoff_initial
        self._next_open = -float("inf")
        self.opens = self.failures = self.frames_sent = 0
        self.last_error = ""

    # -- connection -------------------------------------------------------------------------

    def _ensure(self) -> can.BusABC | None:
        with self._lock:
            if self._bus is not None:
                return self._bus
            now = self._clock()
            if now < self._next_open:
                return None
            self._open_locked()
            return self._bus

    def _open_locked(self) -> bool:
        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel, **self._kwargs)
        except Exception as exc:  # python-can raises CanError, OSError, ValueError...
            self._fail_locked(f"open {self.interface}:{self.channel}: {exc}")
            return False
        self.opens += 1
        return True

    def open_checked(self) -> str | None:
        """Open the bus now (module docstring); returns why it is not usable, or None. A
        failure counts, and leaves the link closed with its backoff started."""
        with self._lock:
            if self._bus is None and not self._open_locked():
                return self.last_error
            if self.interface == "socketcan":
                problem = interface_problem(self.channel)
                if problem is not None:
                    self._fail_locked(f"open {self.interface}:{self.channel}: {problem}")
                    return self.last_error
        return None

    def _fail_locked(self, message: str) -> None:
        self.failures += 1
        self.last_error = message
        if self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception:
                pass
            self._bus = None
        self._next_open = self._clock() + self._backoff
        self._backoff = min(self._backoff * 2.0, self.backoff_max)

    def _fail(self, bus: can.BusABC, message: str) -> None:
        with self._lock:
            if self._bus is bus:  # the other thread may have reopened it already
                self._fail_locked(message)

    # -- I/O --------------------------------------------------------------------------------

    def send(self, frame: Frame) -> bool:
        bus = self._ensure()
        if bus is None:
            return False
        msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                          is_extended_id=frame.arbitration_id > 0x7FF)
        try:
            bus.send(msg, timeout=0.01)
        except Exception as exc:
            self._fail(bus, f"send on {self.channel}: {exc}")
            return False
        self.frames_sent += 1
        self._backoff = self.backoff_initial
        return True

    def recv(self, timeout: float) -> can.Message | None:
        bus = self._ensure()
        if bus is None:
            time.sleep(timeout)
            return None
        try:
            return bus.recv(timeout)
        except Exception as exc:
            self._fail(bus, f"receive on {self.channel}: {exc}")
            return None

    def status(self) -> LinkStatus:
        return LinkStatus(self._bus is not None, self.interface, self.channel, self.opens,
                          self.failures, self.last_error, self.frames_sent)

    def close(self) -> None:
        with self._lock:
            if self._bus is not None:
                self._bus.shutdown()
                self._bus = None
