"""The controller's odometry and command in serialized form (vmpc_ros.ros.control_cdr).

Reference values: rclpy's own serialization (rclpy.serialization, the rmw's CDR: what the node
receives and what a subscriber of `command` decodes) and rosbags' CDR reader (what a bag of the
command is read with); the decoded values must be the message's bit for bit (a float64 is
copied, not computed).
"""

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

from vmpc_ros.nodes.vmpc_controller import command_bytes
from vmpc_ros.ros import control_cdr as cc, interfaces as ifc
from vmpc_ros.ros.cdr import CdrError

ROSBAGS = get_typestore(Stores.ROS2_JAZZY)


def random_odometry(rng, frame="map", child="base_link"):
    m = Odometry()
    m.header.stamp = Time(sec=int(rng.integers(0, 2**31 - 1)),
                          nanosec=int(rng.integers(0, 10**9)))
    m.header.frame_id, m.child_frame_id = frame, child
    v = rng.normal(0.0, 100.0, 85)
    p, q = m.pose.pose.position, m.pose.pose.orientation
    p.x, p.y, p.z, q.x, q.y, q.z, q.w = v[:7]
    m.pose.covariance = v[7:43]
    tw = m.twist.twist
    tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z = v[43:49]
    m.twist.covariance = v[49:85]
    return m, v


@pytest.mark.parametrize("frame, child", [("map", "base_link"), ("", ""), ("m", "b"),
                                          ("odom_frame_x", "c"), ("abc", "base_footprint_7")])
def test_odometry_is_read_as_rclpy_serializes_it(frame, child):
    # frame ids of every length modulo 8 move the float64 block to another alignment
    rng = np.random.default_rng(len(frame) * 31 + len(child))
    for _ in range(5):
        m, v = random_odometry(rng, frame, child)
        stamp, values = cc.odometry(serialize_message(m))
        assert stamp == m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        assert values == tuple(v.tolist())
        assert values[cc.X] == m.pose.pose.position.x and values[cc.Y] == m.pose.pose.position.y
        assert (values[cc.QX], values[cc.QY], values[cc.QZ], values[cc.QW]) == (
            m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
            m.pose.pose.orientation.w)
        assert (values[cc.VX], values[cc.VY], values[cc.WZ]) == (
            m.twist.twist.linear.x, m.twist.twist.linear.y, m.twist.twist.angular.z)
        assert values[cc.POSE_COVARIANCE] == tuple(m.pose.covariance.tolist())
        assert values[cc.TWIST_COVARIANCE] == tuple(m.twist.covariance.tolist())


def test_the_message_fallback_gives_the_same_values():
    # odometry_of_message reads a message rclpy deserialized (the fallback for bytes odometry()
    # cannot read): bit for bit what odometry() reads from the same message's bytes
    rng = np.random.default_rng(7)
    for _ in range(5):
        m, v = random_odometry(rng)
        assert cc.odometry_of_message(m) == cc.odometry(serialize_message(m))
        assert cc.odometry_of_message(m)[1] == tuple(v.tolist())


def test_a_non_finite_value_is_read_as_it_is():
    # the loop refuses it (odom_sample); the decoder must not hide it
    m, _ = random_odometry(np.random.default_rng(1))
    m.pose.pose.position.x = math.nan
    m.twist.twist.linear.x = math.inf
    _, values = cc.odometry(serialize_message(m))
    assert math.isnan(values[cc.X]) and values[cc.VX] == math.inf


def test_bytes_that_are_not_an_odometry_are_refused():
    data = serialize_message(random_odometry(np.random.default_rng(2))[0])
    for bad, match in ((data[:-1], "end inside"), (data[:30], "inside|does not fit"),
                       (b"\x01\x00" + data[2:], "not little-endian"), (b"\x00", "not a serial")):
        with pytest.raises(CdrError, match=match):
            cc.odometry(bad)


def test_command_bytes_are_the_serialized_command():
    template = serialize_message(ifc.command_to_msg(ifc.Command(0.0, 0.0), Time()))
    out = cc.CommandBytes(template)
    rng = np.random.default_rng(4)
    for steer, speed in [(0.0, 0.0), (-0.5236, 45.0), *rng.normal(0.0, 1.0, (10, 2)).tolist()]:
        sec, nanosec = int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))
        data = out.set(sec, nanosec, steer, speed)
        msg = ifc.command_to_msg(ifc.Command(steer, speed), Time(sec=sec, nanosec=nanosec))
        # serialize_message pads the end to 8 bytes and leaves the padding undefined (inside
        # too); a published message ends with its last field: 120 bytes, as a normally
        # published command arrives, with the padding zero
        assert len(data) == 120 and len(serialize_message(msg)) == 124
        assert data == cc.CommandBytes(serialize_message(msg)).set(sec, nanosec, steer, speed)
        assert data[26:28] == b"\0\0"  # after "base_link\0" (offset 16 + 10), to 4 bytes
        back = deserialize_message(data, JointState)
        assert (back.header.stamp.sec, back.header.stamp.nanosec) == (sec, nanosec)
        assert ifc.command_from_msg(back) == ifc.Command(steer, speed)
        # a bag reader (rosbags, the recorder's library) checks the size exactly
        rb = ROSBAGS.deserialize_cdr(data, "sensor_msgs/msg/JointState")
        assert (rb.position[0], rb.velocity[1]) == (steer, speed)


def test_the_node_publishes_bytes_on_this_middleware():
    assert command_bytes() is not None


def test_a_template_that_is_not_a_two_joint_command_is_refused():
    m = ifc.command_to_msg(ifc.Command(0.1, 2.0), Time())
    m.position = [0.1, 0.0, 0.0]
    with pytest.raises(CdrError, match="3 position values"):
        cc.CommandBytes(serialize_message(m))
