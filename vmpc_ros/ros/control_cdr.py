"""The controller's control path in serialized (CDR) form: the odometry it reads, the command
it writes.

rclpy turns a received nav_msgs/Odometry into Python objects (about 57 us on this machine,
before the callback runs) and a sensor_msgs/JointState to publish into C structures; the
controller subscribes to `odom` raw and publishes `command` as bytes instead:
- `odometry(data)`: the header stamp and the 85 float64 of a serialized nav_msgs/Odometry
  (one struct unpack, about 2 us); it reads little-endian CDR only: valid bytes it cannot read
  (big-endian CDR, from a big-endian host or another DDS vendor) go through rclpy's
  deserialization instead, and `odometry_of_message` gives the same values from the message;
- `CommandBytes`: a serialized command (`vmpc_ros.ros.interfaces.command_to_msg`) whose stamp,
  steering angle and speed are written in place.

Layout (as in `vmpc_ros.ros.cdr`: a 4-byte encapsulation header, CDR or XCDR2 little-endian,
then the fields in order, each aligned to its size relative to the end of that header, at
most to the encapsulation's largest alignment):
- nav_msgs/Odometry: std_msgs/Header (int32 sec, uint32 nanosec, string frame_id), string
  child_frame_id, then 85 float64: geometry_msgs/PoseWithCovariance (position x, y, z,
  orientation x, y, z, w, covariance[36]) and TwistWithCovariance (linear x, y, z, angular
  x, y, z, covariance[36]); the indices below name them.
- sensor_msgs/JointState: Header, string[] name, float64[] position, velocity, effort (each a
  uint32 count, then the elements).
"""

from __future__ import annotations

import struct

from vmpc_ros.conventions import stamp_ns
from vmpc_ros.ros.cdr import CdrError, _Reader

# indices into odometry()'s values
X, Y = 0, 1
QX, QY, QZ, QW = 3, 4, 5, 6
POSE_COVARIANCE = slice(7, 43)
VX, VY = 43, 44
WZ = 48
TWIST_COVARIANCE = slice(49, 85)
_ODOM_VALUES = struct.Struct("<85d")
_STAMP = struct.Struct("<iI")
_FLOAT64 = struct.Struct("<d")


def odometry(data: bytes) -> tuple[int, tuple[float, ...]]:
    """(header stamp in ns, the 85 float64 values) of a serialized nav_msgs/Odometry; CdrError
    naming what does not fit."""
    r = _Reader(data, "odometry")
    stamp, _ = r.header()
    r.string()                    # child_frame_id
    r.align(8)
    if r.pos + _ODOM_VALUES.size > len(r.buf):
        raise CdrError(f"odometry: {len(r.buf)} bytes end inside the pose and twist")
    return stamp, _ODOM_VALUES.unpack_from(r.buf, r.pos)


def odometry_of_message(msg) -> tuple[int, tuple[float, ...]]:
    """`odometry()`'s (stamp in ns, 85 values) of a nav_msgs/Odometry message object."""
    stamp, pose, twist = msg.header.stamp, msg.pose, msg.twist
    p, q = pose.pose.position, pose.pose.orientation
    lin, ang = twist.twist.linear, twist.twist.angular
    return stamp_ns(stamp.sec, stamp.nanosec), (
        p.x, p.y, p.z, q.x, q.y, q.z, q.w, *map(float, pose.covariance),
        lin.x, lin.y, lin.z, ang.x, ang.y, ang.z, *map(float, twist.covariance))


class _ZeroingReader(_Reader):
    """A reader of a bytearray that sets the alignment padding it skips to zero."""

    def align(self, n: int) -> None:
        start = self.pos
        super().align(n)
        self.buf[start:self.pos] = bytes(self.pos - start)


class CommandBytes:
    """A serialized JointState command, stamp and values set in place (`set`)."""

    def __init__(self, template: bytes):
        """`template`: a serialized command (two joints: position[0] the steering angle,
        velocity[1] the speed, no effort); CdrError if it is not one."""
        buf = bytearray(template)
        r = _ZeroingReader(buf, "command")
        r.header()
        names = r.take("<I", 4)
        for _ in range(names):
            r.string()
        offsets = []
        for field in ("position", "velocity", "effort"):
            count = r.take("<I", 4)
            if count != (0 if field == "effort" else 2):
                raise CdrError(f"command: {count} {field} values")
            if count:
                r.align(8)
                offsets.append(r.pos)
                r.pos += 8 * count
        self._steer_at = offsets[0]           # position[0]
        self._speed_at = offsets[1] + 8       # velocity[1]
        # up to the last field: rclpy's serialize_message pads the end to 8 bytes, a published
        # message ends with its last field (a bag reader refuses the padding); the alignment
        # padding inside set to zero (serialize_message leaves it undefined)
        self._buf = buf[:r.pos]

    def set(self, sec: int, nanosec: int, steer: float, speed: float) -> bytes:
        """The command stamped (sec, nanosec) with the steering angle (rad) and speed (m/s)."""
        buf = self._buf
        _STAMP.pack_into(buf, 4, sec, nanosec)
        _FLOAT64.pack_into(buf, self._steer_at, steer)
        _FLOAT64.pack_into(buf, self._speed_at, speed)
        return bytes(buf)
