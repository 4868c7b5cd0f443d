"""A raw AF_CAN socket that reads and writes `struct can_frame` bytes itself, without python-can.

Tests use it to check the bytes on the wire independently of the library under test. The frame
layout is the kernel's classic CAN frame (linux/can.h), 16 bytes in host byte order:
`u32 can_id` (bits 0-28 the identifier, bit 31 CAN_EFF_FLAG extended, bit 30 CAN_RTR_FLAG
remote, bit 29 CAN_ERR_FLAG error), `u8 len` (0..8), 3 pad/reserved bytes, `u8 data[8]`.
"""

from __future__ import annotations

import select
import socket
import struct
from dataclasses import dataclass

CAN_FRAME = struct.Struct("=IB3x8s")
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_SFF_MASK = 0x000007FF
CAN_EFF_MASK = 0x1FFFFFFF
# linux/socket.h (asm-generic): SO_TIMESTAMPNS, and its control message SCM_TIMESTAMPNS, a
# struct timespec of two 64-bit words on 64-bit kernels (x86-64, arm64); CLOCK_REALTIME
SOL_SOCKET, SO_TIMESTAMPNS = socket.SOL_SOCKET, 35
TIMESPEC = struct.Struct("=qq")


@dataclass(frozen=True)
class RawFrame:
    """One classic CAN frame as read from the socket, with the 16 bytes it came in."""

    can_id: int
    extended: bool
    remote: bool
    error: bool
    data: bytes
    raw: bytes


def pack_frame(can_id: int, data: bytes, extended: bool = False) -> bytes:
    """The 16 bytes of a `struct can_frame` for a data frame."""
    if len(data) > 8:
        raise ValueError(f"classic CAN carries at most 8 data bytes, got {len(data)}")
    mask = CAN_EFF_MASK if extended else CAN_SFF_MASK
    if can_id & ~mask:
        raise ValueError(f"CAN id {can_id:#x} does not fit a {'29' if extended else '11'}-bit id")
    word = can_id | (CAN_EFF_FLAG if extended else 0)
    return CAN_FRAME.pack(word, len(data), bytes(data))


def unpack_frame(raw: bytes) -> RawFrame:
    word, length, payload = CAN_FRAME.unpack(raw)
    extended = bool(word & CAN_EFF_FLAG)
    return RawFrame(can_id=word & (CAN_EFF_MASK if extended else CAN_SFF_MASK),
                    extended=extended, remote=bool(word & CAN_RTR_FLAG),
                    error=bool(word & CAN_ERR_FLAG), data=payload[:length], raw=raw)


def exact_id_filter(can_id: int, extended: bool = False) -> tuple[int, int]:
    """A CAN_RAW filter (can_id, can_mask) that passes data frames of exactly this id."""
    if extended:
        return can_id | CAN_EFF_FLAG, CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_EFF_MASK
    return can_id, CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_SFF_MASK


class RawCanSocket:
    """A CAN_RAW socket bound to one interface. It receives every frame on the interface except
    its own, or, with `filters` (pairs (can_id, can_mask) of `struct can_filter`, e.g. from
    exact_id_filter), those whose id matches one of them: received_id & mask == can_id & mask."""

    def __init__(self, interface: str, filters: list[tuple[int, int]] | None = None,
                 timestamps: bool = False):
        self.interface = interface
        self.sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        try:
            if timestamps:
                self.sock.setsockopt(SOL_SOCKET, SO_TIMESTAMPNS, 1)
            if filters is not None:
                packed = b"".join(struct.pack("=II", i, m) for i, m in filters)
                self.sock.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, packed)
            self.sock.bind((interface,))
        except OSError:
            self.sock.close()
            raise

    def send(self, can_id: int, data: bytes, extended: bool = False) -> bytes:
        """Send a data frame; returns the 16 bytes written."""
        raw = pack_frame(can_id, data, extended)
        self.send_raw(raw)
        return raw

    def send_raw(self, raw: bytes) -> None:
        written = self.sock.send(raw)
        if written != CAN_FRAME.size:
            raise OSError(f"short write to {self.interface}: {written} of {CAN_FRAME.size} bytes")

    def recv_raw(self, timeout: float) -> bytes | None:
        """The next frame's 16 bytes, or None if none comes within `timeout` seconds."""
        ready, _, _ = select.select([self.sock], [], [], timeout)
        if not ready:
            return None
        raw = self.sock.recv(CAN_FRAME.size)
        if len(raw) != CAN_FRAME.size:
            raise OSError(f"read {len(raw)} bytes from {self.interface}, not a classic CAN frame")
        return raw

    def recv_stamped(self, timeout: float) -> tuple[float, RawFrame] | None:
        """The next frame with the kernel's receive time (CLOCK_REALTIME seconds, taken when
        the frame entered the receive path: for a vcan, during the sender's send call), or
        None. Needs `timestamps=True`."""
        ready, _, _ = select.select([self.sock], [], [], timeout)
        if not ready:
            return None
        raw, ancillary, _, _ = self.sock.recvmsg(CAN_FRAME.size, socket.CMSG_SPACE(TIMESPEC.size))
        if len(raw) != CAN_FRAME.size:
            raise OSError(f"read {len(raw)} bytes from {self.interface}, not a classic CAN frame")
        for level, kind, data in ancillary:
            if level == SOL_SOCKET and kind == SO_TIMESTAMPNS:
                sec, nsec = TIMESPEC.unpack(data[:TIMESPEC.size])
                return sec + nsec * 1e-9, unpack_frame(raw)
        raise OSError(f"no SCM_TIMESTAMPNS with a frame from {self.interface}")

    def recv(self, timeout: float) -> RawFrame | None:
        raw = self.recv_raw(timeout)
        return None if raw is None else unpack_frame(raw)

    def drain(self) -> int:
        """Drop the frames already queued; returns how many."""
        n = 0
        while self.recv_raw(0.0) is not None:
            n += 1
        return n

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> RawCanSocket:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
