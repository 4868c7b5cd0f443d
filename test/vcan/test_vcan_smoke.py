"""Smoke test of the SocketCAN test setup: a real CAN interface, python-can on it, and DDS
between real processes in the same network namespace (as the CAN bridge tests need).

Reference bytes: `struct can_frame` of linux/can.h (16 bytes, little-endian on x86 and arm64):
u32 can_id with CAN_EFF_FLAG (bit 31) for a 29-bit id, u8 len, 3 reserved bytes, 8 data bytes.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time

import can
import pytest

from ros_graph import graph_env, new_domain_id
from vcan.raw_socket import exact_id_filter, pack_frame, unpack_frame

# Standard id 0x123, 3 data bytes de ad be.
STD_FRAME = bytes.fromhex("23010000" "03000000" "deadbe0000000000")
# Extended id 0x18FF50E5 (| CAN_EFF_FLAG = 0x98FF50E5), 8 data bytes 01..08.
EXT_FRAME = bytes.fromhex("e550ff98" "08000000" "0102030405060708")
# python-can 4.6.1 (socketcan build_can_frame) also writes the DLC into byte 7, len8_dlc, which
# the kernel passes on but honours only for DLC 9..15 with CAN_CTRLMODE_CC_LEN8_DLC.
PYCAN_STD_FRAME = STD_FRAME[:7] + bytes([3]) + STD_FRAME[8:]
PYCAN_EXT_FRAME = EXT_FRAME[:7] + bytes([8]) + EXT_FRAME[8:]
FRAME_TIMEOUT = 5.0
# Receivers see only these two ids, so other traffic on the bus cannot disturb the checks.
SMOKE_IDS = [exact_id_filter(0x123), exact_id_filter(0x18FF50E5, extended=True)]


def test_namespace_has_only_loopback_and_the_can_interface(can_interface):
    # scripts/vcan/run-tests runs pytest under scripts/run-isolated: DDS can reach only lo.
    names = {name for _, name in socket.if_nameindex()}
    assert names == {"lo", can_interface}


def test_raw_frames_cross_the_interface_byte_for_byte(raw_can):
    sender, receiver = raw_can(SMOKE_IDS), raw_can(SMOKE_IDS)
    assert sender.send(0x123, bytes.fromhex("deadbe")) == STD_FRAME
    assert sender.send(0x18FF50E5, bytes(range(1, 9)), extended=True) == EXT_FRAME
    assert receiver.recv_raw(FRAME_TIMEOUT) == STD_FRAME
    assert receiver.recv_raw(FRAME_TIMEOUT) == EXT_FRAME
    # CAN_RAW does not hand a socket its own frames by default.
    assert sender.recv_raw(0.2) is None


def test_python_can_send_is_seen_on_the_raw_socket(can_interface, raw_can):
    receiver = raw_can(SMOKE_IDS)
    with can.Bus(interface="socketcan", channel=can_interface) as bus:
        bus.send(can.Message(arbitration_id=0x18FF50E5, is_extended_id=True,
                             data=bytes(range(1, 9))))
        bus.send(can.Message(arbitration_id=0x123, is_extended_id=False,
                             data=bytes.fromhex("deadbe")))
    assert receiver.recv_raw(FRAME_TIMEOUT) == PYCAN_EXT_FRAME
    raw = receiver.recv_raw(FRAME_TIMEOUT)
    assert raw == PYCAN_STD_FRAME
    frame = unpack_frame(raw)
    assert (frame.can_id, frame.extended, frame.data) == (0x123, False, bytes.fromhex("deadbe"))


def test_raw_socket_send_is_received_by_python_can(can_interface, raw_can):
    sender = raw_can()
    only_ext = [{"can_id": 0x18FF50E5, "can_mask": 0x1FFFFFFF, "extended": True}]
    with can.Bus(interface="socketcan", channel=can_interface, can_filters=only_ext) as bus:
        sender.send_raw(EXT_FRAME)
        msg = bus.recv(FRAME_TIMEOUT)
    assert msg is not None
    assert (msg.arbitration_id, msg.is_extended_id, msg.dlc) == (0x18FF50E5, True, 8)
    assert bytes(msg.data) == bytes(range(1, 9))


# Two real rclpy processes: the talker publishes its text at 10 Hz until stopped; the listener
# prints the first text it receives as JSON with its timings, and exits. Both get the time the
# test started them (time.time(), same clock) to report how long rclpy takes to come up.
TALKER = """
import sys, time
launched = float(sys.argv[2])
import rclpy
from rclpy.executors import ExternalShutdownException
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node("vcan_smoke_talker")
pub = node.create_publisher(String, "vcan_smoke", 10)
print("node ready after %.3f s" % (time.time() - launched), flush=True)
msg = String(data=sys.argv[1])
try:
    while rclpy.ok():
        pub.publish(msg)
        rclpy.spin_once(node, timeout_sec=0.1)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
"""

LISTENER = """
import json, sys, time
launched = float(sys.argv[1])
import rclpy
from std_msgs.msg import String
imported = time.time()
rclpy.init()
node = rclpy.create_node("vcan_smoke_listener")
ready = time.time()
got = []
node.create_subscription(String, "vcan_smoke", lambda m: got.append((time.time(), m.data)), 10)
deadline = time.monotonic() + float(sys.argv[2])
while not got and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
if not got:
    sys.exit("listener: nothing received")
print(json.dumps({"text": got[0][1], "import_s": imported - launched, "node_s": ready - launched,
                  "first_message_s": got[0][0] - launched}), flush=True)
"""


def test_dds_message_between_two_processes():
    # Both processes inherit pytest's network namespace (only lo and the CAN interface) and get
    # a domain id of this test's own. Software-emulated VMs start rclpy slowly: generous wait.
    env = graph_env(new_domain_id())
    text = f"vcan smoke {time.time_ns()}"
    launched = time.time()
    talker = subprocess.Popen([sys.executable, "-c", TALKER, text, repr(launched)], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        listener = subprocess.run([sys.executable, "-c", LISTENER, repr(launched), "90"],
                                  env=env, capture_output=True, text=True, timeout=120)
    finally:
        talker.terminate()
        talker_out, _ = talker.communicate(timeout=30)
    assert listener.returncode == 0, listener.stdout + listener.stderr + talker_out
    result = json.loads(listener.stdout.strip().splitlines()[-1])
    assert result["text"] == text
    print(f"rclpy in a fresh process: import {result['import_s']:.2f} s, node ready "
          f"{result['node_s']:.2f} s, first message {result['first_message_s']:.2f} s after "
          f"start; talker: {talker_out.strip()}")


@pytest.mark.parametrize("can_id, extended", [(0x800, False), (0x20000000, True)])
def test_pack_frame_refuses_ids_out_of_range(can_id, extended):
    with pytest.raises(ValueError, match="does not fit"):
        pack_frame(can_id, b"", extended)
