"""Node parameters (vmpc_ros.ros.parameters): the rclpy descriptor derived from a ParamSpec."""

from __future__ import annotations

import math

from vmpc_ros.core.params import ParamSpec
from vmpc_ros.ros.parameters import descriptor


def test_the_descriptor_is_derived_from_the_spec():
    d = descriptor(ParamSpec("max_decel", 3.0, "deceleration limit", "m/s^2", 0.05, 10.0))
    assert d.description == "deceleration limit [m/s^2]" and not d.read_only
    (r,) = d.floating_point_range
    assert (r.from_value, r.to_value, r.step) == (0.05, 10.0, 0.0) and not d.integer_range
    d = descriptor(ParamSpec("min_points", 3, "fewest points", "points", 3, 1e7, read_only=True))
    (r,) = d.integer_range
    assert (r.from_value, r.to_value, r.step) == (3, 10_000_000, 1) and d.read_only
    # an exclusive low: the next float above it (5e-324 above 0, the smallest subnormal
    # double), the next integer for an integer
    d = descriptor(ParamSpec("weight", 1.0, "R", "1/rad^2", 0.0, 1e12, low_inclusive=False))
    assert d.floating_point_range[0].from_value == 5e-324 == math.nextafter(0.0, 1.0)
    d = descriptor(ParamSpec("n", 2, "count", "", 0, 9, low_inclusive=False))
    assert d.integer_range[0].from_value == 1
    # no range for a bool, a string or an unbounded number; no unit, no brackets
    for spec in (ParamSpec("lockstep", False, "lockstep", "", 0, 1),
                 ParamSpec("frame_id", "map", "frame"), ParamSpec("x", 0.0, "x")):
        d = descriptor(spec)
        assert not d.floating_point_range and not d.integer_range
        assert d.description == spec.description
