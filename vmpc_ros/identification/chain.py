"""The delays a recorded drive of the simulated chassis adds to the MCU emulator's steering
dead time (pure; for vmpc-identify-bench, whose graph runs vmpc_ros.can.mcu_model).

vmpc-identify fits the whole chain, from the command's stamp (vmpc-excite, /command) to the
feedback's stamp (can_bridge at receipt, /actuator_feedback). A command stamped t_c reaches
the emulator c later (DDS to the bridge, its frame sending, the CAN bus, the emulator's
receive thread); the emulator's next step, ending at t_j, takes it; it reaches the servo at
t_j + d (d the emulator's dead time) and holds there until the next step's target does; the
feedback of each step is stamped f after the step (CAN bus back, the bridge's receipt).

What the fit's dead time D then is, to first order (a command that moves linearly, as the
excitation's ramps do): the model holds each command from its stamp (zero-order hold) and
delays it by D, the emulator holds the command its last step took and delays it by d, so both
servo targets are the same when their commands are equally old on average:

    D = d + A - H + f,
    A = sum_j h_j (t_j - t_c(j) + h_j / 2) / sum_j h_j,   H = sum_i p_i^2 / (2 sum_i p_i),

A the emulator's mean age of the command it holds (t_c(j) the stamp of the command step j
took, h_j how long it holds, the next step's length), H the model's mean age of its held
command (p_i the spacing of the command stamps). For commands arriving at a random phase of
the steps, A = H + c + W with W = sum h^2 / (2 sum h) the mean wait for the next step (h / 2
for steps of one length h), so D = d + W + c + f; when the command and the steps have one
period (a fixed phase), A - H is that phase plus c. Measured from the bag with the emulator's
/actuator_command (published at each step after its feedback frame is sent, stamped t_j with
the emulator's clock; the servo angle of that step):

- which command each step took, by c (`command_delay`): the emulator is replayed (its own
  McuModel, the true lag and dead time) over the recorded step times, each step taking the
  latest command stamped at or before its end minus c; c is the delay on a grid (1 ms, then
  0.25 ms around the best) whose replayed servo angles are closest to the recorded ones in
  the mean absolute difference (robust: a command that a stalled process delayed more than
  the others costs a few steps, not the estimate);
- A, H and W from those stamps;
- f (`feedback_delay`): the median of each feedback's stamp minus the nearest t_j (t_j is
  stamped after the feedback frame is sent, so f misses that send time, which A counts).

All stamps are ROS time of processes on one host (one clock).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vmpc_ros.can.codec import ActuatorRequest
from vmpc_ros.can.mcu_model import McuModel, McuModelParams

GRID = 0.25e-3          # s, resolution of the command delay
MAX_COMMAND_DELAY = 0.06  # s, the largest searched


@dataclass(frozen=True)
class ChainDelays:
    step_period: float            # s, median emulator step
    step_wait: float              # s, W
    held_age: float               # s, A
    command_hold: float           # s, H
    command_delay: float          # s, c
    command_delay_residual: float  # rad, mean |replayed - recorded servo| at c
    feedback_delay: float         # s, f (median)
    feedback_delay_p95: float     # s
    steps: int                    # emulator steps replayed

    @property
    def added_dead_time(self) -> float:
        """s: what the chain adds to the emulator's dead time (D - d)."""
        return self.held_age - self.command_hold + self.feedback_delay

    def summary(self) -> dict:
        return {"step_period_s": self.step_period, "step_wait_s": self.step_wait,
                "held_command_age_s": self.held_age, "command_hold_s": self.command_hold,
                "command_delay_s": self.command_delay,
                "command_delay_residual_rad": self.command_delay_residual,
                "feedback_delay_s": self.feedback_delay,
                "feedback_delay_p95_s": self.feedback_delay_p95, "steps": self.steps,
                "added_dead_time_s": self.added_dead_time}


def mean_hold(t: np.ndarray) -> float:
    """The mean age of a zero-order hold sampled at the times t: sum h^2 / (2 sum h)."""
    h = np.diff(np.asarray(t, float))
    return float((h * h).sum() / (2.0 * h.sum()))


