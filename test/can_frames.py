"""Frames of config/mcu_chassis.dbc packed by hand (struct, Intel byte order, the DBC's scales
0.0001 rad and 0.01 m/s) with a CRC written from the CRC-8/SAE-J1850 definition: the tests'
reference, independent of cantools and crccheck."""

import struct

COMMAND_ID, HEARTBEAT_ID, FEEDBACK_ID = 0x110, 0x111, 0x210


def crc8_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850: poly 0x1D, init 0xFF, no reflection, xorout 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def with_crc(body: bytes) -> bytes:
    return body + bytes([crc8_j1850(body)])


def command_bytes(steer_raw: int, speed_raw: int, bits: int, counter: int) -> bytes:
    """bits: SteerEnable 1, DriveEnable 2, StopRequest 4."""
    return with_crc(struct.pack("<hHBBB", steer_raw, speed_raw, bits, 0, counter))


def feedback_bytes(steer_raw: int, speed_raw: int, mode: int, enables: int, faults: int,
                   counter: int) -> bytes:
    """mode: McuMode code; enables: SteerEnabled 1, DriveEnabled 2; faults: SteerFault 1,
    DriveFault 2, EmergencyStop 4, CommandTimeout 8, CommandChecksumError 16."""
    return with_crc(struct.pack("<hhBBB", steer_raw, speed_raw, mode | enables << 3, faults,
                                counter))


def heartbeat_bytes(state: int, counter: int) -> bytes:
    return with_crc(bytes([state, 0, counter]))
