"""The conventions of the vmpc_ros graph: topic names, frames, joints, message layouts, time and
yaw (pure, no rclpy).

The nodes (through vmpc_ros/ros/interfaces.py, which adds the rclpy message builders and the QoS
profiles) and the pure layers (bags, loop, sim) read and write the graph's messages by these
definitions. The parsers here take any object with the message's fields: an rclpy message or a
rosbags one.

All topic names are relative (remap them with --ros-args -r). Frames follow REP-105: the path
and poses are in `map`, body velocities in `base_link`.

| topic               | type                                    | publisher                     |
|---------------------|-----------------------------------------|-------------------------------|
| `lidar_pose`        | geometry_msgs/PoseWithCovarianceStamped | lidar localizer / chassis_sim |
| `imu`               | sensor_msgs/Imu                         | IMU / chassis_sim             |
| `odom`              | nav_msgs/Odometry                       | localization_bridge           |
| `path`              | nav_msgs/Path                           | path_server                   |
| `path_profile`      | sensor_msgs/PointCloud2                 | path_server                   |
| `command`           | sensor_msgs/JointState                  | vmpc_controller               |
| `predicted_path`    | nav_msgs/Path                           | vmpc_controller               |
| `diagnostics`       | diagnostic_msgs/DiagnosticArray         | every node                    |
| `ground_truth`      | nav_msgs/Odometry                       | chassis_sim                   |
| `actuator_feedback` | sensor_msgs/JointState                  | can_bridge                    |
| `actuator_command`  | sensor_msgs/JointState                  | mcu_emulator                  |
| `/clock`            | rosgraph_msgs/Clock                     | chassis_sim (optional)        |

Command (`sensor_msgs/JointState`, one message per control tick): `header.stamp` = the tick's
time, `header.frame_id` = `base_link`, `name` = [`front_wheel_angle`, `drive`],
`position` = [front wheel angle (rad, REP-103: positive = left), 0], `velocity` = [0, speed
(m/s, forward)]. Receivers look the joints up by name. (ackermann_msgs is not part of
common_interfaces; a joint command is the standard way to address two actuators.)

Path profile (`sensor_msgs/PointCloud2`, one point per pose of `path`, same `header.stamp`):
little-endian float64 fields `x`, `y` (m, map), `s` (arc length, m), `curvature` (1/m,
positive = left) and `speed` (reference speed, m/s), at offsets 0, 8, ..., 32. A controller
pairs `path` and `path_profile` by stamp.

Time: a ROS stamp (int32 sec, uint32 nanosec) is integer nanoseconds `sec 10^9 + nanosec`;
read as seconds it is `sec + nanosec 1e-9`. Yaw of a unit quaternion (x, y, z, w), the
rotation about z (roll and pitch ignored, planar vehicle):
`yaw = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2))`; the quaternion of a yaw is
`(0, 0, sin(yaw / 2), cos(yaw / 2))`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vmpc_ros.errors import VmpcError

TOPIC_LIDAR_POSE = "lidar_pose"
TOPIC_IMU = "imu"
TOPIC_ODOM = "odom"
TOPIC_PATH = "path"
TOPIC_PATH_PROFILE = "path_profile"
TOPIC_COMMAND = "command"
TOPIC_PREDICTED_PATH = "predicted_path"
TOPIC_DIAGNOSTICS = "diagnostics"
TOPIC_GROUND_TRUTH = "ground_truth"
# simulated time (rosgraph_msgs/Clock): absolute, as every ROS node with use_sim_time reads it
TOPIC_CLOCK = "/clock"
# CAN side: the measured steering angle and speed from the MCU (can_bridge), and what the MCU
# emulator drives the simulated chassis with (JointState, the command's convention)
TOPIC_ACTUATOR_FEEDBACK = "actuator_feedback"
TOPIC_ACTUATOR_COMMAND = "actuator_command"

MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"

STEER_JOINT = "front_wheel_angle"
DRIVE_JOINT = "drive"

PROFILE_FIELDS = ("x", "y", "s", "curvature", "speed")
POINT_FIELD_FLOAT64 = 8  # sensor_msgs/PointField.FLOAT64

NS = 1_000_000_000  # nanoseconds per second


class MessageError(VmpcError, ValueError):
    """A message that cannot be used; the text names the field and the problem."""


# -- time and angles ---------------------------------------------------------------------------

def stamp_ns(sec: int, nanosec: int) -> int:
    """A ROS time stamp (sec, nanosec) as integer nanoseconds."""
    return int(sec) * NS + int(nanosec)


def stamp_parts(ns: int) -> tuple[int, int]:
    """Integer nanoseconds as a ROS time stamp (sec, nanosec), nanosec in [0, 10^9)."""
    return divmod(int(ns), NS)


def stamp_seconds(sec: int, nanosec: int) -> float:
    """A ROS time stamp (sec, nanosec) in seconds, as a stamp is read: sec + nanosec 1e-9."""
    return sec + nanosec * 1e-9


def ns_to_seconds(ns: int) -> float:
    """Integer nanoseconds in seconds, exactly as the stamp of these nanoseconds is read
    (`stamp_seconds`)."""
    return stamp_seconds(*stamp_parts(ns))


def seconds_to_ns(t: float) -> int:
    """Seconds as integer nanoseconds (rounded to the nearest)."""
    return int(round(t * 1e9))


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z) of a quaternion; roll and pitch are ignored (planar vehicle)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_of_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation by `yaw` about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def normalized_quaternion(x: float, y: float, z: float,
                          w: float) -> tuple[float, float, float, float] | None:
    """(x, y, z, w) divided by its norm; None for a zero (norm < 1e-6) or non-finite one."""
    norm = math.sqrt(sum(c * c for c in (x, y, z, w)))
    if not math.isfinite(norm) or norm < 1e-6:
        return None
    return x / norm, y / norm, z / norm, w / norm


# -- command -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Command:
    steer: float  # rad
    speed: float  # m/s


def command_from_msg(msg) -> Command:
    """The front wheel angle and speed of a sensor_msgs/JointState command (joints by name);
    MessageError for a command without the joints or with a non-finite value."""
    names = list(msg.name)
    try:
        i_steer, i_drive = names.index(STEER_JOINT), names.index(DRIVE_JOINT)
    except ValueError:
        raise MessageError(
            f"command joints {names} lack {STEER_JOINT!r} or {DRIVE_JOINT!r}") from None
    if len(msg.position) <= i_steer or len(msg.velocity) <= i_drive:
        raise MessageError("command has no position for the steering joint or no velocity "
                           "for the drive joint")
    steer, speed = float(msg.position[i_steer]), float(msg.velocity[i_drive])
    if not (math.isfinite(steer) and math.isfinite(speed)):
        raise MessageError(f"command is not finite: steer {steer}, speed {speed}")
    return Command(steer, speed)


# -- path --------------------------------------------------------------------------------------

def profile_from_msg(cloud) -> dict[str, np.ndarray]:
    """The per-pose arrays of a path profile message (sensor_msgs/PointCloud2), by field name;
    MessageError for a cloud that is not the profile's layout."""
    names = [f.name for f in cloud.fields]
    for n in ("curvature", "speed"):
        if n not in names:
            raise MessageError(f"path profile lacks the field {n!r} (has {names})")
    if cloud.is_bigendian:
        raise MessageError("path profile is big-endian; little-endian float64 expected")
    if any(f.datatype != POINT_FIELD_FLOAT64 or f.count != 1 for f in cloud.fields):
        raise MessageError("path profile fields must be single float64 values")
    n_points = cloud.width * cloud.height
    data = bytes(cloud.data)
    if cloud.point_step * n_points != len(data):
        raise MessageError(f"path profile holds {len(data)} bytes, expected "
                           f"{cloud.point_step * n_points}")
    dtype = np.dtype({"names": names, "formats": ["<f8"] * len(names),
                      "offsets": [f.offset for f in cloud.fields], "itemsize": cloud.point_step})
    raw = np.frombuffer(data, dtype=dtype, count=n_points)
    return {n: np.array(raw[n]) for n in names}


def path_points_from_msg(msg) -> tuple[np.ndarray, np.ndarray]:
    """x, y (m) of the poses of a nav_msgs/Path."""
    xy = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses], dtype=float)
    if xy.size == 0:
        return np.zeros(0), np.zeros(0)
    return xy[:, 0], xy[:, 1]
