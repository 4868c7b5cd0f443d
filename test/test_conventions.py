"""vmpc_ros.conventions: stamps and yaw (the reference values are closed forms: a stamp is
sec 10^9 + nanosec; the quaternion of a rotation by yaw about z is (0, 0, sin(yaw/2),
cos(yaw/2)))."""

from __future__ import annotations

import math

import pytest

from vmpc_ros import conventions as conv


@pytest.mark.parametrize("ns, parts", [(0, (0, 0)), (1, (0, 1)), (999_999_999, (0, 999_999_999)),
                                       (12_000_000_034, (12, 34)), (-1, (-1, 999_999_999))])
def test_stamp_parts_and_back(ns, parts):
    assert conv.stamp_parts(ns) == parts
    assert conv.stamp_ns(*parts) == ns


def test_seconds_are_read_as_a_stamp_is():
    ns = 1_734_000_123_456_789_012
    # sec + nanosec 1e-9 (the float a ROS stamp gives), not ns 1e-9 (which rounds differently)
    assert conv.ns_to_seconds(ns) == 1_734_000_123 + 456_789_012 * 1e-9
    assert conv.seconds_to_ns(1.25) == 1_250_000_000
    assert conv.seconds_to_ns(1.005) == 1_005_000_000  # 1.005e9 is 1004999999.99999988: rounded


@pytest.mark.parametrize("yaw", [0.0, 0.3, -1.2, 3.0, math.pi - 1e-9])
def test_yaw_quaternion_round_trip(yaw):
    x, y, z, w = conv.quaternion_of_yaw(yaw)
    assert (x, y) == (0.0, 0.0)
    assert (z, w) == pytest.approx((math.sin(yaw / 2), math.cos(yaw / 2)), abs=1e-15)
    assert conv.yaw_of_quaternion(x, y, z, w) == pytest.approx(yaw, abs=1e-12)
    # a scaled quaternion: the same yaw once normalized
    unit = conv.normalized_quaternion(3 * x, 3 * y, 3 * z, 3 * w)
    assert conv.yaw_of_quaternion(*unit) == pytest.approx(yaw, abs=1e-12)


def test_yaw_ignores_roll():
    # a roll of 0.4 rad about x, then a yaw of 0.7 about z: q = q_z(0.7) q_x(0.4)
    cy, sy, cr, sr = math.cos(0.35), math.sin(0.35), math.cos(0.2), math.sin(0.2)
    x, y, z, w = cy * sr, sy * sr, sy * cr, cy * cr
    assert conv.yaw_of_quaternion(x, y, z, w) == pytest.approx(0.7, abs=1e-12)


@pytest.mark.parametrize("q", [(0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 1e-7, 0.0),
                               (math.nan, 0.0, 0.0, 1.0), (0.0, 0.0, math.inf, 1.0)])
def test_normalized_quaternion_refuses_zero_and_non_finite(q):
    assert conv.normalized_quaternion(*q) is None
