"""The graph's recorded messages (rosbags message objects) as numbers (pure, no rclpy).

The conventions are vmpc_ros/conventions.py's: the command is a sensor_msgs/JointState with
joints `front_wheel_angle` (position, rad) and `drive` (velocity, m/s); the path profile a
sensor_msgs/PointCloud2 of little-endian float64 fields; stamps are integer nanoseconds
(`conventions.stamp_ns`). Every decoder raises DecodeError (a ValueError) naming the message
and the problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vmpc_ros.conventions import stamp_ns
from vmpc_ros.loop.command_loop import OdomSample, odom_sample

STEER_JOINT = "front_wheel_angle"
DRIVE_JOINT = "drive"
_FLOAT64 = 8  # sensor_msgs/PointField.FLOAT64
_PARAMETER_FIELDS = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value"}


class DecodeError(ValueError):
    """A recorded message that cannot be used; the text names the field and the problem."""


def header_ns(msg) -> int:
    return stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)


def odometry(msg) -> OdomSample | None:
    """nav_msgs/Odometry -> the controller's odometry (None for a corrupt one, which the node
    ignores too)."""
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return odom_sample(header_ns(msg), p.x, p.y, q.x, q.y, q.z, q.w, tw.linear.x, tw.linear.y,
                       tw.angular.z, msg.pose.covariance, msg.twist.covariance)


def path_points(msg) -> tuple[np.ndarray, np.ndarray]:
    """nav_msgs/Path -> x, y of its poses (m)."""
    xy = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses], dtype=float)
    if xy.size == 0:
        return np.zeros(0), np.zeros(0)
    return xy[:, 0], xy[:, 1]


def profile(cloud) -> dict[str, np.ndarray]:
    """sensor_msgs/PointCloud2 path profile -> its per-pose arrays by field name."""
    names = [f.name for f in cloud.fields]
    for n in ("curvature", "speed"):
        if n not in names:
            raise DecodeError(f"path profile lacks the field {n!r} (has {names})")
    if cloud.is_bigendian:
        raise DecodeError("path profile is big-endian; little-endian float64 expected")
    if any(f.datatype != _FLOAT64 or f.count != 1 for f in cloud.fields):
        raise DecodeError("path profile fields must be single float64 values")
    n_points = cloud.width * cloud.height
    data = bytes(cloud.data)
    if cloud.point_step * n_points != len(data):
        raise DecodeError(f"path profile holds {len(data)} bytes, expected "
                          f"{cloud.point_step * n_points}")
    dtype = np.dtype({"names": names, "formats": ["<f8"] * len(names),
                      "offsets": [f.offset for f in cloud.fields], "itemsize": cloud.point_step})
    raw = np.frombuffer(data, dtype=dtype, count=n_points)
    return {n: np.array(raw[n]) for n in names}


@dataclass(frozen=True)
class Command:
    stamp_ns: int
    steer: float   # rad
    speed: float   # m/s


def command(msg) -> Command:
    """sensor_msgs/JointState command -> stamp, front wheel angle, speed."""
    names = list(msg.name)
    try:
        i_steer, i_drive = names.index(STEER_JOINT), names.index(DRIVE_JOINT)
    except ValueError:
        raise DecodeError(f"command joints {names} lack {STEER_JOINT!r} or {DRIVE_JOINT!r}") \
            from None
    if len(msg.position) <= i_steer or len(msg.velocity) <= i_drive:
        raise DecodeError("command has no position for the steering joint or no velocity for "
                          "the drive joint")
    steer, speed = float(msg.position[i_steer]), float(msg.velocity[i_drive])
    if not (math.isfinite(steer) and math.isfinite(speed)):
        raise DecodeError(f"command is not finite: steer {steer}, speed {speed}")
    return Command(header_ns(msg), steer, speed)


@dataclass(frozen=True)
class Status:
    stamp_ns: int          # the DiagnosticArray's header stamp
    name: str
    level: int
    message: str
    values: dict[str, str]


def diagnostics(msg) -> list[Status]:
    """diagnostic_msgs/DiagnosticArray -> its statuses with their key/values as a dict."""
    t = header_ns(msg)
    return [Status(t, st.name, int(st.level), st.message, {kv.key: kv.value for kv in st.values})
            for st in msg.status]


@dataclass(frozen=True)
class ParameterChange:
    stamp_ns: int
    node: str                 # "/vmpc_controller"
    new: dict[str, object]    # declared (the start-up values)
    changed: dict[str, object]


def parameter_event(msg) -> ParameterChange:
    """rcl_interfaces/ParameterEvent -> the node's new and changed values (bool, int, float,
    str; other types are left out)."""
    def values(params) -> dict[str, object]:
        out = {}
        for p in params:
            field = _PARAMETER_FIELDS.get(int(p.value.type))
            if field is not None:
                out[p.name] = getattr(p.value, field)
        return out
    return ParameterChange(stamp_ns(msg.stamp.sec, msg.stamp.nanosec), msg.node,
                           values(msg.new_parameters), values(msg.changed_parameters))
