"""Excitation profile for identifying the actuators (pure): what vmpc-excite commands.

Steering: trapezoids. From 0 rad, the target jumps to a new level drawn uniformly from
[-amplitude, amplitude] (at least `min_move` away from the current one) and the command ramps
to it at `ramp_rate`, then holds for a time drawn from [hold_min, hold_max]. The ramp rate
stays below the vehicle's max_steer_rate so that the CAN bridge's rate limit passes the command
through unchanged (what was recorded is what the MCU got) and the servo is not rate-limited:
the response is the linear first-order lag plus dead time the identification fits, and each
ramp's corners (a change of slope) separate the lag from the dead time.
Speed: steps of +-`speed_step` around `speed` (drawn uniformly), held for a time drawn from
[speed_hold_min, speed_hold_max].
`lead_in` seconds of 0 rad at `speed` come first (the graph settles). Same seed, same profile.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ExcitationSpec:
    seconds: float = 60.0          # s, after the lead-in
    seed: int = 0
    amplitude: float = 0.25        # rad
    min_move: float = 0.05         # rad
    ramp_rate: float = 0.6         # rad/s
    hold_min: float = 0.4          # s
    hold_max: float = 1.5          # s
    speed: float = 3.0             # m/s
    speed_step: float = 0.4        # m/s
    speed_hold_min: float = 2.0    # s
    speed_hold_max: float = 5.0    # s
    lead_in: float = 1.0           # s


@dataclass(frozen=True)
class ExcitationProfile:
    steer_knots_t: np.ndarray      # s: the steering is linear between knots
    steer_knots: np.ndarray        # rad
    speed_t: np.ndarray            # s: each speed holds from its time to the next
    speed_values: np.ndarray       # m/s
    end: float                     # s

    def at(self, t: float) -> tuple[float, float]:
        """(steering rad, speed m/s) at t s from the start."""
        steer = float(np.interp(t, self.steer_knots_t, self.steer_knots))
        i = max(0, int(np.searchsorted(self.speed_t, t, side="right")) - 1)
        return steer, float(self.speed_values[i])


def make_profile(spec: ExcitationSpec) -> ExcitationProfile:
    if not (0.0 < spec.ramp_rate and 0.0 < spec.min_move < 2.0 * spec.amplitude
            and 0.0 < spec.hold_min <= spec.hold_max and spec.seconds > 0.0
            and 0.0 < spec.speed_hold_min <= spec.speed_hold_max
            and spec.speed - spec.speed_step > 0.0):
        raise ValueError(f"inconsistent excitation {spec}")
    rng = np.random.default_rng(spec.seed)
    end = spec.lead_in + spec.seconds
    t, level = spec.lead_in, 0.0
    knots_t, knots = [0.0, t], [0.0, 0.0]
    while t < end:
        new = level
        while abs(new - level) < spec.min_move:
            new = float(rng.uniform(-spec.amplitude, spec.amplitude))
        t += abs(new - level) / spec.ramp_rate
        knots_t.append(t)
        knots.append(new)
        t += float(rng.uniform(spec.hold_min, spec.hold_max))
        knots_t.append(t)
        knots.append(new)
        level = new
    speed_t, speeds = [0.0], [spec.speed]
    t = spec.lead_in
    while t < end:
        speed_t.append(t)
        speeds.append(spec.speed + float(rng.uniform(-spec.speed_step, spec.speed_step)))
        t += float(rng.uniform(spec.speed_hold_min, spec.speed_hold_max))
    return ExcitationProfile(np.array(knots_t), np.array(knots), np.array(speed_t),
                             np.array(speeds), end)
