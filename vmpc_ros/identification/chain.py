"""The delays a recorded drive of the simulated chassis adds to the MCU emulator's steering
dead time (pure; for vmpc-identify-bench, whose graph runs vmpc_ros.can.mcu_model).

vmpc-identify fits the whole chain, from the command's stamp (vmpc-excite, /command) to the
feedback's stamp (can_bridge at receipt, /actuator_feedback). A command stamped t_c reaches
the emulator later (DDS to the bridge, its frame sending, the CAN bus, the emulator's receive
thread); the emulator's next step, ending at t_j, takes it as the servo's target; the target
reaches the servo at t_j + d (d the emulator's dead time) and holds until the next step's
does; each step's feedback is stamped f after the step (CAN bus back, the bridge's receipt).
The fitted dead time is therefore

    D = d + c + f,

c the delay from the command's stamp to the emulator taking it, as the fit's model sees it
(the command held from its stamp): W + transport, W = sum h^2 / (2 sum h) the mean wait for
the emulator's next step when a command arrives at a random phase of its steps of lengths h
(h / 2 for steps of one length; a late step counts with its length, being hit more often).
Measured from the bag, without the CAN feedback path and without fitting the lag:

- d + c (`servo_delay`): the dead time that, with the emulator's true lag (and rate and angle
  limits), best explains the emulator's own servo angle, which it publishes on
  /actuator_command at each step (stamped t_j with its clock after the step's feedback frame is
  sent; the model's state, a float), from the commands of /command: the model of
  vmpc_ros.identification.actuator with its loss (squared, then Cauchy at the residuals'
  robust scale), the lag held at the true value;
- W from the spacings of the t_j;
- f (`feedback_delay`): the median of each feedback's stamp minus the nearest t_j (t_j is
  stamped after the feedback frame is sent, so f misses that send time, which c counts).

All stamps are ROS time of processes on one host (one clock).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from vmpc_ros.identification.actuator import Series, simulate

MAX_DELAY = 0.5   # s, the largest d + c searched


@dataclass(frozen=True)
class ChainDelays:
    step_period: float          # s, median emulator step
    step_wait: float            # s, W
    command_delay: float        # s, c
    feedback_delay: float       # s, f (median)
    feedback_delay_p95: float   # s
    servo_rms_residual: float   # rad, of the servo fit at d + c
    steps: int                  # emulator steps fitted

    @property
    def added_dead_time(self) -> float:
        """s: what the chain adds to the emulator's dead time (D - d)."""
        return self.command_delay + self.feedback_delay

    def summary(self) -> dict:
        return {"step_period_s": self.step_period, "step_wait_s": self.step_wait,
                "command_delay_s": self.command_delay,
                "feedback_delay_s": self.feedback_delay,
                "feedback_delay_p95_s": self.feedback_delay_p95,
                "servo_rms_residual_rad": self.servo_rms_residual, "steps": self.steps,
                "added_dead_time_s": self.added_dead_time}


def mean_wait(t: np.ndarray) -> float:
    """W of steps at the times t: sum h^2 / (2 sum h)."""
    h = np.diff(np.asarray(t, float))
    return float((h * h).sum() / (2.0 * h.sum()))


def feedback_delay(step_t: np.ndarray, feedback_t: np.ndarray) -> np.ndarray:
    """Each feedback stamp minus the nearest step stamp (s, signed)."""
    ta, tf = np.asarray(step_t, float), np.asarray(feedback_t, float)
    k = np.clip(np.searchsorted(ta, tf), 1, len(ta) - 1)
    nearest = np.where(np.abs(tf - ta[k - 1]) <= np.abs(ta[k] - tf), ta[k - 1], ta[k])
    return tf - nearest


def servo_delay(command: Series, servo: Series, time_constant: float, rate_limit: float,
                output_limit: float, start: float) -> tuple[float, float]:
    """(the dead time from the command to the servo with the lag held at time_constant, the
    rms residual there): least squares over the servo samples from the first change of the
    command on (from the last command before it), squared loss, then Cauchy."""
    changed = np.flatnonzero(command.value != command.value[0])
    begin = command.t[max(0, int(changed[0]) - 1)] if len(changed) else command.t[0]
    keep = (servo.t >= max(begin, start)) & (servo.t <= command.t[-1])
    t, y = servo.t[keep], servo.value[keep]

    def residuals(theta):
        return simulate(command, t, time_constant, theta[0], float(y[0]), rate_limit,
                        output_limit) - y

    bounds = ([0.0], [MAX_DELAY])
    first = least_squares(residuals, [0.1], bounds=bounds, x_scale=[0.05], method="trf")
    r = first.fun
    scale = max(1.4826 * float(np.median(np.abs(r - np.median(r)))), 1e-9)
    sol = least_squares(residuals, first.x, bounds=bounds, x_scale=[0.05], method="trf",
                        loss="cauchy", f_scale=scale)
    return float(sol.x[0]), float(np.sqrt(np.mean(sol.fun ** 2)))


def chain_delays(command: Series, servo: Series, feedback_t, dead_time: float,
                 time_constant: float, rate_limit: float, output_limit: float,
                 start: float = 0.0) -> ChainDelays:
    """The emulator's true dead_time and time_constant; stamps in s on one clock: the
    commands, the emulator's steps with its servo angle, the feedback; the emulator's steps
    from `start` on."""
    if len(servo.t) < 10 or len(command.t) < 2:
        raise ValueError(f"{len(command.t)} commands and {len(servo.t)} emulator steps: "
                         "nothing to time")
    total, rms = servo_delay(command, servo, time_constant, rate_limit, output_limit, start)
    ta = servo.t[(servo.t >= start) & (servo.t <= command.t[-1])]
    tf = np.asarray(feedback_t, float)
    f = feedback_delay(ta, tf[(tf >= ta[0]) & (tf <= ta[-1])])
    return ChainDelays(step_period=float(np.median(np.diff(ta))), step_wait=mean_wait(ta),
                       command_delay=total - dead_time, feedback_delay=float(np.median(f)),
                       feedback_delay_p95=float(np.percentile(f, 95)),
                       servo_rms_residual=rms, steps=len(ta))
