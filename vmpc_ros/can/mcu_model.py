"""What the chassis MCU does with the command frames, for the emulator (pure, no rclpy, no I/O).

Per command frame (already decoded by the codec; a frame the codec refuses, or whose
AliveCounter repeats the previous one, is dropped and sets CommandChecksumError until the next
good frame):
- StopRequest, or no good command for `command_timeout` (CommandTimeout set): the speed target
  is 0 and the steering target is held where it is; mode "stopping" (then "standby" at rest);
- SteerEnable / DriveEnable 0: that actuator is not driven (steering stays where it is, the
  drive coasts down at `coast_decel`); mode "standby" when neither is enabled;
- otherwise mode "auto": the targets are taken.
Actuators, advanced by `step(dt)` (the model's time t is the sum of the steps; a step takes
the targets of the last good command at its end t_k):
- steering servo: an exact first-order lag plus dead time on the step grid. The target taken
  at t_k reaches the servo at t_k + `steer_dead_time` (a delay line; at once for a dead time 0,
  i.e. from the start of the next step, the first one it can act on) and holds until the next
  target reaches it; the servo follows it as
  delta' = clip((target - delta) / `steer_time_constant`, +-`max_steer_rate`), the target
  clipped to +-`max_steer`, integrated in closed form (vmpc_ros.identification.lag) piece by
  piece between the releases, so that a step of any length (and a dead time that is no
  multiple of it) gives the continuous solution at the step's end. A step response taken at
  t_k is therefore delta(t) = a (1 - exp(-(t - t_k - d) / tau)) for t >= t_k + d (below the
  rate limit). A target of "not driven" (steering disabled) stops the servo at once and empties
  the delay line;
- drive: the speed setpoint moves towards its target within `max_accel` / `stop_decel`; when
  a plant reports its real speed (`measure_speed`), the feedback carries that instead, and the
  setpoint starts from the first one.
Faults for tests: `inject_fault(name)` sets a fault bit (e.g. "SteerFault"); a set
EmergencyStop stops like a StopRequest.
Driver take-over for tests: `set_manual_override(True)`: mode "manual_override", neither
enable reported, neither actuator driven by the host (steering stays, drive coasts) whatever
the frames ask, until `set_manual_override(False)`; then the frames apply again.
`drop_enables({"steer"})` / `{"drive"}`: the MCU drops that enable (reports it 0 and does not
drive that actuator) although the frames ask for it.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from vmpc_ros.can.codec import ActuatorRequest, McuFeedback
from vmpc_ros.identification.lag import advance


@dataclass(frozen=True)
class McuModelParams:
    max_steer: float = 0.45            # rad
    max_steer_rate: float = 0.8        # rad/s
    steer_time_constant: float = 0.05  # s
    steer_dead_time: float = 0.0       # s
    max_accel: float = 1.5             # m/s^2
    stop_decel: float = 3.0            # m/s^2
    coast_decel: float = 0.5           # m/s^2
    command_timeout: float = 0.1       # s


class McuModel:
    def __init__(self, params: McuModelParams = McuModelParams(), counter_modulo: int = 16):
        self.p = params
        self._modulo = counter_modulo
        self.steer = 0.0
        self.speed = 0.0
        self.measured_speed: float | None = None  # set by a coupled plant
        self._request: ActuatorRequest | None = None
        self._last_counter: int | None = None
        self._since_command = math.inf
        self._bad_command = False
        self._faults: set[str] = set()
        self.manual_override = False
        self._dropped: frozenset[str] = frozenset()
        self.commands = self.dropped = 0
        self._time = 0.0                                       # s, sum of the steps
        self._steer_line: deque[tuple[float, float]] = deque()  # (release time, target)
        self._delayed_steer: float | None = None

    def on_command(self, request: ActuatorRequest, counter: int) -> None:
        if counter == self._last_counter:
            self.on_bad_command()
            return
        self._last_counter = counter
        self._request = request
        self._since_command = 0.0
        self._bad_command = False
        self.commands += 1

    def on_bad_command(self) -> None:
        self._bad_command = True
        self.dropped += 1

    def measure_speed(self, speed: float) -> None:
        """The coupled plant's speed; the first one also starts the drive's setpoint there
        (the MCU takes over a rolling vehicle at its speed)."""
        if self.measured_speed is None:
            self.speed = speed
        self.measured_speed = speed

    def inject_fault(self, name: str, active: bool = True) -> None:
        (self._faults.add if active else self._faults.discard)(name)

    def set_manual_override(self, active: bool) -> None:
        self.manual_override = active

    @staticmethod
    def drop_enables_problem(actuators) -> str | None:
        """None if `drop_enables(actuators)` takes them, else why not."""
        unknown = set(actuators) - {"steer", "drive"}
        return f"unknown actuator(s) {sorted(unknown)} (steer, drive)" if unknown else None

    def drop_enables(self, actuators) -> None:
        """The enables the MCU drops ("steer", "drive"); empty: none."""
        reason = self.drop_enables_problem(actuators)
        if reason:
            raise ValueError(reason)
        self._dropped = frozenset(actuators)

    def enabled(self) -> tuple[bool, bool]:
        """(steering, drive) driven by the host's frames."""
        r = self._request
        if r is None or self.manual_override:
            return False, False
        return (r.steer_enable and "steer" not in self._dropped,
                r.drive_enable and "drive" not in self._dropped)

    @property
    def timed_out(self) -> bool:
        return self._since_command > self.p.command_timeout

    def targets(self) -> tuple[float | None, float, str]:
        """(steering target or None = not driven, speed target, mode)."""
        if self.manual_override:
            return None, 0.0, "manual_override"
        r = self._request
        steer_on, drive_on = self.enabled()
        stopping = self.timed_out or r is None or r.stop_request or "EmergencyStop" in self._faults
        if not steer_on and not drive_on:
            return None, 0.0, "fault" if self._faults - {"EmergencyStop"} else "standby"
        steer = None if not steer_on else (self.steer if stopping else r.steer)
        speed = 0.0 if stopping or not drive_on else r.speed
        if self._faults - {"EmergencyStop"}:
            mode = "fault"
        elif stopping:
            mode = "stopping" if abs(self.speed) > 1e-3 else "standby"
        else:
            mode = "auto"
        return steer, speed, mode

    def step(self, dt: float) -> None:
        p = self.p
        start = self._time
        self._time += max(dt, 0.0)
        self._since_command += dt
        t, end, line = start, self._time, self._steer_line
        if self.manual_override:  # the driver has the wheel from now on: the servo is not driven
            line.clear()
            self._delayed_steer = None
        while True:  # the servo over (start, end], piece by piece between the releases
            released = bool(line) and line[0][0] <= end
            until = max(line[0][0], t) if released else end
            if self._delayed_steer is not None:
                self.steer = advance(self.steer, self._delayed_steer, until - t,
                                     p.steer_time_constant, p.max_steer_rate)
            t = until
            if not released:
                break
            self._delayed_steer = min(max(line.popleft()[1], -p.max_steer), p.max_steer)
        steer_target, speed_target, _ = self.targets()   # taken at the step's end
        if steer_target is None:
            line.clear()
            self._delayed_steer = None
        else:
            line.append((self._time + p.steer_dead_time, steer_target))
        if self.enabled()[1]:
            up, down = p.max_accel * dt, p.stop_decel * dt
        else:
            speed_target, up, down = 0.0, 0.0, p.coast_decel * dt
        self.speed = min(max(speed_target, self.speed - down), self.speed + up)

    def feedback(self, counter: int) -> McuFeedback:
        _, _, mode = self.targets()
        r = self._request
        steer_on, drive_on = self.enabled()
        faults = set(self._faults)
        if self.timed_out and r is not None:
            faults.add("CommandTimeout")
        if self._bad_command:
            faults.add("CommandChecksumError")
        speed = self.speed if self.measured_speed is None else self.measured_speed
        return McuFeedback(steer=self.steer, speed=speed, mode=mode,
                           steer_enabled=steer_on, drive_enabled=drive_on,
                           faults=tuple(sorted(faults)), counter=counter % self._modulo)
