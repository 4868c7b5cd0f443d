"""The controller's path topics decoded from their serialized (CDR) bytes with numpy.

rclpy turns a nav_msgs/Path into one Python object per pose while holding the interpreter
lock: 3000 poses cost 60-350 ms, 100 000 poses 2-14 s on this machine, and no other thread of
the process runs meanwhile. The controller therefore subscribes to `path` and `path_profile`
raw (serialized) and reads what it needs here: the header, the pose count (before anything is
decoded, so that an oversized path costs nothing) and the positions as numpy arrays.

Layout (OMG CDR as rmw_fastrtps writes it, ROS 2 message definitions): a 4-byte encapsulation
header (0x00 0x01 = CDR little-endian; 0x00 0x07 / 0x00 0x09 = XCDR2 little-endian, whose
alignment is at most 4), then the fields in order, each aligned to its size relative to the
end of the encapsulation header; a string is a uint32 length (with the terminating NUL) and
its bytes; a sequence a uint32 count and its elements.
- nav_msgs/Path: std_msgs/Header (int32 sec, uint32 nanosec, string frame_id), then
  PoseStamped[] poses, each a Header and geometry_msgs/Pose (3 + 4 float64).
- sensor_msgs/PointCloud2: Header, uint32 height, width, PointField[] fields (string name,
  uint32 offset, uint8 datatype, uint32 count), bool is_bigendian, uint32 point_step,
  row_step, uint8[] data, bool is_dense.
Poses from the second on have the same stride when their frame ids have the same length (a
path's poses share one frame); that is checked for every pose, and a path whose poses differ
is read pose by pose.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from vmpc_ros.conventions import stamp_ns
from vmpc_ros.errors import VmpcError

_LE = {b"\x00\x01": 8, b"\x00\x07": 4, b"\x00\x09": 4, b"\x00\x0b": 4}  # id -> max alignment


class CdrError(VmpcError, ValueError):
    """Bytes that are not the expected message; the text names what does not fit."""


class _Reader:
    def __init__(self, data: bytes | memoryview, what: str):
        self.buf = memoryview(data).cast("B") if not isinstance(data, bytes) else data
        self.what = what
        if len(self.buf) < 4:
            raise CdrError(f"{what}: {len(self.buf)} bytes, not a serialized message")
        kind = bytes(self.buf[:2])
        if kind not in _LE:
            raise CdrError(f"{what}: encapsulation {kind.hex()} is not little-endian CDR")
        self.max_align = _LE[kind]
        self.pos = 4

    def align(self, n: int) -> None:
        n = min(n, self.max_align)
        self.pos += (-(self.pos - 4)) % n

    def take(self, fmt: str, size: int):
        self.align(size)
        end = self.pos + struct.calcsize(fmt)
        if end > len(self.buf):
            raise CdrError(f"{self.what}: ends at byte {len(self.buf)}, inside a field")
        value = struct.unpack_from(fmt, self.buf, self.pos)
        self.pos = end
        return value if len(value) > 1 else value[0]

    def string(self) -> str:
        n = self.take("<I", 4)
        end = self.pos + n
        if n == 0 or end > len(self.buf):
            raise CdrError(f"{self.what}: a string of {n} bytes does not fit")
        text = bytes(self.buf[self.pos:end - 1]).decode("utf-8", errors="replace")
        self.pos = end
        return text

    def header(self) -> tuple[int, str]:
        sec, nanosec = self.take("<iI", 4)
        return stamp_ns(sec, nanosec), self.string()


@dataclass(frozen=True)
class PathHead:
    stamp_ns: int
    frame_id: str
    poses: int


def path_head(data: bytes) -> PathHead:
    """The header and pose count of a serialized nav_msgs/Path (a few bytes read)."""
    r = _Reader(data, "path")
    stamp, frame = r.header()
    return PathHead(stamp, frame, r.take("<I", 4))


def stamp_of(data: bytes, what: str) -> int:
    """The header stamp (ns) of a serialized message that starts with a std_msgs/Header."""
    return _Reader(data, what).header()[0]


def path_points(data: bytes) -> tuple[PathHead, np.ndarray, np.ndarray]:
    """Header, pose count and the x, y arrays (m) of a serialized nav_msgs/Path."""
    r = _Reader(data, "path")
    stamp, frame = r.header()
    n = r.take("<I", 4)
    head = PathHead(stamp, frame, n)
    x, y = np.empty(n), np.empty(n)

    def pose(i: int) -> tuple[int, int]:
        """Read pose i; (its start, the offset of its position x)."""
        start = r.pos = r.pos + (-(r.pos - 4)) % 4
        r.header()
        r.align(8)
        at = r.pos
        x[i], y[i] = r.take("<2d", 8)
        r.take("<5d", 8)              # z and the orientation
        return start, at

    if n <= 2:
        for i in range(n):
            pose(i)
        return head, x, y
    pose(0)
    s1, at1 = pose(1)                 # poses 1.. start 8-aligned: one stride, if their
    stride = r.pos - s1               # frame ids have the same length (checked below)
    if s1 + stride * (n - 1) <= len(r.buf):
        lengths = np.ndarray((n - 1,), "<u4", r.buf, s1 + 8, (stride,))
        if np.all(lengths == lengths[0]):
            x[1:] = np.ndarray((n - 1,), "<f8", r.buf, at1, (stride,))
            y[1:] = np.ndarray((n - 1,), "<f8", r.buf, at1 + 8, (stride,))
            return head, x, y
    for i in range(2, n):             # frame ids of different lengths: pose by pose
        pose(i)
    return head, x, y


def profile_cloud(data: bytes) -> SimpleNamespace:
    """A serialized sensor_msgs/PointCloud2 as an object with the fields
    `vmpc_ros.conventions.profile_from_msg` reads (header.stamp_ns, frame_id, height,
    width, fields, is_bigendian, point_step, row_step, data as a memoryview)."""
    r = _Reader(data, "path_profile")
    stamp, frame = r.header()
    height, width = r.take("<II", 4)
    fields = []
    for _ in range(r.take("<I", 4)):
        name = r.string()
        offset = r.take("<I", 4)
        datatype = r.take("<B", 1)
        count = r.take("<I", 4)
        fields.append(SimpleNamespace(name=name, offset=offset, datatype=datatype, count=count))
    is_bigendian = bool(r.take("<B", 1))
    point_step, row_step = r.take("<II", 4)
    n = r.take("<I", 4)
    if r.pos + n > len(r.buf):
        raise CdrError(f"path_profile: {n} data bytes do not fit in {len(r.buf)}")
    payload = memoryview(r.buf)[r.pos:r.pos + n]
    return SimpleNamespace(stamp_ns=stamp, frame_id=frame, height=height, width=width,
                           fields=fields, is_bigendian=is_bigendian, point_step=point_step,
                           row_step=row_step, data=payload)
