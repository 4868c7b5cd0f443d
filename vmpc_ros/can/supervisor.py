"""The bridge's safety logic: from the controller's command and the MCU's feedback to the
request that goes into the next command frame. Pure (no rclpy, no CAN I/O).

Every frame carries one ActuatorRequest, chosen in this order (times are the bridge's monotonic
clock at receipt, not message stamps, so that a stopped sim clock cannot keep a command fresh):
1. no feedback yet: state "error", neither steering nor drive enabled, stop requested, speed
   0 (the wheel's angle is unknown, so no angle can be held);
   feedback silent (the last one older than `feedback_timeout`): state "error", drive
   disabled, stop requested, speed 0, steering held;
2. a stopping fault bit set by the MCU (`stop_faults`, e.g. SteerFault, DriveFault,
   EmergencyStop): state "error", stop requested, speed 0, steering held, drive enabled (the
   MCU brakes);
3. no command yet, or the last one older than `command_timeout`: state "stopping", stop
   requested, speed 0, steering held, both enabled;
4. otherwise state "tracking": the command, clamped.
"Steering held" is the last steering target sent (the measured angle before any was sent,
so the first frames after the MCU answers hold the wheel where it is).
Clamping, always: |steer| <= min(vehicle max_steer_angle, the DBC range), steering target moved
at most max_steer_rate * (time since the last frame) per frame, speed within
[0, min(max_speed, the DBC range)]. A command with NaN or inf is refused at receipt (the
previous one stays, and ages); the request is finite by construction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vmpc_ros.can.codec import ActuatorRequest, McuFeedback


@dataclass(frozen=True)
class SafetyLimits:
    max_steer: float          # rad, already min(vehicle, DBC)
    max_steer_rate: float     # rad/s
    max_speed: float          # m/s, already min(limit, DBC)
    command_timeout: float    # s
    feedback_timeout: float   # s
    stop_faults: tuple[str, ...] = ("SteerFault", "DriveFault", "EmergencyStop")

    def __post_init__(self):
        for name in ("max_steer", "max_steer_rate", "max_speed", "command_timeout",
                     "feedback_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value} must be finite and > 0")


@dataclass(frozen=True)
class Decision:
    request: ActuatorRequest
    state: str               # "tracking" | "stopping" | "error" (HOST_STATES of the codec)
    reason: str              # "" while tracking


def _clip(value: float, bound: float) -> float:
    return min(max(value, -bound), bound)


class CommandSupervisor:
    def __init__(self, limits: SafetyLimits):
        self.limits = limits
        self._command: tuple[float, float] | None = None
        self._command_time = -math.inf
        self._feedback: McuFeedback | None = None
        self._feedback_time = -math.inf
        self._target: float | None = None     # the steering target last sent
        self._last_frame_time: float | None = None

    def on_command(self, steer: float, speed: float, now: float) -> str | None:
        """Store a command; returns why it was refused (None when taken)."""
        if not (math.isfinite(steer) and math.isfinite(speed)):
            return f"command not finite (steer {steer}, speed {speed})"
        self._command, self._command_time = (steer, speed), now
        return None

    def on_feedback(self, feedback: McuFeedback, now: float) -> None:
        self._feedback, self._feedback_time = feedback, now

    def command_age(self, now: float) -> float:
        return now - self._command_time

    def feedback_age(self, now: float) -> float:
        return now - self._feedback_time

    def decide(self, now: float) -> Decision:
        """The request of the frame sent at `now` (advances the steering rate limit)."""
        lim, fb = self.limits, self._feedback
        dt = 0.0 if self._last_frame_time is None else max(now - self._last_frame_time, 0.0)
        self._last_frame_time = now
        held = self._target if self._target is not None else (fb.steer if fb else 0.0)
        held = _clip(held, lim.max_steer)
        stop_faults = [f for f in (fb.faults if fb else ()) if f in lim.stop_faults]
        command_fresh = self._command is not None and \
            self.command_age(now) <= lim.command_timeout
        if fb is None:
            return Decision(ActuatorRequest(0.0, 0.0, False, False, True), "error",
                            "no MCU feedback yet")
        if self.feedback_age(now) > lim.feedback_timeout:
            return self._hold(held, "error",
                              f"MCU feedback silent for {self.feedback_age(now):.3f} s",
                              drive_enable=False)
        if stop_faults:
            return self._hold(held, "error", f"MCU fault: {', '.join(stop_faults)}")
        if not command_fresh:
            reason = "no command yet" if self._command is None else \
                f"command {self.command_age(now):.3f} s old (timeout {lim.command_timeout} s)"
            return self._hold(held, "stopping", reason)
        steer, speed = self._command
        wanted = _clip(steer, lim.max_steer)
        step = lim.max_steer_rate * dt
        target = min(max(wanted, held - step), held + step)
        self._target = target
        return Decision(ActuatorRequest(target, min(max(speed, 0.0), lim.max_speed),
                                        True, True, False), "tracking", "")

    def stop_request(self) -> ActuatorRequest:
        """The request of a leaving bridge: stop, steering held (nothing enabled if the wheel's
        angle was never known)."""
        if self._target is None and self._feedback is None:
            return ActuatorRequest(0.0, 0.0, False, False, True)
        held = self._target if self._target is not None else self._feedback.steer
        return ActuatorRequest(_clip(held, self.limits.max_steer), 0.0, True, True, True)

    def _hold(self, held: float, state: str, reason: str, drive_enable: bool = True) -> Decision:
        self._target = held
        return Decision(ActuatorRequest(held, 0.0, True, drive_enable, True), state, reason)
