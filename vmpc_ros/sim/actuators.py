"""Actuators between the controller's commands and a vehicle body model.

- Steering: the command reaches the servo after a pure dead time `steer_dead_time`; the servo
  follows it as a first-order lag with time constant `steer_time_constant`, its rate limited to
  the vehicle's `max_steer_rate`: delta' = clip((delta_target - delta) / tau, +-rate_max).
  The output is the steering-angle velocity, the input of CommonRoad's body models.
- Speed: a proportional speed loop a = k (v_ref - v), limited to [-max_decel, max_accel].
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class ActuatorParams:
    steer_time_constant: float = 0.05  # s
    steer_dead_time: float = 0.0       # s
    speed_gain: float = 1.0            # 1/s
    max_accel: float = 3.0             # m/s^2
    max_decel: float = 6.0             # m/s^2


class Actuators:
    def __init__(self, params: ActuatorParams, max_steer_rate: float):
        if params.steer_time_constant <= 0.0 or params.steer_dead_time < 0.0:
            raise ValueError("steer_time_constant must be > 0 s and steer_dead_time >= 0 s")
        self.params = params
        self.max_steer_rate = max_steer_rate
        self._pending: deque[tuple[float, float]] = deque()
        self._target = 0.0

    def reset(self, steer: float = 0.0) -> None:
        self._pending.clear()
        self._target = steer

    def command(self, steer_command: float, time: float) -> None:
        """A new steering command issued at `time` (it takes effect after the dead time)."""
        if self.params.steer_dead_time > 0.0:
            self._pending.append((time + self.params.steer_dead_time, steer_command))
        else:
            self._target = steer_command

    def inputs(self, time: float, steer: float, speed: float,
               speed_command: float) -> tuple[float, float]:
        """(steering-angle velocity rad/s, longitudinal acceleration m/s^2) at `time`."""
        pending = self._pending
        while pending and pending[0][0] <= time + 1e-12:
            self._target = pending.popleft()[1]
        p = self.params
        rate = min(max((self._target - steer) / p.steer_time_constant, -self.max_steer_rate),
                   self.max_steer_rate)
        accel = min(max(p.speed_gain * (speed_command - speed), -p.max_decel), p.max_accel)
        return rate, accel
