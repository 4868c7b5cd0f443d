"""Topics, QoS profiles and message conventions of the vmpc_ros graph.

All topic names are relative (remap them with --ros-args -r). Frames follow REP-105: the path
and poses are in `map`, body velocities in `base_link`.

| topic            | type                                    | publisher                     |
|------------------|-----------------------------------------|-------------------------------|
| `lidar_pose`     | geometry_msgs/PoseWithCovarianceStamped | lidar localizer / chassis_sim |
| `imu`            | sensor_msgs/Imu                         | IMU / chassis_sim             |
| `odom`           | nav_msgs/Odometry                       | localization_bridge           |
| `path`           | nav_msgs/Path                           | path_server                   |
| `path_profile`   | sensor_msgs/PointCloud2                 | path_server                   |
| `command`        | sensor_msgs/JointState                  | vmpc_controller               |
| `predicted_path` | nav_msgs/Path                           | vmpc_controller               |
| `diagnostics`    | diagnostic_msgs/DiagnosticArray         | every node                    |
| `ground_truth`   | nav_msgs/Odometry                       | chassis_sim                   |
| `/clock`         | rosgraph_msgs/Clock                     | chassis_sim (optional)        |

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

Command (`sensor_msgs/JointState`, one message per control tick): `header.stamp` = the tick's
time, `header.frame_id` = `base_link`, `name` = [`front_wheel_angle`, `drive`],
`position` = [front wheel angle (rad, REP-103: positive = left), 0], `velocity` = [0, speed
(m/s, forward)]. Receivers look the joints up by name. (ackermann_msgs is not part of
common_interfaces; a joint command is the standard way to address two actuators.)

Path profile (`sensor_msgs/PointCloud2`, one point per pose of `path`, same `header.stamp`):
float64 fields `x`, `y` (m, map), `s` (arc length, m), `curvature` (1/m, positive = left) and
`speed` (reference speed, m/s). A controller pairs `path` and `path_profile` by stamp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, Quaternion
from nav_msgs.msg import Path
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState, PointCloud2, PointField

if TYPE_CHECKING:  # only a type here; importing it pulls scipy into every node's start-up
    from vmpc_ros.core.path import ReferencePath

TOPIC_LIDAR_POSE = "lidar_pose"
TOPIC_IMU = "imu"
TOPIC_ODOM = "odom"
TOPIC_PATH = "path"
TOPIC_PATH_PROFILE = "path_profile"
TOPIC_COMMAND = "command"
TOPIC_PREDICTED_PATH = "predicted_path"
TOPIC_DIAGNOSTICS = "diagnostics"
TOPIC_GROUND_TRUTH = "ground_truth"
# CAN side: the measured steering angle and speed from the MCU (can_bridge), and what the MCU
# emulator drives the simulated chassis with (JointState, the command's convention)
TOPIC_ACTUATOR_FEEDBACK = "actuator_feedback"
TOPIC_ACTUATOR_COMMAND = "actuator_command"

MAP_FRAME = "map"
ODOM_FRAME = "odom"
BASE_FRAME = "base_link"

STEER_JOINT = "front_wheel_angle"
DRIVE_JOINT = "drive"

QOS_DEFAULT = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)
QOS_IMU = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST)
QOS_LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST)
QOS_LATEST = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                        history=HistoryPolicy.KEEP_LAST)

_PROFILE_FIELDS = ("x", "y", "s", "curvature", "speed")


class MessageError(ValueError):
    """A message that cannot be used; the text names the field and the problem."""


# -- time and angles ---------------------------------------------------------------------------

def stamp_to_seconds(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def seconds_to_stamp(t: float) -> Time:
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def yaw_to_quaternion(yaw: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def quaternion_to_yaw(q: Quaternion) -> float:
    """Yaw (rotation about z) of a quaternion; roll and pitch are ignored (planar vehicle)."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


# -- command -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Command:
    steer: float  # rad
    speed: float  # m/s


def command_to_msg(command: Command, stamp: Time) -> JointState:
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = BASE_FRAME
    msg.name = [STEER_JOINT, DRIVE_JOINT]
    msg.position = [float(command.steer), 0.0]
    msg.velocity = [0.0, float(command.speed)]
    return msg


def command_from_msg(msg: JointState) -> Command:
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
                    for i, n in enumerate(_PROFILE_FIELDS)]
    cloud.is_bigendian = False
    cloud.point_step = 8 * len(_PROFILE_FIELDS)
    cloud.row_step = cloud.point_step * cloud.width
    cloud.is_dense = True
    cloud.data = np.ascontiguousarray(data, dtype="<f8").tobytes()
    return msg, cloud


def profile_from_msg(cloud: PointCloud2) -> dict[str, np.ndarray]:
    """The per-pose arrays of a path profile message, by field name."""
    names = [f.name for f in cloud.fields]
    for n in ("curvature", "speed"):
        if n not in names:
            raise MessageError(f"path profile lacks the field {n!r} (has {names})")
    if cloud.is_bigendian:
        raise MessageError("path profile is big-endian; little-endian float64 expected")
    if any(f.datatype != PointField.FLOAT64 or f.count != 1 for f in cloud.fields):
        raise MessageError("path profile fields must be single float64 values")
    n_points = cloud.width * cloud.height
    if cloud.point_step * n_points != len(cloud.data):
        raise MessageError(f"path profile holds {len(cloud.data)} bytes, expected "
                           f"{cloud.point_step * n_points}")
    dtype = np.dtype({"names": names, "formats": ["<f8"] * len(names),
                      "offsets": [f.offset for f in cloud.fields], "itemsize": cloud.point_step})
    raw = np.frombuffer(bytes(cloud.data), dtype=dtype, count=n_points)
    return {n: np.array(raw[n]) for n in names}


def path_points_from_msg(msg: Path) -> tuple[np.ndarray, np.ndarray]:
    xy = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses], dtype=float)
    if xy.size == 0:
        return np.zeros(0), np.zeros(0)
    return xy[:, 0], xy[:, 1]
