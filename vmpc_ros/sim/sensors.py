"""Simulated sensors of the chassis: a lidar localizer's pose and an IMU (pure, no rclpy).

Both are fed the plant's ground truth (`PlantState`, centre of mass in `map`, REP-103) once per
plant step, in increasing time; a sensor samples at the first step at or after each point of its
time grid t_0 + k / rate (t_0 = the first update), so sample times are quantized to the plant
step (rates above the step rate give one sample per step). Noise comes from a
`numpy.random.Generator`; `sensor_generators(seed)` gives each sensor a stream of its own
(`SeedSequence(seed).spawn`), so a run is repeatable and changing one sensor's settings does not
change the other's noise.

Lidar pose (the localizer of the paper's Section 5: a pose in `map`, a fixed latency)::

    x_m = x + n_x,  y_m = y + n_y,  yaw_m = yaw + n_yaw,
    n_x, n_y ~ N(0, sigma_xy^2),  n_yaw ~ N(0, sigma_yaw^2)  (independent, white)

stamped at the measurement time t_k and released (returned by `update`) at the first update
with time >= t_k + latency: latency is quantized up to a whole plant step unless it is a multiple
of the step.

IMU (strapdown, body frame `base_link` at the centre of mass, x forward, y left, z up): the yaw
rate with a constant bias and white noise, and the body-frame accelerations of the centre of mass
over the last plant step [t_{j-1}, t_j] (finite differences of the plant's body velocities
v_x = v cos(beta), v_y = v sin(beta), yaw rate r; superscript m = mean of the two ends)::

    r_m  = r_j + b_r + n_r,                               n_r ~ N(0, sigma_r^2)
    a_x  = (v_x,j - v_x,j-1) / (t_j - t_j-1) - r^m v_y^m + n_ax
    a_y  = (v_y,j - v_y,j-1) / (t_j - t_j-1) + r^m v_x^m + n_ay,   n_a ~ N(0, sigma_a^2)

(d/dt of the body velocity plus omega x v: on a circle of radius R at constant speed v,
a_y = r v_x = v^2 / R, a_x = 0). The first sample, with no earlier state, takes dv/dt = 0.
Gravity is not part of these samples (the node adds it to the z axis, REP-145: an
accelerometer measures specific force).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from vmpc_ros.sim.plant import PlantState

TIME_EPS = 1e-6  # s: a step this close to a grid point counts as on it (accumulated step times)


def sensor_generators(seed: int) -> tuple[np.random.Generator, np.random.Generator]:
    """(lidar, imu) generators of two independent streams derived from `seed` (>= 0)."""
    lidar, imu = np.random.SeedSequence(int(seed)).spawn(2)
    return np.random.default_rng(lidar), np.random.default_rng(imu)


def _check(name: str, value: float, low: float, high: float, low_open: bool = False) -> None:
    ok = math.isfinite(value) and (low < value if low_open else low <= value) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        raise ValueError(f"{name} = {value!r} is out of range {bracket}{low:g}, {high:g}]")


@dataclass(frozen=True)
class LidarConfig:
    rate: float = 10.0         # Hz
    sigma_xy: float = 0.02     # m, standard deviation of x and of y
    sigma_yaw: float = 0.005   # rad
    latency: float = 0.05      # s, from measurement to delivery

    def __post_init__(self) -> None:
        _check("lidar rate", self.rate, 0.0, 1e4, low_open=True)
        _check("lidar sigma_xy", self.sigma_xy, 0.0, 100.0)
        _check("lidar sigma_yaw", self.sigma_yaw, 0.0, math.pi)
        _check("lidar latency", self.latency, 0.0, 10.0)


@dataclass(frozen=True)
class ImuConfig:
    rate: float = 100.0        # Hz
    gyro_bias: float = 0.001   # rad/s, constant yaw-rate bias
    gyro_sigma: float = 0.005  # rad/s, white noise on the yaw rate
    accel_sigma: float = 0.05  # m/s^2, white noise on a_x and a_y

    def __post_init__(self) -> None:
        _check("imu rate", self.rate, 0.0, 1e4, low_open=True)
        _check("imu gyro_bias", self.gyro_bias, -10.0, 10.0)
        _check("imu gyro_sigma", self.gyro_sigma, 0.0, 10.0)
        _check("imu accel_sigma", self.accel_sigma, 0.0, 100.0)


@dataclass(frozen=True)
class PoseMeasurement:
    stamp: float      # s, measurement time
    release: float    # s, earliest delivery time (stamp + latency)
    x: float          # m, map
    y: float          # m, map
    yaw: float        # rad (continuous, as the plant's; not wrapped)
    sigma_xy: float   # m, the noise it was drawn with (for the covariance)
    sigma_yaw: float  # rad


@dataclass(frozen=True)
class ImuSample:
    stamp: float        # s
    yaw_rate: float     # rad/s, with bias and noise
    accel_x: float      # m/s^2, body frame, without gravity
    accel_y: float      # m/s^2
    gyro_sigma: float   # rad/s, for the covariance
    accel_sigma: float  # m/s^2


class _Grid:
    """Sampling times t_0 + k / rate, t_0 = the first time offered."""

    def __init__(self, rate: float):
        self.period = 1.0 / rate
        self._t0: float | None = None
        self._k = 0

    def due(self, t: float) -> bool:
        if self._t0 is None:
            self._t0, self._k = t, 1
            return True
        if t + TIME_EPS < self._t0 + self._k * self.period:
            return False
        # next grid point strictly after t (skips points when the rate exceeds the step rate)
        self._k = int(math.floor((t - self._t0 + TIME_EPS) / self.period)) + 1
        return True


class LidarPoseSensor:
    def __init__(self, config: LidarConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._grid = _Grid(config.rate)
        self._pending: deque[PoseMeasurement] = deque()

    @property
    def pending(self) -> int:
        """Measurements taken but not yet released."""
        return len(self._pending)

    def update(self, state: PlantState) -> tuple[PoseMeasurement, ...]:
        """Offer the state at `state.time`; returns the measurements released by then (oldest
        first)."""
        c = self.config
        t = state.time
        if self._grid.due(t):
            n = self._rng.standard_normal(3)
            self._pending.append(PoseMeasurement(
                stamp=t, release=t + c.latency,
                x=state.x + c.sigma_xy * float(n[0]), y=state.y + c.sigma_xy * float(n[1]),
                yaw=state.yaw + c.sigma_yaw * float(n[2]),
                sigma_xy=c.sigma_xy, sigma_yaw=c.sigma_yaw))
        out = []
        while self._pending and self._pending[0].release <= t + TIME_EPS:
            out.append(self._pending.popleft())
        return tuple(out)


class Imu:
    def __init__(self, config: ImuConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._grid = _Grid(config.rate)
        self._previous: PlantState | None = None

    def update(self, state: PlantState) -> ImuSample | None:
        """Offer the state at `state.time` (every plant step: the accelerations are differences
        over consecutive offers); returns a sample when one is due."""
        previous, self._previous = self._previous, state
        if not self._grid.due(state.time):
            return None
        v_x, v_y, r = state.v_x, state.v_y, state.yaw_rate
        if previous is None or not state.time > previous.time:
            dvx = dvy = 0.0
            r_m, vx_m, vy_m = r, v_x, v_y
        else:
            dt = state.time - previous.time
            dvx = (v_x - previous.v_x) / dt
            dvy = (v_y - previous.v_y) / dt
            r_m = 0.5 * (r + previous.yaw_rate)
            vx_m = 0.5 * (v_x + previous.v_x)
            vy_m = 0.5 * (v_y + previous.v_y)
        c = self.config
        n = self._rng.standard_normal(3)
        return ImuSample(
            stamp=state.time,
            yaw_rate=r + c.gyro_bias + c.gyro_sigma * float(n[0]),
            accel_x=dvx - r_m * vy_m + c.accel_sigma * float(n[1]),
            accel_y=dvy + r_m * vx_m + c.accel_sigma * float(n[2]),
            gyro_sigma=c.gyro_sigma, accel_sigma=c.accel_sigma)
