"""Localization around `PoseImuFilter`: input checks, dropout rules, odometry output, diagnostics.

Pure (no rclpy): `localization_bridge` converts messages into `PoseInput` / `ImuInput` and feeds
this class, and the in-process closed loop (vmpc_ros.sim.sensed_loop) feeds it the simulated
sensors directly, so the node and the evaluation run the same localization, bit for bit. Times
are seconds: `now` is the consumer's clock (the node clock, sim time in a simulated graph), input
times are measurement stamps.

Inputs. A pose or IMU sample stamped more than FUTURE_TOLERANCE ahead of `now` is refused and
counted as invalid (a sender on another clock: the filter would integrate up to it); so is a
message the adapter could not convert (`invalid_pose` / `invalid_imu`, with the reason).

Odometry (`Odometry`: the estimate, its 6x6 pose and twist covariances in the ROS layout, row-
major over x, y, z, rot x, rot y, rot z, and whether it is usable). Covariance encoding:
- the (x, y, yaw) and (v_x, v_y, yaw rate) blocks are the filter's own; the axes a planar
  filter does not estimate (z, roll, pitch and their rates) get UNESTIMATED_VARIANCE (1e6);
- no estimate (before the first pose, after a reset): pose and twist zero, every diagonal entry
  UNESTIMATED_VARIANCE;
- lost (no fused pose for `pose_lost_after` s): the pose block's diagonal is
  UNESTIMATED_VARIANCE (its off-diagonal entries 0); the twist block stays the filter's;
- speed not converged (std of v_x above `max_velocity_std`): the filter's own variance says so.
So a consumer that compares the standard deviations with its limits (the controller's
`max_odom_position_std`, `max_odom_velocity_std`) refuses every unusable output.

Two ways of producing odometry:
- `timer_odometry(now)` (free-running bridge, its 50 Hz timer): None, with the reason in
  `withheld`, when there is no estimate, the filter is lost, no IMU sample was received for
  `imu_timeout` s (of `now`), or the v_x standard deviation is above `max_velocity_std`; else
  the estimate at the filter's time (the newest input's stamp, no extrapolation).
- `odometry(stamp)` (lockstep: one output after every IMU sample, stamped with it): always an
  output, unusable ones marked by their covariance as above.

Time jumps. When `now` goes back (a restarted simulator clock, a looped bag), the IMU receipt
history is cleared; the filter resets itself when its input stamps jump back (PoseImuFilter).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

from vmpc_ros.estimation.pose_imu_filter import (
    IVX,
    Estimate,
    FilterConfig,
    FilterStatus,
    ImuInput,
    ImuOutcome,
    PoseImuFilter,
    PoseInput,
    PoseOutcome,
)

UNESTIMATED_VARIANCE = 1e6  # covariance diagonal of the axes (or blocks) without an estimate
POSE_AXES = (0, 1, 5)       # x, y, rot z in a 6x6 ROS covariance
# inputs stamped further ahead of the consumer's clock than this are refused (a sender on another
# clock, e.g. wall-clock stamps under use_sim_time): the filter would integrate up to them
FUTURE_TOLERANCE = 0.5  # s


class Level(IntEnum):
    """Diagnostic levels (the values of diagnostic_msgs/DiagnosticStatus)."""
    OK = 0
    WARN = 1
    ERROR = 2


@dataclass(frozen=True)
class GatingConfig:
    imu_timeout: float = 0.2       # s without an IMU sample (consumer clock): no timer odometry
    max_velocity_std: float = 0.5  # m/s: timer odometry withheld while the v_x std is above
    min_imu_rate: float = 50.0     # Hz: a lower IMU receive rate is a WARN


@dataclass(frozen=True, eq=False)
class Odometry:
    stamp: float                 # s
    estimate: Estimate | None    # None: no estimate yet (pose and twist zero)
    pose_covariance: np.ndarray  # (6, 6), ROS layout
    twist_covariance: np.ndarray  # (6, 6)
    usable: bool                 # the timer rules would publish it
    reason: str                  # why not usable ("" when usable)

    @property
    def x(self) -> float:
        return 0.0 if self.estimate is None else self.estimate.x

    @property
    def y(self) -> float:
        return 0.0 if self.estimate is None else self.estimate.y

    @property
    def yaw(self) -> float:
        return 0.0 if self.estimate is None else self.estimate.yaw

    @property
    def v_x(self) -> float:
        return 0.0 if self.estimate is None else self.estimate.v_x

    @property
    def v_y(self) -> float:
        return 0.0 if self.estimate is None else self.estimate.v_y

    @property
    def yaw_rate(self) -> float:
        return 0.0 if self.estimate is None else self.estimate.yaw_rate


@dataclass(frozen=True)
class Diagnostics:
    level: Level
    message: str
    values: tuple[tuple[str, str], ...]  # (key, value) pairs, as diagnostic_msgs/KeyValue


_UNESTIMATED = np.diag(np.full(6, UNESTIMATED_VARIANCE))
_UNESTIMATED.flags.writeable = False
_BLOCK = np.ix_(POSE_AXES, POSE_AXES)


def ros_covariance(block: np.ndarray | None) -> np.ndarray:
    """6x6 ROS covariance with `block` on (x, y, rot z) or (v_x, v_y, yaw rate) and
    UNESTIMATED_VARIANCE on the other diagonal entries (None: all of them)."""
    c = _UNESTIMATED.copy()
    if block is not None:
        c[_BLOCK] = block
    return c


def gating_config(values: Mapping[str, Any]) -> GatingConfig:
    """The Localizer's output rules from localization_bridge's parameter values."""
    return GatingConfig(imu_timeout=float(values["imu_timeout"]),
                        max_velocity_std=float(values["max_velocity_std"]),
                        min_imu_rate=float(values["min_imu_rate"]))


def filter_config(values: Mapping[str, Any]) -> FilterConfig:
    """FilterConfig from localization_bridge's parameter values (ValueError with the reason if
    inconsistent)."""
    return FilterConfig(
        gyro_noise_density=float(values["gyro_noise_density"]),
        gyro_bias_random_walk=float(values["gyro_bias_random_walk"]),
        accel_noise_density=float(values["accel_noise_density"]),
        yaw_acceleration_density=float(values["yaw_acceleration_density"]),
        pose_position_std=float(values["pose_position_std"]),
        pose_yaw_std=float(values["pose_yaw_std"]),
        initial_velocity_std=float(values["initial_velocity_std"]),
        initial_yaw_rate_std=float(values["initial_yaw_rate_std"]),
        initial_gyro_bias_std=float(values["initial_gyro_bias_std"]),
        gate_chi2=float(values["pose_gate_chi2"]),
        reinit_after=int(values["reinit_after_rejections"]),
        history_window=float(values["history_window"]),
        dead_reckoning_after=float(values["pose_warn_after"]),
        lost_after=float(values["pose_lost_after"]),
    )


class Localizer:
    def __init__(self, config: FilterConfig = FilterConfig(),
                 gating: GatingConfig = GatingConfig()):
        self.filter = PoseImuFilter(config)
        self.gating = gating
        self.invalid_pose_count = 0
        self.invalid_imu_count = 0
        self.last_invalid = ""
        self._imu_received: deque[float] = deque()  # `now` of the receipts, last 1 s
        self._last_imu_receipt: float | None = None
        self.pose_latency = math.nan              # s, now - stamp of the last accepted pose
        self.odom_published = 0
        self.withheld = ""                        # why the last timer odometry was withheld

    def reconfigure(self, config: FilterConfig, gating: GatingConfig) -> None:
        self.filter.reconfigure(config)
        self.gating = gating

    # -- inputs ----------------------------------------------------------------------------------

    def invalid_pose(self, reason: str) -> None:
        self.invalid_pose_count += 1
        self.last_invalid = reason

    def invalid_imu(self, reason: str) -> None:
        self.invalid_imu_count += 1
        self.last_invalid = reason

    def add_pose(self, pose: PoseInput, now: float) -> PoseOutcome | None:
        """Fuse a pose received at `now`; None if it is refused (stamped in the future)."""
        if pose.time > now + FUTURE_TOLERANCE:
            self.invalid_pose(f"pose stamped {pose.time - now:.3f} s in the future "
                              "(another clock?)")
            return None
        outcome = self.filter.add_pose(pose)
        if outcome.accepted:
            self.pose_latency = now - pose.time
        return outcome

    def add_imu(self, imu: ImuInput, now: float) -> ImuOutcome | None:
        """Fuse an IMU sample received at `now`; None if it is refused (stamped in the future)."""
        if imu.time > now + FUTURE_TOLERANCE:
            self.invalid_imu(f"IMU stamped {imu.time - now:.3f} s in the future "
                             "(another clock?)")
            return None
        outcome = self.filter.add_imu(imu)
        received = self._imu_received
        if received and now < received[-1]:
            received.clear()  # the clock jumped back (sim time restarted)
        self._last_imu_receipt = now
        received.append(now)
        while received and received[0] < now - 1.0:
            received.popleft()
        return outcome

    # -- outputs ---------------------------------------------------------------------------------

    def imu_age(self, now: float) -> float:
        return math.inf if self._last_imu_receipt is None else now - self._last_imu_receipt

    def imu_rate(self, now: float) -> float:
        times = [t for t in self._imu_received if t >= now - 1.0]
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def _unusable(self, estimate: Estimate | None, imu_age: float = 0.0) -> str:
        """Why the estimate is not usable ("" if it is); `imu_age` only for the timer."""
        if estimate is None:
            return "no pose yet"
        if estimate.status is FilterStatus.LOST:
            return f"lost: no pose for {estimate.time_since_pose:.2f} s"
        if imu_age > self.gating.imu_timeout:
            return f"no IMU for {imu_age:.2f} s"
        v_std = math.sqrt(max(float(estimate.covariance[IVX, IVX]), 0.0))
        if v_std > self.gating.max_velocity_std:
            return f"speed not converged: std {v_std:.2f} m/s"
        return ""

    def timer_odometry(self, now: float) -> Odometry | None:
        """The timer's odometry at `now`, or None (reason in `withheld`); module docstring."""
        estimate = self.filter.estimate()
        self.withheld = self._unusable(estimate, self.imu_age(now))
        if self.withheld:
            return None
        self.odom_published += 1
        return self._output(estimate.time, estimate, "")

    def odometry(self, stamp: float) -> Odometry:
        """The output after an IMU sample (lockstep): always one, stamped `stamp`; an unusable
        estimate is marked by its covariance (module docstring)."""
        estimate = self.filter.estimate()
        self.odom_published += 1
        return self._output(stamp, estimate, self._unusable(estimate))

    @staticmethod
    def _output(stamp: float, estimate: Estimate | None, reason: str) -> Odometry:
        if estimate is None:
            return Odometry(stamp, None, _UNESTIMATED, _UNESTIMATED, False, reason)
        if estimate.status is FilterStatus.LOST:
            pose = ros_covariance(np.diag(np.full(3, UNESTIMATED_VARIANCE)))
        else:
            pose = ros_covariance(estimate.covariance[:3, :3])
        twist = ros_covariance(estimate.covariance[3:6, 3:6])
        return Odometry(stamp, estimate, pose, twist, not reason, reason)

    def diagnostics(self, now: float) -> Diagnostics:
        """The filter's status at `now`: level, message and the counters as (key, value)."""
        estimate = self.filter.estimate()
        status = FilterStatus.UNINITIALIZED if estimate is None else estimate.status
        imu_age, imu_rate = self.imu_age(now), self.imu_rate(now)
        filt = self.filter
        c = filt.counters
        errors, warnings = [], []
        if imu_age > self.gating.imu_timeout:
            errors.append("no IMU" if math.isinf(imu_age) else f"no IMU for {imu_age:.2f} s")
        if status is FilterStatus.LOST:
            errors.append(f"lost: no pose for {estimate.time_since_pose:.2f} s, odom stopped")
        elif status is FilterStatus.DEAD_RECKONING:
            warnings.append(f"dead reckoning: no pose for {estimate.time_since_pose:.2f} s")
        elif status is FilterStatus.UNINITIALIZED:
            warnings.append("waiting for the first pose")
        if math.isfinite(imu_age) and imu_rate < self.gating.min_imu_rate:
            warnings.append(f"IMU rate {imu_rate:.1f} Hz")
        if filt.consecutive_rejections:
            warnings.append(f"{filt.consecutive_rejections} poses rejected in a row")
        if errors:
            level, message = Level.ERROR, "; ".join(errors + warnings)
        elif warnings:
            level, message = Level.WARN, "; ".join(warnings)
        else:
            level, message = Level.OK, "tracking"

        def f(v: float, digits: int = 4) -> str:
            return f"{v:.{digits}f}" if math.isfinite(v) else str(v)

        values = [
            ("filter_status", status.value),
            ("odom_published", str(self.odom_published)),
            ("odom_withheld", self.withheld),
            ("poses_received", str(c.poses_received + self.invalid_pose_count)),
            ("poses_fused", str(c.poses_fused)),
            ("poses_late", str(c.poses_late)),
            ("poses_out_of_order", str(c.poses_out_of_order)),
            ("poses_rejected", str(c.poses_rejected)),
            ("consecutive_rejections", str(filt.consecutive_rejections)),
            ("reinitializations", str(c.reinitializations)),
            ("poses_dropped", str(c.poses_dropped)),
            ("poses_invalid", str(c.poses_invalid + self.invalid_pose_count)),
            ("pose_covariance_defaults", str(c.pose_covariance_defaults)),
            ("imu_received", str(c.imu_received + self.invalid_imu_count)),
            ("imu_dropped", str(c.imu_dropped)),
            ("imu_invalid", str(c.imu_invalid + self.invalid_imu_count)),
            ("imu_rate_hz", f(imu_rate, 1)),
            ("imu_age_s", f(imu_age)),
            ("time_since_pose_s", f(estimate.time_since_pose) if estimate else "nan"),
            ("pose_latency_s", f(self.pose_latency)),
            ("replayed_events", str(c.replayed_events)),
            ("resets", str(c.resets)),
            ("last_invalid", self.last_invalid),
        ]
        if estimate is not None:
            values += [("std_x_m", f(estimate.std("x"))), ("std_y_m", f(estimate.std("y"))),
                       ("std_yaw_rad", f(estimate.std("yaw"), 5)),
                       ("std_v_x_m_s", f(estimate.std("v_x"))),
                       ("std_v_y_m_s", f(estimate.std("v_y"))),
                       ("gyro_bias_rad_s", f(estimate.gyro_bias, 5))]
        return Diagnostics(level, message, tuple(values))