def held_age(command_t: np.ndarray, step_t: np.ndarray, delay: float) -> float:
    """A: the time-weighted mean age of the command the steps hold (each step j >= 1 takes
    the latest command stamped at or before step_t[j] - delay and holds it for the next
    step's length)."""
    tc, ta = np.asarray(command_t, float), np.asarray(step_t, float)
    taken = np.searchsorted(tc, ta[1:-1] - delay, side="right") - 1
    h = np.diff(ta)[1:]
    ok = taken >= 0
    age = ta[1:-1][ok] - tc[taken[ok]] + 0.5 * h[ok]
    return float((h[ok] * age).sum() / h[ok].sum())


def feedback_delay(step_t: np.ndarray, feedback_t: np.ndarray) -> np.ndarray:
    """Each feedback stamp minus the nearest step stamp (s, signed)."""
    ta, tf = np.asarray(step_t, float), np.asarray(feedback_t, float)
    k = np.clip(np.searchsorted(ta, tf), 1, len(ta) - 1)
    nearest = np.where(np.abs(tf - ta[k - 1]) <= np.abs(ta[k] - tf), ta[k - 1], ta[k])
    return tf - nearest


def replay(params: McuModelParams, command_t: np.ndarray, command_steer: np.ndarray,
           step_t: np.ndarray, servo0: float, delay: float) -> np.ndarray:
    """The emulator's servo angle at the steps step_t[1:], from servo0 at step_t[0] (its
    delay line empty: start where the command has been constant for the dead time), each
    step taking the latest command stamped at or before its end minus `delay`."""
    m = McuModel(params)
    m.steer = float(servo0)
    taken = np.searchsorted(command_t, np.asarray(step_t)[1:] - delay, side="right") - 1
    out = np.empty(len(taken))
    for j, (i, h) in enumerate(zip(taken.tolist(), np.diff(step_t).tolist())):
        if i >= 0:
            m.on_command(ActuatorRequest(float(command_steer[i]), 0.0, True, True, False), j)
        m.step(h)
        out[j] = m.steer
    return out


def command_delay(params: McuModelParams, command_t, command_steer, step_t,
                  servo) -> tuple[float, float]:
    """(c, mean |replayed - recorded| at c) over the grid 0 .. MAX_COMMAND_DELAY."""
    tc, uc = np.asarray(command_t, float), np.asarray(command_steer, float)
    ta, ya = np.asarray(step_t, float), np.asarray(servo, float)
    best = (math.inf, 0.0)

    def search(grid) -> None:
        nonlocal best
        for c in grid:
            err = float(np.mean(np.abs(replay(params, tc, uc, ta, ya[0], c) - ya[1:])))
            if err < best[0]:
                best = (err, float(c))

    search(np.arange(0.0, MAX_COMMAND_DELAY + 1e-9, 4 * GRID))        # 1 ms, then finer
    coarse = best[1]
    search(np.arange(max(0.0, coarse - 3 * GRID), coarse + 3.5 * GRID, GRID))
    return best[1], best[0]


def chain_delays(params: McuModelParams, command_t, command_steer, step_t, servo,
                 feedback_t, start: float) -> ChainDelays:
    """Stamps in s on one clock (increasing): the commands and their steering, the emulator's
    steps and their servo angles, the feedback. The replay starts at the first step after
    `start` (a time the command has been constant since at least the dead time before)."""
    ta, ya = np.asarray(step_t, float), np.asarray(servo, float)
    keep = (ta >= start) & (ta <= np.max(command_t))
    ta, ya = ta[keep], ya[keep]
    if len(ta) < 10:
        raise ValueError(f"{len(ta)} emulator steps while commanded: nothing to time")
    c, residual = command_delay(params, command_t, command_steer, ta, ya)
    tf = np.asarray(feedback_t, float)
    f = feedback_delay(ta, tf[(tf >= ta[0]) & (tf <= ta[-1])])
    tc = np.asarray(command_t, float)
    return ChainDelays(step_period=float(np.median(np.diff(ta))), step_wait=mean_hold(ta),
                       held_age=held_age(tc, ta, c),
                       command_hold=mean_hold(tc[(tc >= ta[0]) & (tc <= ta[-1])]),
                       command_delay=c, command_delay_residual=residual,
                       feedback_delay=float(np.median(f)),
                       feedback_delay_p95=float(np.percentile(f, 95)), steps=len(ta))
