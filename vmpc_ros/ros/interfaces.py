"""The rclpy side of the graph's conventions: QoS profiles and message builders.

The conventions themselves (topic names, frames, joints, the command and path profile layouts,
stamps and yaw) are vmpc_ros/conventions.py, which never imports rclpy; they are imported here
so that a node reads them as `ifc.TOPIC_ODOM`, `ifc.command_from_msg` beside the builders.

| topic            | QoS                                |
|------------------|------------------------------------|
| `lidar_pose`     | reliable, depth 10                 |
| `imu`            | reliable, depth 50                 |
| `odom`           | reliable, depth 10                 |
| `path`           | reliable, transient local, depth 1 |
| `path_profile`   | reliable, transient local, depth 1 |
| `command`        | reliable, depth 10                 |
| `predicted_path` | reliable, depth 1                  |
| `diagnostics`    | reliable, depth 10                 |
| `ground_truth`   | reliable, depth 10                 |
| `/clock`         | reliable, depth 10                 |
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Quaternion
from nav_msgs.msg import Path
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2, PointField

from vmpc_ros.conventions import (  # noqa: F401 - re-exported: a node's one import
    BASE_FRAME,
    DRIVE_JOINT,
    MAP_FRAME,
    ODOM_FRAME,
    PROFILE_FIELDS,
    STEER_JOINT,
    TOPIC_ACTUATOR_COMMAND,
    TOPIC_ACTUATOR_FEEDBACK,
    TOPIC_CLOCK,
    TOPIC_COMMAND,
    TOPIC_DIAGNOSTICS,
    TOPIC_GROUND_TRUTH,
    TOPIC_IMU,
    TOPIC_LIDAR_POSE,
    TOPIC_ODOM,
    TOPIC_PATH,
    TOPIC_PATH_PROFILE,
    TOPIC_PREDICTED_PATH,
    Command,
    MessageError,
    command_from_msg,
    path_points_from_msg,
    profile_from_msg,
    quaternion_of_yaw,
    seconds_to_ns,
    stamp_parts,
    stamp_seconds,
    yaw_of_quaternion,
)

if TYPE_CHECKING:  # only a type here; importing it pulls scipy into every node's start-up
    from vmpc_ros.core.path import ReferencePath

QOS_DEFAULT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)
QOS_IMU = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST)
QOS_LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST)
QOS_LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        history=HistoryPolicy.KEEP_LAST)


# -- time and angles ---------------------------------------------------------------------------

def stamp_to_seconds(stamp: Time) -> float:
    return stamp_seconds(stamp.sec, stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    sec, nanosec = stamp_parts(ns)
    return Time(sec=sec, nanosec=nanosec)


def seconds_to_stamp(t: float) -> Time:
    return ns_to_stamp(seconds_to_ns(t))


def yaw_to_quaternion(yaw: float) -> Quaternion:
    x, y, z, w = quaternion_of_yaw(yaw)
    return Quaternion(x=x, y=y, z=z, w=w)


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw (rotation about z) of a quaternion; roll and pitch are ignored (planar vehicle)."""
    return yaw_of_quaternion(q.x, q.y, q.z, q.w)


# -- command -----------------------------------------------------------------------------------

def command_to_msg(command: Command, stamp: Time) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = BASE_FRAME
    msg.name = [STEER_JOINT, DRIVE_JOINT]
    msg.position = [float(command.steer), 0.0]
    msg.velocity = [0.0, float(command.speed)]
    return msg


# -- path --------------------------------------------------------------------------------------

def path_to_msgs(path: ReferencePath, speed: np.ndarray, stamp: Time,
                 frame: str = MAP_FRAME) -> tuple[Path, PointCloud2]:
    msg = Path()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    for x, y, h in zip(path.x, path.y, path.heading):
        ps = PoseStamped()
        ps.header = msg.header
        ps.pose.position.x, ps.pose.position.y = float(x), float(y)
        ps.pose.orientation = yaw_to_quaternion(float(h))
        msg.poses.append(ps)
    data = np.column_stack((path.x, path.y, path.s, path.curvature,
                            np.broadcast_to(np.asarray(speed, float), path.x.shape)))
    cloud = PointCloud2()
    cloud.header = msg.header
    cloud.height, cloud.width = 1, len(path.x)
    cloud.fields = [PointField(name=n, offset=8 * i, datatype=PointField.FLOAT64, count=1)
                    for i, n in enumerate(PROFILE_FIELDS)]
    cloud.is_bigendian = False
    cloud.point_step = 8 * len(PROFILE_FIELDS)
    cloud.row_step = cloud.point_step * cloud.width
    cloud.is_dense = True
    cloud.data = np.ascontiguousarray(data, dtype="<f8").tobytes()
    return msg, cloud
