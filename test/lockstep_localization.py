"""A stand-in for localization_bridge's lockstep mode (`odom_trigger: imu`), for the graph tests
only, until the bridge itself has it: the real bridge's filter and conversions, with odometry
published after every IMU message instead of from a timer.

It follows the lockstep order of events: the lidar poses released at t_n are fused as they
arrive (before the IMU sample of t_n, which chassis_sim publishes after them), then the IMU
sample; then one odometry stamped with the IMU message's own stamp (integer nanoseconds, no
float round trip), always: an output without an estimate says so through its covariance
(UNESTIMATED_VARIANCE on the pose and twist blocks before the first pose or once the pose is
lost; on the twist block while the v_x standard deviation is above `max_velocity_std`, which
the real bridge encodes as the filter's own variance instead).

Run: python test/lockstep_localization.py --ros-args ... (the bridge's parameters).
"""

from __future__ import annotations

import math
import sys

from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from vmpc_ros.estimation.pose_imu_filter import IVX, FilterStatus
from vmpc_ros.nodes.localization_bridge import (UNESTIMATED_VARIANCE, LocalizationBridge,
                                                odom_from_estimate)
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.ros.main import run

_POSE = (0, 7, 35)  # x, y, rot z on the diagonal of a 6x6 ROS covariance
_TWIST = (0, 7, 35)


class LockstepBridge(LocalizationBridge):
    def _on_odom_timer(self) -> None:
        pass  # odometry follows each IMU message instead

    def _on_imu(self, msg: Imu) -> None:
        super()._on_imu(msg)
        e = self._filter.estimate()
        if e is None:
            out = Odometry()
            out.header.frame_id, out.child_frame_id = self._map_frame, self._base_frame
            out.pose.pose.orientation.w = 1.0
            out.pose.covariance = [UNESTIMATED_VARIANCE if i % 7 == 0 else 0.0
                                   for i in range(36)]
            out.twist.covariance = list(out.pose.covariance)
        else:
            out = odom_from_estimate(e, self._map_frame, self._base_frame)
            pose_cov, twist_cov = list(out.pose.covariance), list(out.twist.covariance)
            if e.status is FilterStatus.LOST:
                for i in _POSE:
                    pose_cov[i] = UNESTIMATED_VARIANCE
            if math.sqrt(e.covariance[IVX, IVX]) > self._values["max_velocity_std"]:
                for i in _TWIST:
                    twist_cov[i] = UNESTIMATED_VARIANCE
            out.pose.covariance, out.twist.covariance = pose_cov, twist_cov
        out.header.stamp = msg.header.stamp
        self._pub_odom.publish(out)
        self._odom_published += 1


def main(args=None) -> int:
    return run(LockstepBridge, args)


if __name__ == "__main__":
    sys.exit(main())
