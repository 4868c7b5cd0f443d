"""The bridge's safety logic: from the controller's command and the MCU's feedback to the
request that goes into the next command frame. Pure (no rclpy, no CAN I/O).

Engagement (drive-by-wire take-over). The bridge is engaged (at start, with `engaged=True`) or
disengaged. It disengages by itself, and stays so, when
- a feedback frame reports McuMode `manual_override` (the driver took over), or
- a feedback frame received more than `enable_timeout` after the bridge began asking for an
  enable (SteerEnable or DriveEnable, asked for without a break) reports it off (the MCU
  dropped it, or never raised it); frames older than that may still show the MCU's state
  before the request, so they do not count;
and on `disengage()`. Only `engage()` ends it, and it is refused while the MCU's feedback is
missing or silent or reports `manual_override`. After an engage the steering starts from the
measured angle, as after the first feedback.

Every frame carries one ActuatorRequest, chosen in this order (times are the bridge's monotonic
clock at receipt, not message stamps, so that a stopped sim clock cannot keep a command fresh):
1. no feedback yet: state "error", neither steering nor drive enabled, stop requested, speed
   0 (the wheel's angle is unknown, so no angle can be held);
2. disengaged: state "disengaged", neither enabled, stop requested, speed 0, the steering
   target at the measured angle (nothing is asked of the MCU; the driver has the vehicle);
3. feedback silent (the last one older than `feedback_timeout`): state "error", drive
   disabled, stop requested, speed 0, steering held;
4. a stopping fault bit set by the MCU (`stop_faults`: SteerFault, DriveFault,
   EmergencyStop): state "error", stop requested, speed 0, steering held, drive enabled (the
   MCU brakes);
5. no command yet, or the last one older than `command_timeout`: state "stopping", stop
   requested, speed 0, steering held, both enabled;
6. otherwise state "tracking": the command, clamped.
StopRequest is 0 and the speed non-zero only in rule 6. "Steering held" is the last steering
target sent (the measured angle before any was sent, so the first frames after the MCU
answers hold the wheel where it is).
Clamping, always: |steer| <= min(vehicle max_steer_angle, the DBC range), steering target moved
at most max_steer_rate * (time since the last frame) per frame, speed within
[0, min(max_speed, the DBC range)]. A command with NaN or inf is refused at receipt (the
previous one stays, and ages); the request is finite by construction.

A leaving bridge's last frames (`stop_request`): stop, speed 0, steering held, both enabled
(the MCU brakes); nothing enabled while disengaged or before any feedback.

`restart_commanding` is a bridge's return to sending (its lifecycle activate) after a pause in
which it sent nothing: the last command is forgotten ("no command yet" until the next one),
the steering starts again from the measured angle, and the enable timers start with the next
frame. The engagement is kept: a pause is not a re-engage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from vmpc_ros.can.codec import ActuatorRequest, McuFeedback

TAKE_OVER_MODES = ("manual_override",)   # McuMode values that mean the driver has the vehicle
ENABLE_SIGNALS = {"steer": "SteerEnabled", "drive": "DriveEnabled"}


@dataclass(frozen=True)
class SafetyLimits:
    max_steer: float          # rad, already min(vehicle, DBC)
    max_steer_rate: float     # rad/s
    max_speed: float          # m/s, already min(limit, DBC)
    command_timeout: float    # s
    feedback_timeout: float   # s
    enable_timeout: float = 0.5  # s: an enable asked for this long must be reported on
    stop_faults: tuple[str, ...] = ("SteerFault", "DriveFault", "EmergencyStop")

    def __post_init__(self):
        for name in ("max_steer", "max_steer_rate", "max_speed", "command_timeout",
                     "feedback_timeout", "enable_timeout"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value} must be finite and > 0")


@dataclass(frozen=True)
class Decision:
    request: ActuatorRequest
    state: str               # "tracking" | "stopping" | "error" | "disengaged"
    reason: str              # "" while tracking


@dataclass(frozen=True)
class Disengagement:
    """Why the bridge is disengaged: `cause` is "take_over" (manual override), "enable_lost"
    (an enable the bridge asked for is reported off), "request" (disengage()) or "start"."""

    cause: str
    reason: str
    since: float             # s, bridge monotonic time


def _clip(value: float, bound: float) -> float:
    return min(max(value, -bound), bound)


class CommandSupervisor:
    def __init__(self, limits: SafetyLimits, engaged: bool = True):
        self.limits = limits
        self._command: tuple[float, float] | None = None
        self._command_time = -math.inf
        self._feedback: McuFeedback | None = None
        self._feedback_time = -math.inf
        self._target: float | None = None     # the steering target last sent
        self._last_frame_time: float | None = None
        self._asked_since: dict[str, float | None] = {"steer": None, "drive": None}
        self.disengagement: Disengagement | None = None if engaged else \
            Disengagement("start", "not engaged at start (call engage)", -math.inf)

    @property
    def engaged(self) -> bool:
        return self.disengagement is None

    def on_command(self, steer: float, speed: float, now: float) -> str | None:
        """Store a command; returns why it was refused (None when taken)."""
        if not (math.isfinite(steer) and math.isfinite(speed)):
            return f"command not finite (steer {steer}, speed {speed})"
        self._command, self._command_time = (steer, speed), now
        return None

    def on_feedback(self, feedback: McuFeedback, now: float) -> None:
        """Store the MCU's feedback; a take-over or a lost enable disengages (module doc)."""
        self._feedback, self._feedback_time = feedback, now
        if not self.engaged:
            return
        if feedback.mode in TAKE_OVER_MODES:
            self._disengage("take_over", f"MCU in {feedback.mode} (driver take-over)", now)
            return
        reported = {"steer": feedback.steer_enabled, "drive": feedback.drive_enabled}
        for actuator, since in self._asked_since.items():
            if since is not None and now - since > self.limits.enable_timeout \
                    and not reported[actuator]:
                self._disengage("enable_lost", f"MCU reports {ENABLE_SIGNALS[actuator]} 0 "
                                f"although asked for {now - since:.3f} s", now)
                return

    def engage(self, now: float) -> str | None:
        """Engage (again); returns why it was refused (None when engaged)."""
        fb = self._feedback
        if fb is None:
            return "no MCU feedback yet"
        if self.feedback_age(now) > self.limits.feedback_timeout:
            return f"MCU feedback silent for {self.feedback_age(now):.3f} s"
        if fb.mode in TAKE_OVER_MODES:
            return f"MCU still in {fb.mode}"
        if not self.engaged:
            self.disengagement = None
            self._target = None  # start from the measured angle
        return None

    def disengage(self, now: float) -> None:
        if self.engaged:
            self._disengage("request", "disengage requested", now)

    def _disengage(self, cause: str, reason: str, now: float) -> None:
        self.disengagement = Disengagement(cause, reason, now)
        self._target = None

    def restart_commanding(self) -> None:
        """Forget the command, the steering target and the enable timers (module docstring)."""
        self._command, self._command_time = None, -math.inf
        self._target = None
        self._last_frame_time = None
        self._asked_since = {"steer": None, "drive": None}

    def command_age(self, now: float) -> float:
        return now - self._command_time

    def feedback_age(self, now: float) -> float:
        return now - self._feedback_time

    def decide(self, now: float) -> Decision:
        """The request of the frame sent at `now` (advances the steering rate limit)."""
        decision = self._decide(now)
        r = decision.request
        for actuator, asked in (("steer", r.steer_enable), ("drive", r.drive_enable)):
            if not asked:
                self._asked_since[actuator] = None
            elif self._asked_since[actuator] is None:
                self._asked_since[actuator] = now
        return decision

    def _decide(self, now: float) -> Decision:
        lim, fb = self.limits, self._feedback
        dt = 0.0 if self._last_frame_time is None else max(now - self._last_frame_time, 0.0)
        self._last_frame_time = now
        if fb is None:
            return Decision(ActuatorRequest(0.0, 0.0, False, False, True), "error",
                            "no MCU feedback yet")
        if not self.engaged:
            return Decision(ActuatorRequest(_clip(fb.steer, lim.max_steer), 0.0, False, False,
                                            True), "disengaged", self.disengagement.reason)
        held = self._target if self._target is not None else fb.steer
        held = _clip(held, lim.max_steer)
        stop_faults = [f for f in fb.faults if f in lim.stop_faults]
        command_fresh = self._command is not None and \
            self.command_age(now) <= lim.command_timeout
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
        """The request of a leaving bridge: stop, steering held; nothing enabled while
        disengaged or if the wheel's angle was never known."""
        fb = self._feedback
        if not self.engaged and fb is not None:
            return ActuatorRequest(_clip(fb.steer, self.limits.max_steer), 0.0, False, False,
                                   True)
        if self._target is None and fb is None:
            return ActuatorRequest(0.0, 0.0, False, False, True)
        held = self._target if self._target is not None else fb.steer
        return ActuatorRequest(_clip(held, self.limits.max_steer), 0.0, True, True, True)

    def _hold(self, held: float, state: str, reason: str, drive_enable: bool = True) -> Decision:
        self._target = held
        return Decision(ActuatorRequest(held, 0.0, True, drive_enable, True), state, reason)
