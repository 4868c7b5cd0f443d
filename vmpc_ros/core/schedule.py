"""Prediction step schedules: the horizon as data (paper Section 3.1-3.3, Table 2).

A schedule is a sequence of steps `(dt, hold)`; `hold` is how the input behaves over the step:
`zoh` (eq. 14, constant) or `foh` (eq. 15, linear from u(k) to u(k+1)). The schedules live in
config/controller.yaml (`params.schedule_from_list` reads them); those of the paper and its
baselines:

- VMPC: 12 x (0.02 s, zoh) + 13 x (0.1 s, foh): N_p = 25 points over 1.54 s (N_s = 12, T_s = 0.02 s,
  T_l = 0.1 s);
- MPC: 25 x (0.02 s, zoh): the same QP size over 0.5 s;
- MPC-long: 77 x (0.02 s, zoh): the same 1.54 s as VMPC at three times the size.

Any other schedule works the same way (e.g. a larger N_s at low speed, the paper's Remark 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

ZOH = "zoh"
FOH = "foh"
HOLDS = (ZOH, FOH)


@dataclass(frozen=True)
class Step:
    dt: float
    hold: str

    def __post_init__(self) -> None:
        if not (self.dt > 0.0 and np.isfinite(self.dt)):
            raise ValueError(
                f"step length dt = {self.dt!r} must be a positive finite number of seconds")
        if self.hold not in HOLDS:
            raise ValueError(f"hold = {self.hold!r} is not one of {HOLDS}")


@dataclass(frozen=True)
class Schedule:
    steps: tuple[Step, ...]

    def __post_init__(self) -> None:
        if not self.steps:
            raise ValueError("a schedule needs at least one step")

    @property
    def num_steps(self) -> int:
        return len(self.steps)

    @cached_property
    def dts(self) -> np.ndarray:
        a = np.array([s.dt for s in self.steps])
        a.flags.writeable = False
        return a

    @cached_property
    def start_times(self) -> np.ndarray:
        """Time from now at which each step starts (s); step j spans [t_j, t_j + dt_j]."""
        a = np.concatenate(([0.0], np.cumsum(self.dts)[:-1]))
        a.flags.writeable = False
        return a

    @property
    def horizon(self) -> float:
        return float(np.sum(self.dts))

    @cached_property
    def distinct(self) -> tuple[Step, ...]:
        """The distinct (dt, hold) pairs, in order of first use: one discretization each."""
        return tuple(dict.fromkeys(self.steps))

    @cached_property
    def distinct_index(self) -> np.ndarray:
        """For each step, the index of its (dt, hold) pair in `distinct`."""
        lookup = {s: i for i, s in enumerate(self.distinct)}
        a = np.array([lookup[s] for s in self.steps], dtype=np.intp)
        a.flags.writeable = False
        return a
