"""The MCU frame codec (vmpc_ros.can.codec) against bytes packed by hand from the DBC's layout
(config/mcu_chassis.dbc: Intel byte order, scale 0.0001 rad and 0.01 m/s) and a CRC written
here from the CRC-8/SAE-J1850 definition, independent of crccheck (test/can_frames.py)."""

import math

import pytest

from can_frames import command_bytes, crc8_j1850, feedback_bytes, heartbeat_bytes
from vmpc_ros.can.codec import ActuatorRequest, DbcError, FrameError, McuCodec, McuFeedback
from vmpc_ros.core.params import config_dir

DBC = config_dir() / "mcu_chassis.dbc"


@pytest.fixture(scope="module")
def codec():
    return McuCodec(DBC)


def test_reference_crc():
    # the CRC catalogue's check value of CRC-8/SAE-J1850 for b"123456789"
    assert crc8_j1850(b"123456789") == 0x4B


def test_command_bytes(codec):
    frame = codec.encode_command(ActuatorRequest(0.1234, 13.89, True, True, False), 3)
    assert frame.arbitration_id == 0x110
    assert frame.data == command_bytes(1234, 1389, 0b011, 3)


def test_command_negative_steer_and_stop(codec):
    frame = codec.encode_command(ActuatorRequest(-0.25, 0.0, True, False, True), 17)
    # counter modulo 16; SteerEnable bit 0, DriveEnable bit 1, StopRequest bit 2
    assert frame.data == command_bytes(-2500, 0, 0b101, 1)


def test_command_clamped_to_dbc_range(codec):
    frame = codec.encode_command(ActuatorRequest(2.0, 99.0, True, True, False), 0)
    assert frame.data == command_bytes(6000, 4000, 0b011, 0)  # [-0.6, 0.6] rad, [0, 40] m/s
    frame = codec.encode_command(ActuatorRequest(-2.0, -3.0, True, True, False), 0)
    assert frame.data == command_bytes(-6000, 0, 0b011, 0)


@pytest.mark.parametrize("steer, speed", [(math.nan, 1.0), (0.0, math.inf), (0.0, -math.nan)])
def test_command_never_from_nan(codec, steer, speed):
    with pytest.raises(ValueError, match="non-finite"):
        codec.encode_command(ActuatorRequest(steer, speed, True, True, False), 0)


def test_heartbeat_bytes(codec):
    frame = codec.encode_heartbeat("stopping", 5)
    assert frame.arbitration_id == 0x111
    assert frame.data == heartbeat_bytes(2, 5)


def test_feedback_decoded(codec):
    data = feedback_bytes(-1500, 523, 1, 0b11, 0b00101, 9)
    fb = codec.decode_feedback(data)
    assert fb.steer == pytest.approx(-0.15, abs=1e-12)
    assert fb.speed == pytest.approx(5.23, abs=1e-12)
    assert (fb.mode, fb.steer_enabled, fb.drive_enabled, fb.counter) == ("auto", True, True, 9)
    assert fb.faults == ("SteerFault", "EmergencyStop")


def test_feedback_round_trip(codec):
    fb = McuFeedback(0.2, -1.5, "stopping", True, False, ("CommandTimeout",), 4)
    frame = codec.encode_feedback(fb, 4)
    assert frame.arbitration_id == 0x210
    assert codec.decode_feedback(frame.data) == fb


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d[:7], "7 bytes, expected 8"),
    (lambda d: d[:7] + bytes([d[7] ^ 1]), "bad checksum"),
])
def test_feedback_malformed(codec, mutate, match):
    data = feedback_bytes(0, 0, 1, 0b11, 0, 0)
    with pytest.raises(FrameError, match=match):
        codec.decode_feedback(mutate(data))


def test_feedback_out_of_range(codec):
    with pytest.raises(FrameError, match=r"SteerAngleMeasured = 1 outside \[-0.6, 0.6\]"):
        codec.decode_feedback(feedback_bytes(10000, 0, 1, 0b11, 0, 0))


def test_dbc_errors(tmp_path):
    with pytest.raises(DbcError, match="no such file"):
        McuCodec(tmp_path / "missing.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text("this is not a DBC\n")
    with pytest.raises(DbcError, match="not a readable DBC file"):
        McuCodec(bad)
    with pytest.raises(DbcError, match="no message 'NOPE'"):
        McuCodec(DBC, feedback="NOPE")
    no_crc = tmp_path / "nocrc.dbc"
    no_crc.write_text(DBC.read_text().replace(" SG_ Checksum : 24|8@1+ (1,0) [0|255] \"\" MCU\n",
                                              ""))
    with pytest.raises(DbcError, match="VMPC_HEARTBEAT lacks signal"):
        McuCodec(no_crc)


@pytest.mark.parametrize("old, new, match", [
    ("SpeedTarget : 16|16@1+ (0.01,0) [0|40]", "SpeedTarget : 16|16@1+ (0.01,0) [0|1000]",
     r"VMPC_COMMAND.SpeedTarget range \[0, 1000\] does not fit its 16 bits \(\[0, 655.35\]\)"),
    ("SteerAngleTarget : 0|16@1- (0.0001,0) [-0.6|0.6]",
     "SteerAngleTarget : 0|16@1- (0.0001,0) [0|0]",
     "VMPC_COMMAND.SteerAngleTarget has no physical range"),
])
def test_dbc_ranges_must_be_encodable(tmp_path, old, new, match):
    """A clamped value must always encode: cantools would raise (OverflowError) in the
    sending thread for a range wider than the raw bits (16 bits x 0.01 m/s = 655.35 m/s)."""
    text = DBC.read_text()
    assert old in text
    bad = tmp_path / "range.dbc"
    bad.write_text(text.replace(old, new))
    with pytest.raises(DbcError, match=match):
        McuCodec(bad)


def test_cycle_times_from_dbc(codec):
    assert (codec.command.cycle_time, codec.heartbeat.cycle_time, codec.feedback.cycle_time) \
        == (0.02, 0.1, 0.02)
    assert codec.fault_signals == ("SteerFault", "DriveFault", "EmergencyStop", "CommandTimeout",
                                   "CommandChecksumError")
