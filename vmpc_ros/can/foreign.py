"""Counting the foreign frames on a SocketCAN bus without paying for them frame by frame
(no rclpy).

The bridge's python-can bus carries kernel filters (only the feedback id reaches it), so that
foreign traffic costs its receiving thread nothing and cannot delay the command frames. The
foreign frames are still counted, here: a raw CAN_RAW socket of its own (Python's socket
module; the kernel's `struct can_frame`, 16 bytes: u32 id with flags, u8 length, 3 padding
bytes, 8 data bytes) that is drained in batches, non-blocking, and counts every data frame
whose id is not one of `own_ids` (the frames the bridge sends or decodes), and every
extended-id frame. Error frames are not delivered to it (its error mask is 0): the bridge's
bus counts those. A failure (interface down or gone) closes the socket; `drain` reopens it
on its next call.
"""

from __future__ import annotations

import socket
import struct

CAN_FRAME = struct.Struct("=IB3x8s")
CAN_EFF_FLAG = 0x80000000
CAN_SFF_MASK = 0x7FF


class ForeignFrameCounter:
    def __init__(self, channel: str, own_ids: set[int] | frozenset[int]):
        self.channel = channel
        self.own_ids = frozenset(own_ids)
        self.count = 0
        self.failures = 0
        self._sock: socket.socket | None = None

    def _open(self) -> socket.socket | None:
        try:
            sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        except (OSError, AttributeError):  # no AF_CAN in this kernel / Python
            self.failures += 1
            return None
        try:
            sock.bind((self.channel,))
            sock.setblocking(False)
        except OSError:
            sock.close()
            self.failures += 1
            return None
        self._sock = sock
        return sock

    def drain(self, max_frames: int = 10000) -> int:
        """Read what is queued (at most max_frames); returns how many frames were read."""
        sock = self._sock or self._open()
        if sock is None:
            return 0
        own, read, foreign = self.own_ids, 0, 0
        unpack = CAN_FRAME.unpack
        try:
            while read < max_frames:
                raw = sock.recv(CAN_FRAME.size)
                read += 1
                word = unpack(raw)[0]
                if word & CAN_EFF_FLAG or (word & CAN_SFF_MASK) not in own:
                    foreign += 1
        except BlockingIOError:
            pass
        except OSError:
            self.failures += 1
            self.close()
        self.count += foreign
        return read

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
