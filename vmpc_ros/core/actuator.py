"""The steering actuator's commands in flight: which command acts when, and the wheel angle.

The actuator (vehicle parameters `steer_dead_time` D and `steer_time_constant` tau) applies the
command u_j issued at tick j (time t_j = j T, T the control period) from t_j + D to
t_{j+1} + D, and the wheel angle follows the active command through the first-order lag of
`vmpc_ros.core.model` (delta' = (u - delta) / tau). The first free move u_k of the QP therefore
acts from t_k + D: the prediction must start from the state at that moment, reached over the
commands already sent (u_{k-1}, u_{k-2}, ...) but not yet acting.

`CommandHistory` keeps the commands sent, newest first, and for each the wheel angle at the
start of its active interval, which follows from the commands alone (exact for the lag):

    delta_{j+1} = a delta_j + (1 - a) u_j,   a = e^{-T / tau}                       (lag)

With times relative to now (t_k = 0), command u_{k-m} (m >= 1) acts over
[D - m T, D - (m - 1) T); `segments(t_a, t_b, D)` lists the (duration, command) pieces over
[t_a, t_b) (t_b <= D), and `wheel_angle(t, D)` is the lag's response at t from the start of the
interval that contains it. Before the first recorded command the actuator is taken as at rest at
the angle given to `reset`. The dead time may change between ticks (it only places the
intervals; the recursion does not depend on it).
"""

from __future__ import annotations

import math
from collections import deque

_EPS = 1e-9  # s: interval boundaries closer than this are the same instant


class CommandHistory:
    def __init__(self, period: float, time_constant: float, capacity: int):
        if not (period > 0.0 and time_constant >= 0.0 and capacity >= 1):
            raise ValueError("CommandHistory needs period > 0, time_constant >= 0, capacity >= 1")
        self.period = period
        self.time_constant = time_constant
        self._a = math.exp(-period / time_constant) if time_constant > 0.0 else 0.0
        self._capacity = capacity
        self.reset(0.0)

    def reset(self, steer: float = 0.0) -> None:
        self._sent: deque[tuple[float, float]] = deque(maxlen=self._capacity)
        self._rest = steer
        self._next_start = steer  # wheel angle when the next command starts acting

    def __len__(self) -> int:
        return len(self._sent)

    def record(self, command: float) -> None:
        """The command sent this tick (acts after the dead time, for one period)."""
        self._sent.appendleft((command, self._next_start))
        a = self._a
        self._next_start = a * self._next_start + (1.0 - a) * command

    def command(self, m: int) -> tuple[float, float]:
        """(u_{k-m}, wheel angle at the start of its interval), m = 1 the newest."""
        if m <= len(self._sent):
            return self._sent[m - 1]
        return self._rest, self._rest

    def _index(self, t: float, dead_time: float) -> int:
        """m of the command acting at t (relative to now)."""
        return int(math.floor((dead_time - t) / self.period + _EPS)) + 1

    def segments(self, t_a: float, t_b: float, dead_time: float) -> list[tuple[float, float]]:
        """(duration, command) pieces of the commands acting over [t_a, t_b), t_b <= dead_time."""
        out = []
        m, t, T = self._index(t_a, dead_time), t_a, self.period
        while t < t_b - _EPS and m >= 1:
            end = min(dead_time - (m - 1) * T, t_b)
            if end - t > _EPS:
                out.append((end - t, self.command(m)[0]))
            t, m = end, m - 1
        return out

    def wheel_angle(self, t: float, dead_time: float) -> float:
        """The wheel angle at t (relative to now, t <= dead_time) that the commands give."""
        m = self._index(t, dead_time)
        u, start = self.command(m)
        if self.time_constant <= 0.0:
            return u
        elapsed = max(t - (dead_time - m * self.period), 0.0)
        return u + (start - u) * math.exp(-elapsed / self.time_constant)
