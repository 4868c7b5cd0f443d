"""The MCU emulator's steering servo (vmpc_ros.can.mcu_model): an exact first-order lag plus
dead time on the model's step grid (pure: no rclpy, no CAN).

Reference values are closed form, from the model's docstring: a step of the target to `a`,
taken by the step that ends at t_k, gives delta(t) = a (1 - exp(-(t - t_k - d) / tau)) for
t >= t_k + d and 0 before; with the rate limit r, delta ramps at r until a - delta = r tau
(after (a - r tau) / r s) and is exponential from there. The same holds for any step length,
for a dead time that is no multiple of the step, and for d = 0 (the target taken at t_k acts
from t_k, not over the step before it).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vmpc_ros.can.codec import ActuatorRequest
from vmpc_ros.can.mcu_model import McuModel, McuModelParams

TAU, A = 0.15, 0.1
GO = ActuatorRequest(A, 0.0, True, True, False)


def step_response(t: np.ndarray, taken: float, dead: float, a: float = A, tau: float = TAU,
                  rate: float = math.inf) -> np.ndarray:
    s = np.maximum(t - taken - dead, 0.0)
    if a <= rate * tau:
        return a * (1.0 - np.exp(-s / tau))
    ramp = (a - rate * tau) / rate
    return np.where(s <= ramp, rate * s, a - rate * tau * np.exp(-(s - ramp) / tau))


def run(steps: np.ndarray, dead: float, rate: float = 50.0, a: float = A, first: int = 0):
    """Servo angles after each step; the step command to `a` is received before step `first`
    (before it: 0 rad, driven)."""
    m = McuModel(McuModelParams(steer_time_constant=TAU, steer_dead_time=dead,
                                max_steer_rate=rate, max_steer=0.45, command_timeout=10.0))
    angles = []
    for i, dt in enumerate(steps):
        m.on_command(ActuatorRequest(a if i >= first else 0.0, 0.0, True, True, False), i)
        m.step(float(dt))
        angles.append(m.steer)
    return np.array(angles)


@pytest.mark.parametrize("dead", [0.0, 0.02, 0.07, 0.08, 0.1])
def test_step_response_is_the_lag_plus_dead_time_from_the_step_that_took_it(dead):
    dt, first = 0.02, 3
    t = dt * np.arange(1, 61)           # the step ends t_k
    got = run(np.full(60, dt), dead, first=first)
    expected = step_response(t, t[first], dead)
    assert np.max(np.abs(got - expected)) < 1e-12
    # nothing moves before t_k + d: with d = 0 the step that took the target ends at 0 rad
    assert np.all(got[t <= t[first] + dead + 1e-9] == 0.0)
    assert got[first + 1 + round(dead / dt) + (1 if dead % dt > 1e-9 else 0)] > 0.0


def test_dead_time_of_one_step_is_zero_dead_time_one_step_later():
    dt = 0.02
    zero, one = run(np.full(40, dt), 0.0), run(np.full(40, dt), dt)
    assert np.max(np.abs(one[1:] - zero[:-1])) < 1e-12 and one[0] == 0.0


def test_irregular_steps_sample_the_same_continuous_response():
    rng = np.random.default_rng(3)
    steps = rng.uniform(0.005, 0.05, 80)  # a late emulator thread: steps of any length
    t = np.cumsum(steps)
    for dead in (0.0, 0.08, 0.093):
        got = run(steps, dead, first=2)
        assert np.max(np.abs(got - step_response(t, t[2], dead))) < 1e-12, dead


def test_rate_limited_step_ramps_then_lags():
    dt, a, rate = 0.02, 0.3, 0.8         # r tau = 0.12 < a: a ramp of 0.225 s first
    t = dt * np.arange(1, 61)
    got = run(np.full(60, dt), 0.08, rate=rate, a=a)
    assert np.max(np.abs(got - step_response(t, t[0], 0.08, a=a, rate=rate))) < 1e-12
    assert np.max(np.diff(got)) <= rate * dt + 1e-12


def test_target_is_clipped_to_max_steer():
    got = run(np.full(100, 0.02), 0.0, a=0.6)  # max_steer 0.45
    assert got[-1] == pytest.approx(0.45 * (1.0 - math.exp(-(2.0 - 0.02) / TAU)), abs=1e-12)


def test_disabling_the_steering_stops_the_servo_and_empties_the_delay_line():
    m = McuModel(McuModelParams(steer_time_constant=TAU, steer_dead_time=0.06,
                                max_steer_rate=50.0, command_timeout=10.0))
    for i in range(10):
        m.on_command(GO, i)
        m.step(0.02)
    moving = m.steer
    assert moving > 0.0
    m.on_command(ActuatorRequest(0.0, 0.0, False, True, False), 10)
    m.step(0.02)          # the servo moves over this step, the end takes "not driven"
    held = m.steer
    for i in range(11, 20):
        m.on_command(ActuatorRequest(0.0, 0.0, False, True, False), i)
        m.step(0.02)
    assert m.steer == held
    # enabled again towards 0: nothing queued from before; the new target acts 0.06 s later
    t0 = 20 * 0.02
    angles = []
    for i in range(20, 30):
        m.on_command(ActuatorRequest(0.0, 0.0, True, True, False), i)
        m.step(0.02)
        angles.append(m.steer)
    t = 0.02 * np.arange(21, 31)
    expected = held * np.exp(-np.maximum(t - (t0 + 0.02) - 0.06, 0.0) / TAU)
    assert np.max(np.abs(np.array(angles) - expected)) < 1e-12
