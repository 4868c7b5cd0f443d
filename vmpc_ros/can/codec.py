"""The MCU's CAN frames: encoding and decoding from the DBC file (cantools), no rclpy.

The DBC (default config/mcu_chassis.dbc, README "CAN bridge") defines three messages by role:
- command (HOST -> MCU): SteerAngleTarget [rad], SpeedTarget [m/s], SteerEnable, DriveEnable,
  StopRequest, AliveCounter, Checksum;
- heartbeat (HOST -> MCU): HostState, AliveCounter, Checksum;
- feedback (MCU -> HOST): SteerAngleMeasured [rad], VehicleSpeed [m/s], McuMode, SteerEnabled,
  DriveEnabled, fault bits (every other one-bit signal), AliveCounter, Checksum.
Which message plays which role is given by name (node parameters), so another MCU's protocol
with the same signal roles is a file swap. Frame ids, lengths, scaling, byte order and ranges all
come from the DBC; the send periods default to its GenMsgCycleTime.

Integrity, the same for every message:
- Checksum: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF; check value 0x4B for
  b"123456789", the CRC catalogue) over every byte before the checksum's byte, computed with
  crccheck; the checksum signal must fill the frame's last byte.
- AliveCounter: +1 (mod 2^bits) with every frame of a message; a receiver flags a repeated or
  skipped value.

Encoding never sees an out-of-range or non-finite value: `encode_command` clamps each physical
value to its signal's DBC range (a NaN is refused with ValueError: the caller must substitute a
safe request first), and cantools then runs with strict range checks as a second line.
Decoding raises FrameError (wrong length, bad checksum, a value outside the DBC range) for a
malformed frame; an id that is not the feedback frame is the caller's "unknown" case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cantools
from crccheck.crc import Crc8SaeJ1850

from vmpc_ros.errors import VmpcError

COMMAND_SIGNALS = ("SteerAngleTarget", "SpeedTarget", "SteerEnable", "DriveEnable",
                   "StopRequest", "AliveCounter", "Checksum")
HEARTBEAT_SIGNALS = ("HostState", "AliveCounter", "Checksum")
FEEDBACK_SIGNALS = ("SteerAngleMeasured", "VehicleSpeed", "McuMode", "SteerEnabled",
                    "DriveEnabled", "AliveCounter", "Checksum")
HOST_STATES = {"init": 0, "tracking": 1, "stopping": 2, "error": 3}


class DbcError(VmpcError, ValueError):
    """The DBC file cannot serve as the MCU protocol (unreadable, a message or signal missing)."""


class FrameError(VmpcError, ValueError):
    """A received frame of a known id is malformed (length, checksum or value range)."""


@dataclass(frozen=True)
class ActuatorRequest:
    """What the command frame asks of the MCU (physical units)."""

    steer: float            # rad, front wheel angle, counterclockwise positive
    speed: float            # m/s, >= 0
    steer_enable: bool
    drive_enable: bool
    stop_request: bool


@dataclass(frozen=True)
class McuFeedback:
    """A decoded feedback frame."""

    steer: float            # rad, measured front wheel angle
    speed: float            # m/s, measured longitudinal speed
    mode: str               # McuMode's value name from the DBC (e.g. "auto", "fault")
    steer_enabled: bool
    drive_enabled: bool
    faults: tuple[str, ...]  # names of the fault bits that are set, DBC order
    counter: int


@dataclass(frozen=True)
class Frame:
    arbitration_id: int
    data: bytes


def crc8_sae_j1850(data: bytes) -> int:
    return Crc8SaeJ1850.calc(data)


class _Message:
    """One DBC message with its counter and checksum handling."""

    def __init__(self, db, name: str, required: tuple[str, ...], path: Path):
        try:
            self.message = db.get_message_by_name(name)
        except KeyError:
            raise DbcError(f"{path}: no message {name!r} (has: "
                           f"{', '.join(m.name for m in db.messages)})") from None
        names = {s.name for s in self.message.signals}
        missing = [s for s in required if s not in names]
        if missing:
            raise DbcError(f"{path}: message {name} lacks signal(s) {', '.join(missing)}")
        crc = self.message.get_signal_by_name("Checksum")
        if crc.length != 8 or crc.start % 8 or crc.start // 8 != self.message.length - 1:
            raise DbcError(f"{path}: {name}.Checksum must be the frame's last byte")
        self.name = name
        self.frame_id = self.message.frame_id
        self.length = self.message.length
        self.counter_modulo = 1 << self.message.get_signal_by_name("AliveCounter").length
        self.cycle_time = (self.message.cycle_time or 0) / 1000.0  # s; 0 = not in the DBC
        self.ranges = {s.name: (s.minimum, s.maximum) for s in self.message.signals}
        for sig in self.message.signals:  # every value clamped to its range must be encodable
            if sig.name in ("AliveCounter", "Checksum"):
                continue
            low, high = sig.minimum, sig.maximum
            raw_low, raw_high = (-(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1) \
                if sig.is_signed else (0, (1 << sig.length) - 1)
            phys = sorted((raw_low * sig.scale + sig.offset, raw_high * sig.scale + sig.offset))
            if low is None or high is None or low >= high:
                raise DbcError(f"{path}: {name}.{sig.name} has no physical range [min|max]")
            if low < phys[0] - 1e-9 or high > phys[1] + 1e-9:
                raise DbcError(f"{path}: {name}.{sig.name} range [{low:g}, {high:g}] does not "
                               f"fit its {sig.length} bits ([{phys[0]:g}, {phys[1]:g}])")

    def period(self, override: float) -> float:
        """The send period: `override` if > 0, else the DBC's GenMsgCycleTime."""
        period = override if override > 0.0 else self.cycle_time
        if period <= 0.0:
            raise DbcError(f"{self.name}: no period given and no GenMsgCycleTime in the DBC")
        return period

    def clamp(self, signal: str, value: float) -> float:
        low, high = self.ranges[signal]
        if low is not None:
            value = max(value, low)
        if high is not None:
            value = min(value, high)
        return value

    def encode(self, values: dict, counter: int) -> bytes:
        values = dict(values, AliveCounter=counter % self.counter_modulo, Checksum=0)
        data = bytearray(self.message.encode(values, strict=True, padding=False))
        data[-1] = crc8_sae_j1850(bytes(data[:-1]))
        return bytes(data)

    def decode(self, data: bytes) -> dict:
        if len(data) != self.length:
            raise FrameError(f"{self.name}: {len(data)} bytes, expected {self.length}")
        if crc8_sae_j1850(bytes(data[:-1])) != data[-1]:
            raise FrameError(f"{self.name}: bad checksum")
        try:
            return self.message.decode(bytes(data), decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises its own DecodeError / ValueError types
            raise FrameError(f"{self.name}: {exc}") from None

    def check_range(self, values: dict) -> None:
        for signal, value in values.items():
            low, high = self.ranges[signal]
            # scaled integers land within half a quantum of the bounds
            if ((low is not None and value < low - 1e-9)
                    or (high is not None and value > high + 1e-9)):
                raise FrameError(f"{self.name}.{signal} = {value:g} outside [{low}, {high}]")


class McuCodec:
    """The MCU protocol of one DBC file: command and heartbeat encoding, feedback decoding."""

    def __init__(self, dbc_path: str | Path, command: str = "VMPC_COMMAND",
                 heartbeat: str = "VMPC_HEARTBEAT", feedback: str = "MCU_FEEDBACK"):
        path = Path(dbc_path)
        try:
            db = cantools.database.load_file(str(path))
        except FileNotFoundError:
            raise DbcError(f"{path}: no such file") from None
        except Exception as exc:
            raise DbcError(f"{path}: not a readable DBC file ({exc})") from None
        self.path = path
        self.command = _Message(db, command, COMMAND_SIGNALS, path)
        self.heartbeat = _Message(db, heartbeat, HEARTBEAT_SIGNALS, path)
        self.feedback = _Message(db, feedback, FEEDBACK_SIGNALS, path)
        self.fault_signals = tuple(
            s.name for s in self.feedback.message.signals
            if s.length == 1 and s.name not in FEEDBACK_SIGNALS)
        mode = self.feedback.message.get_signal_by_name("McuMode")
        self.mode_names = {int(k): str(v) for k, v in (mode.choices or {}).items()}

    @property
    def steer_range(self) -> tuple[float, float]:
        return self.command.ranges["SteerAngleTarget"]

    @property
    def speed_range(self) -> tuple[float, float]:
        return self.command.ranges["SpeedTarget"]

    def encode_command(self, request: ActuatorRequest, counter: int) -> Frame:
        if not (math.isfinite(request.steer) and math.isfinite(request.speed)):
            raise ValueError(f"refusing to encode a non-finite request {request}")
        c = self.command
        values = {"SteerAngleTarget": c.clamp("SteerAngleTarget", request.steer),
                  "SpeedTarget": c.clamp("SpeedTarget", request.speed),
                  "SteerEnable": int(request.steer_enable),
                  "DriveEnable": int(request.drive_enable),
                  "StopRequest": int(request.stop_request)}
        return Frame(c.frame_id, c.encode(values, counter))

    def encode_heartbeat(self, state: str, counter: int) -> Frame:
        h = self.heartbeat
        return Frame(h.frame_id, h.encode({"HostState": HOST_STATES[state]}, counter))

    def decode_feedback(self, data: bytes) -> McuFeedback:
        v = self.feedback.decode(data)
        self.feedback.check_range(v)
        mode = int(v["McuMode"])
        return McuFeedback(
            steer=float(v["SteerAngleMeasured"]), speed=float(v["VehicleSpeed"]),
            mode=self.mode_names.get(mode, str(mode)),
            steer_enabled=bool(v["SteerEnabled"]), drive_enabled=bool(v["DriveEnabled"]),
            faults=tuple(name for name in self.fault_signals if v[name]),
            counter=int(v["AliveCounter"]))

    # -- the MCU's side (used by the emulator) ------------------------------------------------

    def decode_command(self, data: bytes) -> tuple[ActuatorRequest, int]:
        v = self.command.decode(data)
        self.command.check_range(v)
        return (ActuatorRequest(float(v["SteerAngleTarget"]), float(v["SpeedTarget"]),
                                bool(v["SteerEnable"]), bool(v["DriveEnable"]),
                                bool(v["StopRequest"])), int(v["AliveCounter"]))

    def encode_feedback(self, feedback: McuFeedback, counter: int) -> Frame:
        f = self.feedback
        codes = {name: code for code, name in self.mode_names.items()}
        values = {"SteerAngleMeasured": f.clamp("SteerAngleMeasured", feedback.steer),
                  "VehicleSpeed": f.clamp("VehicleSpeed", feedback.speed),
                  "McuMode": codes[feedback.mode],
                  "SteerEnabled": int(feedback.steer_enabled),
                  "DriveEnabled": int(feedback.drive_enabled)}
        values.update({name: int(name in feedback.faults) for name in self.fault_signals})
        return Frame(f.frame_id, f.encode(values, counter))
