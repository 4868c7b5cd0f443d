"""Node parameters (vmpc_ros.ros.parameters): the rclpy descriptor derived from a ParamSpec;
a live change validated in the on-set callback and applied in the post-set callback."""

from __future__ import annotations

import math

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter

from vmpc_ros.core.params import ParamSpec
from vmpc_ros.ros.parameters import applier, declare_all, descriptor, handle_changes, validator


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


@pytest.fixture
def node():
    """A bare node in its own context (run-isolated: loopback only)."""
    context = Context()
    rclpy.init(context=context)
    n = Node("parameters_test", context=context)
    yield n
    n.destroy_node()
    rclpy.try_shutdown(context=context)


SPECS = (ParamSpec("max_decel", 3.0, "deceleration limit", "m/s^2", 0.05, 10.0),
         ParamSpec("faults", "", "fault bits"),
         ParamSpec("channel", "can0", "CAN channel", read_only=True))


def test_a_change_is_validated_on_set_and_applied_post_set(node):
    """The on-set callback only validates; the node's apply runs once rclpy has stored the
    values (post-set), and never for a refused set."""
    declare_all(node, SPECS)
    checked, applied = [], []

    def check(new):
        checked.append((dict(new), node.get_parameter("faults").value))
        return "unknown fault bit(s) X" if new.get("faults") == "X" else None

    def apply(new):  # what the node holds when apply runs: the new values already
        applied.append((dict(new), {k: node.get_parameter(k).value for k in new}))

    handle_changes(node, SPECS, check, apply)
    (ok,) = node.set_parameters([Parameter("max_decel", value=2.0)])
    assert ok.successful
    assert checked == [({"max_decel": 2.0}, "")]
    assert applied == [({"max_decel": 2.0}, {"max_decel": 2.0})]
    # refused by the node's check: not stored, not applied, the reason returned
    (bad,) = node.set_parameters([Parameter("faults", value="X")])
    assert not bad.successful and bad.reason == "unknown fault bit(s) X"
    assert node.get_parameter("faults").value == "" and len(applied) == 1
    # an atomic set: one check and one apply with every value, or none of them
    res = node.set_parameters_atomically([Parameter("max_decel", value=1.0),
                                          Parameter("faults", value="X")])
    assert not res.successful and node.get_parameter("max_decel").value == 2.0
    assert len(applied) == 1
    res = node.set_parameters_atomically([Parameter("max_decel", value=1.0),
                                          Parameter("faults", value="DriveFault")])
    assert res.successful
    assert applied[-1] == ({"max_decel": 1.0, "faults": "DriveFault"},
                           {"max_decel": 1.0, "faults": "DriveFault"})


def test_the_validator_refuses_by_spec_read_only_and_use_sim_time(node):
    """Refusals that never reach the node's check: the spec's range (ParamSpec.problem's
    message; through the node, rclpy's check of the descriptor range refuses such a value
    first), read-only, a live use_sim_time change (its current value is a no-op, accepted)."""
    declare_all(node, SPECS)
    seen = []
    on_set = validator(SPECS, lambda new: seen.append(new), node)
    assert on_set([Parameter("max_decel", value=math.nan)]).reason == \
        "max_decel = nan is out of range [0.05, 10] m/s^2"
    assert on_set([Parameter("channel", value="vcan0")]).reason == "channel is read-only"
    res = on_set([Parameter("use_sim_time", value=True)])
    assert not res.successful and res.reason == ("use_sim_time cannot change on a running "
                                                 "node (restart it with -p use_sim_time:=true)")
    assert on_set([Parameter("use_sim_time", value=False)]).successful
    assert seen == []  # nothing got past the specs (the no-op use_sim_time is not the node's)
    # applier: only the spec'd names reach apply
    got = []
    applier(SPECS, got.append)([Parameter("use_sim_time", value=False),
                                Parameter("max_decel", value=4.0)])
    assert got == [{"max_decel": 4.0}]


def test_the_mcu_emulator_applies_nothing_of_a_refused_set():
    """mcu_emulator on python-can's in-process virtual bus: a fault bit the DBC does not have
    is refused with the reason; in an atomic set of a good fault bit and an unknown enable,
    neither is applied (both are validated before anything changes)."""
    from vmpc_ros.nodes.mcu_emulator import McuEmulatorNode
    rclpy.init(args=["--ros-args", "-p", "interface:=virtual", "-p", "channel:=test_parameters"])
    n = None
    try:
        n = McuEmulatorNode()
        (res,) = n.set_parameters([Parameter("faults", value="DriveFault,Bogus")])
        assert not res.successful
        assert res.reason == ("unknown fault bit(s) Bogus (the DBC has SteerFault, DriveFault, "
                              "EmergencyStop, CommandTimeout, CommandChecksumError)")
        assert n.model.feedback(0).faults == () and n.get_parameter("faults").value == ""
        res = n.set_parameters_atomically([Parameter("faults", value="DriveFault"),
                                           Parameter("drop_enables", value="brake")])
        assert not res.successful and res.reason == "unknown actuator(s) ['brake'] (steer, drive)"
        assert n.model.feedback(0).faults == ()   # the good fault bit was not applied either
        (res,) = n.set_parameters([Parameter("faults", value="DriveFault, EmergencyStop")])
        assert res.successful
        assert n.model.feedback(0).faults == ("DriveFault", "EmergencyStop")
    finally:
        if n is not None:
            n.destroy_node()
        rclpy.try_shutdown()


@pytest.mark.parametrize("faults, unknown", [("Bogus", "Bogus"),
                                             ("DriveFault,EStop", "EStop")])
def test_the_mcu_emulator_refuses_unknown_faults_at_start(faults, unknown):
    """An unknown fault name at start-up (a params file, -p) is refused as a live set is: one
    line on stderr naming the parameter, its value and the DBC's fault bits (the allowed
    names, config/mcu_chassis.dbc's MCU_FEEDBACK byte 5), exit code 1, no traceback."""
    import subprocess
    import sys
    from pathlib import Path

    from ros_graph import graph_env, new_domain_id
    exe = Path(sys.executable).parent / "mcu_emulator"
    out = subprocess.run([str(exe), "--ros-args", "-p", "interface:=virtual",
                          "-p", "channel:=test_faults_at_start", "-p", f"faults:={faults}"],
                         env=graph_env(new_domain_id()), capture_output=True, text=True,
                         timeout=60, stdin=subprocess.DEVNULL)
    assert out.returncode == 1, out.stderr
    assert out.stderr.strip().splitlines() == [
        f"mcu_emulator: faults = {faults!r}: unknown fault bit(s) {unknown} (the DBC has "
        "SteerFault, DriveFault, EmergencyStop, CommandTimeout, CommandChecksumError)"]
