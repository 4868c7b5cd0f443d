"""The graph's recorded messages (rosbags message objects) as numbers (pure, no rclpy).

The conventions are vmpc_ros/conventions.py's: the command is a sensor_msgs/JointState with
joints `front_wheel_angle` (position, rad) and `drive` (velocity, m/s); the path profile a
sensor_msgs/PointCloud2 of little-endian float64 fields; stamps are integer nanoseconds
(`conventions.stamp_ns`); the parsers are the conventions' own. Every decoder raises
DecodeError (= conventions.MessageError, a ValueError) naming the message and the problem.
"""

from __future__ import annotations

from dataclasses import dataclass

from vmpc_ros.conventions import (
    MessageError,
    command_from_msg,
    path_points_from_msg,
    profile_from_msg,
    stamp_ns,
)
from vmpc_ros.loop.command_loop import OdomSample, odom_sample

_PARAMETER_FIELDS = {1: "bool_value", 2: "integer_value", 3: "double_value", 4: "string_value"}


# A recorded message that cannot be used; the text names the field and the problem. The class is
# the live graph's (a recorded message fails as the node's copy of it does).
DecodeError = MessageError


def header_ns(msg) -> int:
    return stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)


def odometry(msg) -> OdomSample | None:
    """nav_msgs/Odometry -> the controller's odometry (None for a corrupt one, which the node
    ignores too)."""
    p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return odom_sample(header_ns(msg), p.x, p.y, q.x, q.y, q.z, q.w, tw.linear.x, tw.linear.y,
                       tw.angular.z, msg.pose.covariance, msg.twist.covariance)


path_points = path_points_from_msg  # nav_msgs/Path -> x, y of its poses (m)
profile = profile_from_msg  # path profile (sensor_msgs/PointCloud2) -> its arrays by field name


@dataclass(frozen=True)
class Command:
    stamp_ns: int
    steer: float   # rad
    speed: float   # m/s


def command(msg) -> Command:
    """sensor_msgs/JointState command -> stamp, front wheel angle, speed."""
    c = command_from_msg(msg)
    return Command(header_ns(msg), c.steer, c.speed)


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
