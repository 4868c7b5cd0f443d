"""localization_bridge: lidar pose + IMU -> odometry (thin adapter around the Localizer).

The filter, its dropout rules, the odometry output and its covariance encoding, and the
diagnostics are vmpc_ros.estimation.localizer's (`Localizer` around `PoseImuFilter`), shared with
the in-process closed loop of `vmpc-eval --sensing realistic`; this node converts messages.

Subscriptions (vmpc_ros.ros.interfaces):
- `lidar_pose` (geometry_msgs/PoseWithCovarianceStamped, QOS_DEFAULT): the localizer's pose in
  `map_frame`, stamped at measurement time (it arrives late; the filter fuses it at its stamp).
  Its covariance's (x, y, yaw) block is the measurement noise when `use_pose_covariance` is true
  and the block is finite and positive definite, else `pose_position_std` / `pose_yaw_std`.
- `imu` (sensor_msgs/Imu, QOS_IMU): angular_velocity.z (yaw rate, with bias) and
  linear_acceleration.x / .y (body frame at the centre of mass = base_link; gravity on z is
  ignored). The IMU's frame_id and covariances are not used (see the noise densities below).

Publications:
- `odom` (nav_msgs/Odometry, QOS_DEFAULT): header.frame_id = `map_frame`, child_frame_id =
  `base_frame`; pose = (x, y, 0) and the yaw quaternion; twist in `base_frame`: linear.x = v_x,
  linear.y = v_y, angular.z = yaw rate. Covariances (row-major 6x6 over x, y, z, rot x, rot y,
  rot z) hold the filter's (x, y, yaw) and (v_x, v_y, yaw rate) blocks; the axes a planar filter
  does not estimate (z, roll, pitch and their rates) get UNESTIMATED_VARIANCE (1e6).
  When, by `odom_trigger`:
  - `timer` (the real vehicle): at `odom_rate` from a timer on the node clock (sim time with
    use_sim_time:=true), stamped with the filter's time (stamp of the newest input fused; no
    extrapolation to "now"), withheld while the estimate is unusable (dropouts below).
  - `imu` (the lockstep simulation): one odom after every IMU message, stamped with that
    message's stamp, always: before the first pose (pose and twist 0, every variance
    UNESTIMATED_VARIANCE), while the speed has not converged (the filter's own v_x variance,
    above max_velocity_std^2) and when lost (the pose block's variances UNESTIMATED_VARIANCE):
    the consumer decides (the controller's max_odom_position_std / max_odom_velocity_std).
    Order within a simulation step: the simulator publishes the poses released at t_n, then
    the IMU sample of t_n; the odom of that sample must include those poses. The executor
    takes ready subscriptions in creation order and a pose may still be waiting in its queue
    when the IMU callback runs, so the IMU callback first takes every pose already delivered
    to the pose subscription and fuses it: the result does not depend on which subscription
    the executor serves first (test/test_localization.py forces the IMU first).
- `diagnostics` (diagnostic_msgs/DiagnosticArray) every `diagnostics_period`: one status
  `localization_bridge: filter` with the filter status, the pose counts (received, fused,
  late, out of order, rejected, re-initializations, dropped, invalid), IMU counts and rate,
  time since the last fused pose, the last pose latency, standard deviations and the bias,
  and the number of resets (the filter starts over when its input stamps jump back in time,
  e.g. a restarted simulator clock).

Dropouts (chosen policy, `odom_trigger: timer`): no fused pose for `pose_warn_after` s (filter
time) -> WARN, odom still published from IMU prediction with its growing covariance; for
`pose_lost_after` s -> ERROR and odom is no longer published (a consumer that ignores
covariances must not drive on dead reckoning; the controller stops on stale odom). The next
valid pose re-initializes the filter and publishing resumes. No IMU message for `imu_timeout` s
(node clock) -> ERROR and no odom either (the filter cannot predict). Before the first pose:
WARN, no odom. After a (re-)initialization the velocity starts at 0 with
`initial_velocity_std`: odom is withheld until the v_x standard deviation is below
`max_velocity_std` (about two poses), so that no consumer takes a moving vehicle's speed for 0
(the controller takes over at the first odometry's speed).

Bad messages (non-finite numbers, a zero or non-finite quaternion, a pose in another frame) are
counted as invalid and skipped; the reason of the last one is in the diagnostics. Nothing is
logged per message.

Parameters: `PARAMS` below (units and ranges; config/localization_bridge.yaml documents them).
The trigger, rates, frames and the diagnostics period are read-only; noise, gating and timeouts
can be re-tuned on the running node (they apply to new inputs; an inconsistent set is rejected).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu

from vmpc_ros.conventions import normalized_quaternion, yaw_of_quaternion
from vmpc_ros.core.params import ParamSpec
from vmpc_ros.estimation.localizer import (
    POSE_AXES,
    Localizer,
    Odometry as LocalizerOdometry,
    filter_config,
    gating_config,
)
from vmpc_ros.estimation.pose_imu_filter import CHI2_3DOF_999, ImuInput, PoseInput
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import declare_all, handle_changes
from vmpc_ros.ros.realtime import Scheduling, thread_priority_spec

ODOM_TRIGGERS = ("timer", "imu")

PARAMS = (
    # -- read-only ----------------------------------------------------------------------------
    ParamSpec("odom_trigger", "timer", "when odom is published: timer = at odom_rate, withheld "
              "while the estimate is unusable (the real vehicle); imu = one odom after every IMU "
              "message, stamped with it, always (an unusable one marked by its covariance: the "
              "lockstep simulation)", read_only=True),
    ParamSpec("odom_rate", 50.0, "rate of odom (timer on the node clock; odom_trigger timer)", "Hz",
              50.0, 200.0, read_only=True),
    thread_priority_spec("the executor's, which fuses the IMU and lidar poses and publishes "
                         "odom, and the DDS threads that receive them"),
    ParamSpec("map_frame", ifc.MAP_FRAME, "frame of the poses in and out (header.frame_id)",
              read_only=True),
    ParamSpec("base_frame", ifc.BASE_FRAME, "body frame of the twist (child_frame_id)",
              read_only=True),
    ParamSpec("diagnostics_period", 1.0, "period of the diagnostics status (node clock)", "s",
              0.05, 60.0, read_only=True),
    # -- filter (live) ------------------------------------------------------------------------
    ParamSpec("history_window", 1.0, "inputs older than this (behind the newest) are dropped; a "
              "late or out-of-order input within it is fused at its stamp", "s", 0.1, 10.0),
    ParamSpec("pose_gate_chi2", CHI2_3DOF_999, "Mahalanobis gate on the pose innovation "
              "(chi-square, 3 DOF; 16.27 = 99.9 %)", "1", 1.0, 1000.0),
    ParamSpec("reinit_after_rejections", 5, "this many consecutive gate rejections re-initialize "
              "the filter to the last of them (1 = never reject)", "poses", 1, 100),
    ParamSpec("use_pose_covariance", True, "use the pose message's (x, y, yaw) covariance when it "
              "is finite and positive definite"),
    ParamSpec("pose_position_std", 0.05, "pose x/y noise when the message has no usable covariance",
              "m", 1e-4, 10.0),
    ParamSpec("pose_yaw_std", 0.01, "pose yaw noise when the message has no usable covariance",
              "rad", 1e-5, 1.0),
    ParamSpec("gyro_noise_density", 0.001, "white noise density of the yaw rate (per-sample std = "
              "density / sqrt(sample interval))", "rad/s/sqrt(Hz)", 1e-6, 1.0),
    ParamSpec("gyro_bias_random_walk", 1e-4, "random-walk density of the gyro bias",
              "rad/s^2/sqrt(Hz)", 0.0, 0.1),
    ParamSpec("accel_noise_density", 0.01, "white noise density of the body accelerations a_x, a_y "
              "(include vibration, lever arm and tilt errors)", "m/s^2/sqrt(Hz)", 1e-5, 10.0),
    ParamSpec("yaw_acceleration_density", 0.5, "process noise of the yaw rate state (yaw "
              "acceleration)", "rad/s^2/sqrt(Hz)", 1e-4, 100.0),
    ParamSpec("initial_velocity_std", 15.0, "std of v_x, v_y at the first pose (they start at 0)",
              "m/s", 0.01, 100.0),
    ParamSpec("initial_yaw_rate_std", 1.0, "std of the yaw rate at the first pose", "rad/s",
              1e-3, 10.0),
    ParamSpec("initial_gyro_bias_std", 0.02, "std of the gyro bias at the first pose", "rad/s",
              1e-5, 1.0),
    ParamSpec("pose_warn_after", 0.5, "no fused pose for this long (filter time): WARN, odom from "
              "IMU prediction", "s", 0.05, 60.0),
    ParamSpec("pose_lost_after", 2.0, "no fused pose for this long: ERROR, odom stops until a pose "
              "re-initializes the filter", "s", 0.1, 600.0),
    ParamSpec("imu_timeout", 0.2, "no IMU message for this long (node clock): ERROR, odom stops",
              "s", 0.01, 10.0),
    ParamSpec("min_imu_rate", 50.0, "IMU receive rate below this: WARN", "Hz", 0.0, 10000.0),
    ParamSpec("max_velocity_std", 0.5, "odom is withheld until the std of v_x is below this (after "
              "a (re-)initialization)", "m/s", 0.01, 100.0),
)


# -- conversions (no node state) ----------------------------------------------------------------

def pose_input_from_msg(msg: PoseWithCovarianceStamped, map_frame: str,
                        use_covariance: bool) -> PoseInput:
    """The filter input of a pose message; ifc.MessageError with the reason if unusable."""
    if msg.header.frame_id != map_frame:
        raise ifc.MessageError(f"pose frame {msg.header.frame_id!r} is not {map_frame!r}")
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    quat = (q.x, q.y, q.z, q.w)
    unit = normalized_quaternion(*quat)
    if unit is None:
        raise ifc.MessageError(f"pose quaternion {quat} is zero or not finite")
    yaw = yaw_of_quaternion(*unit)
    if not (math.isfinite(p.x) and math.isfinite(p.y)):
        raise ifc.MessageError(f"pose position ({p.x}, {p.y}) is not finite")
    cov = None
    if use_covariance:
        c = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        cov = c[np.ix_(POSE_AXES, POSE_AXES)]
    return PoseInput(ifc.stamp_to_seconds(msg.header.stamp), float(p.x), float(p.y), yaw, cov)


def imu_input_from_msg(msg: Imu) -> ImuInput:
    w, a = msg.angular_velocity.z, msg.linear_acceleration
    values = (w, a.x, a.y)
    if not all(math.isfinite(v) for v in values):
        raise ifc.MessageError(f"IMU yaw rate / accelerations {values} not finite")
    return ImuInput(ifc.stamp_to_seconds(msg.header.stamp), float(w), float(a.x), float(a.y))


def odom_msg(odom: LocalizerOdometry, map_frame: str, base_frame: str) -> Odometry:
    """nav_msgs/Odometry of a Localizer output (its covariance encoding: localizer.py)."""
    msg = Odometry()
    msg.header.stamp = ifc.seconds_to_stamp(odom.stamp)
    msg.header.frame_id = map_frame
    msg.child_frame_id = base_frame
    msg.pose.pose.position.x, msg.pose.pose.position.y = odom.x, odom.y
    msg.pose.pose.orientation = ifc.yaw_to_quaternion(odom.yaw)
    msg.twist.twist.linear.x, msg.twist.twist.linear.y = odom.v_x, odom.v_y
    msg.twist.twist.angular.z = odom.yaw_rate
    msg.pose.covariance = odom.pose_covariance.reshape(36)
    msg.twist.covariance = odom.twist_covariance.reshape(36)
    return msg


# -- node ---------------------------------------------------------------------------------------

class LocalizationBridge(Node):
    def __init__(self, **node_options):
        super().__init__("localization_bridge", **node_options)
        self._values: dict[str, Any] = declare_all(self, PARAMS)
        trigger = self._values["odom_trigger"]
        if trigger not in ODOM_TRIGGERS:
            raise ValueError(f"odom_trigger = {trigger!r} is not one of {', '.join(ODOM_TRIGGERS)}")
        self._on_imu_trigger = trigger == "imu"
        self._localizer = Localizer(filter_config(self._values), gating_config(self._values))
        self._map_frame = str(self._values["map_frame"])
        self._base_frame = str(self._values["base_frame"])
        self._pub_odom = self.create_publisher(Odometry, ifc.TOPIC_ODOM, ifc.QOS_DEFAULT)
        self._pub_diag = self.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                               ifc.QOS_DEFAULT)
        self._sub_pose = self.create_subscription(PoseWithCovarianceStamped,
                                                  ifc.TOPIC_LIDAR_POSE, self._on_pose,
                                                  ifc.QOS_DEFAULT)
        self.create_subscription(Imu, ifc.TOPIC_IMU, self._on_imu, ifc.QOS_IMU)
        if not self._on_imu_trigger:
            self.create_timer(1.0 / float(self._values["odom_rate"]), self._on_odom_timer)
        self.create_timer(float(self._values["diagnostics_period"]), self._on_diag_timer)
        handle_changes(self, PARAMS, self._check, self._apply)
        self.scheduling = Scheduling(0, 0)  # ros.main.run applies thread_priority

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _check(self, changes: dict[str, Any]) -> str | None:
        """The filter's own checks of the values together (on-set: nothing changes)."""
        try:
            filter_config({**self._values, **changes})
        except ValueError as exc:
            return str(exc)
        return None

    def _apply(self, changes: dict[str, Any]) -> None:
        """Reconfigure the filter with changes `_check` accepted (post-set)."""
        self._values = {**self._values, **changes}
        self._localizer.reconfigure(filter_config(self._values), gating_config(self._values))

    # -- inputs ----------------------------------------------------------------------------------

    def _on_pose(self, msg: PoseWithCovarianceStamped) -> None:
        try:
            pose = pose_input_from_msg(msg, self._map_frame,
                                       bool(self._values["use_pose_covariance"]))
        except (ifc.MessageError, ValueError) as exc:
            self._localizer.invalid_pose(str(exc))
            return
        self._localizer.add_pose(pose, self._now())

    def _take_waiting_poses(self) -> None:
        """Fuse every pose already delivered to the subscription (oldest first), whatever
        order the executor would take the two subscriptions in."""
        handle = self._sub_pose.handle
        while True:
            with handle:
                taken = handle.take_message(self._sub_pose.msg_type, self._sub_pose.raw)
            if taken is None:
                return
            self._on_pose(taken[0])

    def _on_imu(self, msg: Imu) -> None:
        if self._on_imu_trigger:
            self._take_waiting_poses()
        now = self._now()
        try:
            imu = imu_input_from_msg(msg)
        except (ifc.MessageError, ValueError) as exc:
            self._localizer.invalid_imu(str(exc))
            return
        if self._localizer.add_imu(imu, now) is None or not self._on_imu_trigger:
            return
        odom = self._localizer.odometry(imu.time)
        out = odom_msg(odom, self._map_frame, self._base_frame)
        out.header.stamp = msg.header.stamp  # exactly the IMU's stamp (no float round trip)
        self._pub_odom.publish(out)

    # -- outputs ---------------------------------------------------------------------------------

    def _on_odom_timer(self) -> None:
        odom = self._localizer.timer_odometry(self._now())
        if odom is not None:
            self._pub_odom.publish(odom_msg(odom, self._map_frame, self._base_frame))

    def _on_diag_timer(self) -> None:
        d = self._localizer.diagnostics(self._now())
        st = DiagnosticStatus(level=bytes([d.level]), name=f"{self.get_name()}: filter",
                              message=d.message, hardware_id="")
        st.values = [KeyValue(key=k, value=v) for k, v in d.values]
        st.values.append(KeyValue(key="thread_priority", value=str(self.scheduling.priority)))
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self._pub_diag.publish(arr)


def main(args=None):
    return run(LocalizationBridge, args, setup_errors=(ValueError,), name="localization_bridge")


if __name__ == "__main__":
    main()
