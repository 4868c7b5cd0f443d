"""localization_bridge: lidar pose + IMU -> odometry (thin adapter around PoseImuFilter).

Subscriptions (vmpc_ros.ros.interfaces):
- `lidar_pose` (geometry_msgs/PoseWithCovarianceStamped, QOS_DEFAULT): the localizer's pose in
  `map_frame`, stamped at measurement time (it arrives late; the filter fuses it at its stamp).
  Its covariance's (x, y, yaw) block is the measurement noise when `use_pose_covariance` is true
  and the block is finite and positive definite, else `pose_position_std` / `pose_yaw_std`.
- `imu` (sensor_msgs/Imu, QOS_IMU): angular_velocity.z (yaw rate, with bias) and
  linear_acceleration.x / .y (body frame at the centre of mass = base_link; gravity on z is
  ignored). The IMU's frame_id and covariances are not used (see the noise densities below).

Publications:
- `odom` (nav_msgs/Odometry, QOS_DEFAULT) at `odom_rate` from a timer on the node clock (sim
  time with use_sim_time:=true): header.stamp = the filter's time (stamp of the newest input
  fused; no extrapolation to "now"), header.frame_id = `map_frame`, child_frame_id =
  `base_frame`; pose = (x, y, 0) and the yaw quaternion; twist in `base_frame`: linear.x = v_x,
  linear.y = v_y, angular.z = yaw rate. Covariances (row-major 6x6 over x, y, z, rot x, rot y,
  rot z) hold the filter's (x, y, yaw) and (v_x, v_y, yaw rate) blocks; the axes a planar filter
  does not estimate (z, roll, pitch and their rates) get UNESTIMATED_VARIANCE.
- `diagnostics` (diagnostic_msgs/DiagnosticArray) every `diagnostics_period`: one status
  `localization_bridge: filter` with the filter status, the pose counts (received, fused,
  late, out of order, rejected, re-initializations, dropped, invalid), IMU counts and rate,
  time since the last fused pose, the last pose latency, standard deviations and the bias,
  and the number of resets (the filter starts over when its input stamps jump back in time,
  e.g. a restarted simulator clock).

Dropouts (chosen policy): no fused pose for `pose_warn_after` s (filter time) -> WARN, odom
still published from IMU prediction with its growing covariance; for `pose_lost_after` s ->
ERROR and odom is no longer published (a consumer that ignores covariances must not drive on
dead reckoning; the controller stops on stale odom). The next valid pose re-initializes the
filter and publishing resumes. No IMU message for `imu_timeout` s (node clock) -> ERROR and no
odom either (the filter cannot predict). Before the first pose: WARN, no odom. After a
(re-)initialization the velocity starts at 0 with `initial_velocity_std`: odom is withheld
until the v_x standard deviation is below `max_velocity_std` (about two poses), so that no
consumer takes a moving vehicle's speed for 0 (the controller takes over at the first
odometry's speed).

Bad messages (non-finite numbers, a zero or non-finite quaternion, a pose in another frame) are
counted as invalid and skipped; the reason of the last one is in the diagnostics. Nothing is
logged per message.

Parameters: `PARAMS` below (units and ranges; config/localization_bridge.yaml documents them).
Rates, frames and the diagnostics period are read-only; noise, gating and timeouts can be
re-tuned on the running node (they apply to new inputs; an inconsistent set is rejected).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu

from vmpc_ros.estimation.pose_imu_filter import (CHI2_3DOF_999, IVX, Estimate, FilterConfig,
                                                 FilterStatus, ImuInput, PoseImuFilter,
                                                 PoseInput)
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import Param, declare_all, validator

UNESTIMATED_VARIANCE = 1e6  # covariance diagonal of the axes a planar filter does not estimate
_POSE_AXES = (0, 1, 5)      # x, y, rot z in a 6x6 ROS covariance

PARAMS = (
    # -- read-only ----------------------------------------------------------------------------
    Param("odom_rate", 50.0, "rate of odom (timer on the node clock)", "Hz", 50.0, 200.0,
          read_only=True),
    Param("map_frame", ifc.MAP_FRAME, "frame of the poses in and out (header.frame_id)",
          read_only=True),
    Param("base_frame", ifc.BASE_FRAME, "body frame of the twist (child_frame_id)",
          read_only=True),
    Param("diagnostics_period", 1.0, "period of the diagnostics status (node clock)", "s",
          0.05, 60.0, read_only=True),
    # -- filter (live) ------------------------------------------------------------------------
    Param("history_window", 1.0, "inputs older than this (behind the newest) are dropped; a "
          "late or out-of-order input within it is fused at its stamp", "s", 0.1, 10.0),
    Param("pose_gate_chi2", CHI2_3DOF_999, "Mahalanobis gate on the pose innovation (chi-square, "
          "3 DOF; 16.27 = 99.9 %)", "1", 1.0, 1000.0),
    Param("reinit_after_rejections", 5, "this many consecutive gate rejections re-initialize "
          "the filter to the last of them (1 = never reject)", "poses", 1, 100),
    Param("use_pose_covariance", True, "use the pose message's (x, y, yaw) covariance when it is "
          "finite and positive definite"),
    Param("pose_position_std", 0.05, "pose x/y noise when the message has no usable covariance",
          "m", 1e-4, 10.0),
    Param("pose_yaw_std", 0.01, "pose yaw noise when the message has no usable covariance",
          "rad", 1e-5, 1.0),
    Param("gyro_noise_density", 0.001, "white noise density of the yaw rate (per-sample std = "
          "density / sqrt(sample interval))", "rad/s/sqrt(Hz)", 1e-6, 1.0),
    Param("gyro_bias_random_walk", 1e-4, "random-walk density of the gyro bias",
          "rad/s^2/sqrt(Hz)", 0.0, 0.1),
    Param("accel_noise_density", 0.01, "white noise density of the body accelerations a_x, a_y "
          "(include vibration, lever arm and tilt errors)", "m/s^2/sqrt(Hz)", 1e-5, 10.0),
    Param("yaw_acceleration_density", 0.5, "process noise of the yaw rate state (yaw "
          "acceleration)", "rad/s^2/sqrt(Hz)", 1e-4, 100.0),
    Param("initial_velocity_std", 15.0, "std of v_x, v_y at the first pose (they start at 0)",
          "m/s", 0.01, 100.0),
    Param("initial_yaw_rate_std", 1.0, "std of the yaw rate at the first pose", "rad/s",
          1e-3, 10.0),
    Param("initial_gyro_bias_std", 0.02, "std of the gyro bias at the first pose", "rad/s",
          1e-5, 1.0),
    Param("pose_warn_after", 0.5, "no fused pose for this long (filter time): WARN, odom from "
          "IMU prediction", "s", 0.05, 60.0),
    Param("pose_lost_after", 2.0, "no fused pose for this long: ERROR, odom stops until a pose "
          "re-initializes the filter", "s", 0.1, 600.0),
    Param("imu_timeout", 0.2, "no IMU message for this long (node clock): ERROR, odom stops",
          "s", 0.01, 10.0),
    Param("min_imu_rate", 50.0, "IMU receive rate below this: WARN", "Hz", 0.0, 10000.0),
    Param("max_velocity_std", 0.5, "odom is withheld until the std of v_x is below this (after "
          "a (re-)initialization)", "m/s", 0.01, 100.0),
)


def filter_config(values: dict[str, Any]) -> FilterConfig:
    """FilterConfig from the parameters (ValueError with the reason if inconsistent)."""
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


# -- conversions (no node state) ----------------------------------------------------------------

def pose_input_from_msg(msg: PoseWithCovarianceStamped, map_frame: str,
                        use_covariance: bool) -> PoseInput:
    """The filter input of a pose message; ifc.MessageError with the reason if unusable."""
    if msg.header.frame_id != map_frame:
        raise ifc.MessageError(f"pose frame {msg.header.frame_id!r} is not {map_frame!r}")
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    quat = (q.x, q.y, q.z, q.w)
    norm = math.sqrt(sum(c * c for c in quat))
    if not math.isfinite(norm) or norm < 1e-6:
        raise ifc.MessageError(f"pose quaternion {quat} is zero or not finite")
    x, y, w, z = q.x / norm, q.y / norm, q.w / norm, q.z / norm
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    if not (math.isfinite(p.x) and math.isfinite(p.y)):
        raise ifc.MessageError(f"pose position ({p.x}, {p.y}) is not finite")
    cov = None
    if use_covariance:
        c = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        cov = c[np.ix_(_POSE_AXES, _POSE_AXES)]
    return PoseInput(ifc.stamp_to_seconds(msg.header.stamp), float(p.x), float(p.y), yaw, cov)


def imu_input_from_msg(msg: Imu) -> ImuInput:
    w, a = msg.angular_velocity.z, msg.linear_acceleration
    values = (w, a.x, a.y)
    if not all(math.isfinite(v) for v in values):
        raise ifc.MessageError(f"IMU yaw rate / accelerations {values} not finite")
    return ImuInput(ifc.stamp_to_seconds(msg.header.stamp), float(w), float(a.x), float(a.y))


def odom_from_estimate(e: Estimate, map_frame: str, base_frame: str) -> Odometry:
    msg = Odometry()
    msg.header.stamp = ifc.seconds_to_stamp(e.time)
    msg.header.frame_id = map_frame
    msg.child_frame_id = base_frame
    msg.pose.pose.position.x, msg.pose.pose.position.y = e.x, e.y
    msg.pose.pose.orientation = ifc.yaw_to_quaternion(e.yaw)
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = e.v_x, e.v_y
    msg.twist.twist.angular.z = e.yaw_rate
    msg.pose.covariance = _ros_covariance(e.covariance[:3, :3])
    msg.twist.covariance = _ros_covariance(e.covariance[3:6, 3:6])
    return msg


def _ros_covariance(block: np.ndarray) -> np.ndarray:
    c = np.diag(np.full(6, UNESTIMATED_VARIANCE))
    c[np.ix_(_POSE_AXES, _POSE_AXES)] = block
    return c.reshape(36)


# -- node ---------------------------------------------------------------------------------------

# inputs stamped further ahead of this node's clock than this are refused (a sender on another
# clock, e.g. wall-clock stamps under use_sim_time): the filter would integrate up to them
FUTURE_TOLERANCE = 0.5  # s


class LocalizationBridge(Node):
    def __init__(self):
        super().__init__("localization_bridge")
        self._values: dict[str, Any] = declare_all(self, PARAMS)
        self._filter = PoseImuFilter(filter_config(self._values))
        self._map_frame = str(self._values["map_frame"])
        self._base_frame = str(self._values["base_frame"])
        self._pub_odom = self.create_publisher(Odometry, ifc.TOPIC_ODOM, ifc.QOS_DEFAULT)
        self._pub_diag = self.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                               ifc.QOS_DEFAULT)
        self.create_subscription(PoseWithCovarianceStamped, ifc.TOPIC_LIDAR_POSE, self._on_pose,
                                 ifc.QOS_DEFAULT)
        self.create_subscription(Imu, ifc.TOPIC_IMU, self._on_imu, ifc.QOS_IMU)
        self._invalid_poses = 0
        self._invalid_imu = 0
        self._last_invalid = ""
        self._imu_received: deque[float] = deque()  # node-clock receipt times, last 1 s
        self._last_imu_receipt: float | None = None
        self._pose_latency = math.nan
        self._odom_published = 0
        self._odom_withheld = ""
        self.create_timer(1.0 / float(self._values["odom_rate"]), self._on_odom_timer)
        self.create_timer(float(self._values["diagnostics_period"]), self._on_diag_timer)
        self.add_on_set_parameters_callback(validator(PARAMS, self._apply))

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _apply(self, changes: dict[str, Any]) -> str | None:
        merged = {**self._values, **changes}
        try:
            config = filter_config(merged)
        except ValueError as exc:
            return str(exc)
        self._values = merged
        self._filter.reconfigure(config)
        return None

    # -- inputs ----------------------------------------------------------------------------------

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose = pose_input_from_msg(msg, self._map_frame,
                                       bool(self._values["use_pose_covariance"]))
        except (ifc.MessageError, ValueError) as exc:
            self._invalid_poses += 1
            self._last_invalid = str(exc)
            return
        if pose.time > self._now() + FUTURE_TOLERANCE:
            self._invalid_poses += 1
            self._last_invalid = (f"pose stamped {pose.time - self._now():.3f} s in the future "
                                  "(another clock?)")
            return
        outcome = self._filter.add_pose(pose)
        if outcome.accepted:
            self._pose_latency = self._now() - pose.time

    def _on_imu(self, msg: Imu) -> None:
        now = self._now()
        try:
            imu = imu_input_from_msg(msg)
        except (ifc.MessageError, ValueError) as exc:
            self._invalid_imu += 1
            self._last_invalid = str(exc)
            return
        if imu.time > now + FUTURE_TOLERANCE:
            self._invalid_imu += 1
            self._last_invalid = (f"IMU stamped {imu.time - now:.3f} s in the future "
                                  "(another clock?)")
            return
        self._filter.add_imu(imu)
        if self._imu_received and now < self._imu_received[-1]:
            self._imu_received.clear()  # the node clock jumped back (sim time restarted)
        self._last_imu_receipt = now
        self._imu_received.append(now)
        while self._imu_received and self._imu_received[0] < now - 1.0:
            self._imu_received.popleft()

    # -- outputs ---------------------------------------------------------------------------------

    def _imu_age(self, now: float) -> float:
        return math.inf if self._last_imu_receipt is None else now - self._last_imu_receipt

    def _imu_rate(self, now: float) -> float:
        times = [t for t in self._imu_received if t >= now - 1.0]
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def _on_odom_timer(self) -> None:
        estimate = self._filter.estimate()
        now = self._now()
        if estimate is None:
            self._odom_withheld = "no pose yet"
        elif estimate.status is FilterStatus.LOST:
            self._odom_withheld = f"lost: no pose for {estimate.time_since_pose:.2f} s"
        elif self._imu_age(now) > self._values["imu_timeout"]:
            self._odom_withheld = f"no IMU for {self._imu_age(now):.2f} s"
        elif math.sqrt(estimate.covariance[IVX, IVX]) > self._values["max_velocity_std"]:
            self._odom_withheld = (f"speed not converged: std "
                                   f"{math.sqrt(estimate.covariance[IVX, IVX]):.2f} m/s")
        else:
            self._odom_withheld = ""
            self._pub_odom.publish(odom_from_estimate(estimate, self._map_frame,
                                                      self._base_frame))
            self._odom_published += 1

    def _on_diag_timer(self) -> None:
        now = self._now()
        estimate = self._filter.estimate()
        status = FilterStatus.UNINITIALIZED if estimate is None else estimate.status
        imu_age, imu_rate = self._imu_age(now), self._imu_rate(now)
        c = self._filter.counters
        problems_error, problems_warn = [], []
        if imu_age > self._values["imu_timeout"]:
            problems_error.append("no IMU" if math.isinf(imu_age) else
                                  f"no IMU for {imu_age:.2f} s")
        if status is FilterStatus.LOST:
            problems_error.append(f"lost: no pose for {estimate.time_since_pose:.2f} s, "
                                  "odom stopped")
        elif status is FilterStatus.DEAD_RECKONING:
            problems_warn.append(f"dead reckoning: no pose for {estimate.time_since_pose:.2f} s")
        elif status is FilterStatus.UNINITIALIZED:
            problems_warn.append("waiting for the first pose")
        if math.isfinite(imu_age) and imu_rate < self._values["min_imu_rate"]:
            problems_warn.append(f"IMU rate {imu_rate:.1f} Hz")
        if self._filter.consecutive_rejections:
            problems_warn.append(f"{self._filter.consecutive_rejections} poses rejected in a row")
        if problems_error:
            level, message = DiagnosticStatus.ERROR, "; ".join(problems_error + problems_warn)
        elif problems_warn:
            level, message = DiagnosticStatus.WARN, "; ".join(problems_warn)
        else:
            level, message = DiagnosticStatus.OK, "tracking"

        def f(v: float, digits: int = 4) -> str:
            return f"{v:.{digits}f}" if math.isfinite(v) else str(v)

        values = [
            ("filter_status", status.value),
            ("odom_published", str(self._odom_published)),
            ("odom_withheld", self._odom_withheld),
            ("poses_received", str(c.poses_received + self._invalid_poses)),
            ("poses_fused", str(c.poses_fused)),
            ("poses_late", str(c.poses_late)),
            ("poses_out_of_order", str(c.poses_out_of_order)),
            ("poses_rejected", str(c.poses_rejected)),
            ("consecutive_rejections", str(self._filter.consecutive_rejections)),
            ("reinitializations", str(c.reinitializations)),
            ("poses_dropped", str(c.poses_dropped)),
            ("poses_invalid", str(c.poses_invalid + self._invalid_poses)),
            ("pose_covariance_defaults", str(c.pose_covariance_defaults)),
            ("imu_received", str(c.imu_received + self._invalid_imu)),
            ("imu_dropped", str(c.imu_dropped)),
            ("imu_invalid", str(c.imu_invalid + self._invalid_imu)),
            ("imu_rate_hz", f(imu_rate, 1)),
            ("imu_age_s", f(imu_age)),
            ("time_since_pose_s", f(estimate.time_since_pose) if estimate else "nan"),
            ("pose_latency_s", f(self._pose_latency)),
            ("replayed_events", str(c.replayed_events)),
            ("resets", str(c.resets)),
            ("last_invalid", self._last_invalid),
        ]
        if estimate is not None:
            values += [("std_x_m", f(estimate.std("x"))), ("std_y_m", f(estimate.std("y"))),
                       ("std_yaw_rad", f(estimate.std("yaw"), 5)),
                       ("std_v_x_m_s", f(estimate.std("v_x"))),
                       ("std_v_y_m_s", f(estimate.std("v_y"))),
                       ("gyro_bias_rad_s", f(estimate.gyro_bias, 5))]
        st = DiagnosticStatus(level=level, name=f"{self.get_name()}: filter", message=message,
                              hardware_id="")
        st.values = [KeyValue(key=k, value=v) for k, v in values]
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self._pub_diag.publish(arr)


def main(args=None):
    return run(LocalizationBridge, args, name="localization_bridge")


if __name__ == "__main__":
    main()
