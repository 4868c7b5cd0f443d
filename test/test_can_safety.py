"""The bridge's safety logic (vmpc_ros.can.supervisor), its receive monitor
(vmpc_ros.can.monitor), the MCU model of the emulator (vmpc_ros.can.mcu_model) and the
reconnecting link over python-can's in-process `virtual` bus (unit tests only: the real
SocketCAN is exercised in test/vcan/). Times are chosen by the tests; expected values follow
from the rules in each module's docstring."""

import math

import pytest

from vmpc_ros.can.codec import ActuatorRequest, Frame, McuCodec, McuFeedback
from vmpc_ros.can.link import CanLink
from vmpc_ros.can.mcu_model import McuModel, McuModelParams
from vmpc_ros.can.monitor import ReceiveMonitor
from vmpc_ros.can.supervisor import CommandSupervisor, SafetyLimits
from vmpc_ros.core.params import config_dir

LIMITS = SafetyLimits(max_steer=0.45, max_steer_rate=0.8, max_speed=20.0, command_timeout=0.2,
                      feedback_timeout=0.1)
FB_OK = McuFeedback(0.05, 3.0, "auto", True, True, (), 0)


@pytest.fixture
def sup():
    s = CommandSupervisor(LIMITS)
    s.on_feedback(FB_OK, 0.0)
    return s


def test_no_feedback_enables_nothing_then_holds_the_measured_angle():
    s = CommandSupervisor(LIMITS)
    s.on_command(0.1, 5.0, 0.0)
    d = s.decide(0.0)
    assert (d.state, d.reason) == ("error", "no MCU feedback yet")
    # the wheel's angle is unknown: no steering target is enabled (not 0 rad)
    assert d.request == ActuatorRequest(0.0, 0.0, False, False, True)
    # the first feedback says the wheel is at 0.3 rad: the target starts there, not at 0
    s.on_feedback(McuFeedback(0.3, 0.0, "standby", False, False, (), 0), 0.01)
    s.on_command(0.1, 5.0, 0.01)
    d = s.decide(0.02)
    assert d.state == "tracking"
    assert d.request.steer == pytest.approx(0.3 - 0.8 * 0.02, abs=1e-12)


def test_tracking_then_rate_limited(sup):
    sup.on_command(0.0, 5.0, 0.0)
    assert sup.decide(0.0).request.steer == pytest.approx(0.05)  # dt = 0: the measured angle
    sup.on_feedback(FB_OK, 0.02)
    sup.on_command(0.3, 5.0, 0.02)
    d = sup.decide(0.02)
    # from 0.05 towards 0.3 at 0.8 rad/s for 0.02 s
    assert d.state == "tracking"
    assert d.request.steer == pytest.approx(0.05 + 0.016, abs=1e-12)
    assert d.request.speed == 5.0 and d.request.drive_enable and not d.request.stop_request


def test_clamps(sup):
    sup.on_command(-5.0, 99.0, 0.0)
    for i in range(200):  # 4 s: the rate limit no longer binds
        sup.on_feedback(FB_OK, i * 0.02)
        sup.on_command(-5.0, 99.0, i * 0.02)
        d = sup.decide(i * 0.02)
    assert d.request.steer == -0.45 and d.request.speed == 20.0
    sup.on_command(0.0, -3.0, 4.0)
    sup.on_feedback(FB_OK, 4.0)
    assert sup.decide(4.0).request.speed == 0.0


def test_nan_command_refused_and_ages_out(sup):
    sup.on_command(0.0, 5.0, 0.0)
    assert sup.on_command(math.nan, 5.0, 0.1) == "command not finite (steer nan, speed 5.0)"
    sup.on_feedback(FB_OK, 0.25)
    d = sup.decide(0.25)  # the last good command is 0.25 s old > 0.2 s
    assert d.state == "stopping"
    assert d.reason == "command 0.250 s old (timeout 0.2 s)"
    assert d.request == ActuatorRequest(pytest.approx(0.05), 0.0, True, True, True)


def test_stop_holds_last_sent_steering(sup):
    for i in range(50):
        sup.on_feedback(FB_OK, i * 0.02)
        sup.on_command(0.2, 5.0, i * 0.02)
        sent = sup.decide(i * 0.02).request.steer
    assert sent == pytest.approx(0.2)
    sup.on_feedback(FB_OK, 1.3)
    d = sup.decide(1.3)
    assert d.state == "stopping"
    assert d.request == ActuatorRequest(pytest.approx(0.2), 0.0, True, True, True)


def test_feedback_silent_then_back(sup):
    sup.on_command(0.0, 5.0, 0.15)
    d = sup.decide(0.15)
    assert (d.state, d.reason) == ("error", "MCU feedback silent for 0.150 s")
    assert not d.request.drive_enable and d.request.stop_request and d.request.speed == 0.0
    sup.on_feedback(FB_OK, 0.16)
    assert sup.decide(0.16).state == "tracking"


def test_stop_faults(sup):
    sup.on_command(0.0, 5.0, 0.0)
    sup.on_feedback(McuFeedback(0.05, 3.0, "fault", True, True, ("DriveFault",), 1), 0.0)
    d = sup.decide(0.0)
    assert (d.state, d.reason) == ("error", "MCU fault: DriveFault")
    assert d.request.stop_request and d.request.drive_enable
    # CommandTimeout is the MCU's report, not a reason to stop once commands flow again
    sup.on_feedback(McuFeedback(0.05, 3.0, "stopping", True, True, ("CommandTimeout",), 2), 0.02)
    assert sup.decide(0.02).state == "tracking"


def test_limits_validated():
    with pytest.raises(ValueError, match="command_timeout = 0.0 must be finite and > 0"):
        SafetyLimits(0.45, 0.8, 20.0, 0.0, 0.1)


# -- receive monitor ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def codec():
    return McuCodec(config_dir() / "mcu_chassis.dbc")


def test_monitor_classifies(codec):
    mon = ReceiveMonitor(codec)
    fb = [codec.encode_feedback(FB_OK, c) for c in range(4)]
    assert mon.on_frame(0x210, fb[0].data) == FB_OK
    assert mon.on_frame(0x210, fb[1].data).counter == 1
    assert mon.on_frame(0x210, fb[1].data) is None            # repeated counter: stale
    assert mon.on_frame(0x210, fb[3].data).counter == 3       # skipped 2: taken, counted
    assert mon.on_frame(0x123, b"\x00" * 8) is None
    assert mon.on_frame(0x210, b"\x00" * 8, is_extended_id=True) is None
    assert mon.on_frame(0x210, fb[0].data[:5]) is None
    assert mon.on_frame(0x210, fb[0].data[:7] + b"\x00") is None
    assert mon.on_frame(0x20000004, b"", is_error_frame=True) is None
    c = mon.counters()
    assert (c.frames, c.feedback, c.unknown, c.malformed, c.counter_errors, c.error_frames) \
        == (9, 3, 2, 2, 2, 1)


# -- MCU model ------------------------------------------------------------------------------

def test_mcu_model_tracks_and_times_out():
    m = McuModel(McuModelParams(steer_time_constant=0.05, max_steer_rate=0.8))
    for i in range(100):  # 1 s of commands at 100 Hz
        m.on_command(ActuatorRequest(0.2, 2.0, True, True, False), i)
        m.step(0.01)
    assert m.steer == pytest.approx(0.2, abs=1e-3)
    assert m.speed == pytest.approx(1.5, abs=1e-9)  # 1.5 m/s^2 for 1 s
    assert m.feedback(0).mode == "auto" and m.feedback(0).faults == ()
    for _ in range(20):  # 0.2 s without commands (timeout 0.1 s)
        m.step(0.01)
    fb = m.feedback(1)
    assert "CommandTimeout" in fb.faults and fb.mode == "stopping"
    assert m.steer == pytest.approx(0.2, abs=1e-3)          # held
    # the last command is followed until 0.1 s have passed since it (9 more steps at
    # +1.5 m/s^2), then 11 steps at -3 m/s^2
    assert m.speed == pytest.approx(1.5 + 9 * 0.015 - 11 * 0.03, abs=1e-9)


def test_mcu_model_repeated_counter_dropped():
    m = McuModel()
    m.on_command(ActuatorRequest(0.1, 1.0, True, True, False), 7)
    m.on_command(ActuatorRequest(0.3, 1.0, True, True, False), 7)
    assert (m.commands, m.dropped) == (1, 1)
    assert "CommandChecksumError" in m.feedback(0).faults


# -- link over the virtual bus ---------------------------------------------------------------

def test_link_virtual_round_trip_and_reopen():
    a = CanLink("virtual", "unit-test-link", receive_own_messages=False)
    b = CanLink("virtual", "unit-test-link")
    assert b.recv(0.0) is None  # opens b before a sends
    assert a.send(Frame(0x110, bytes(range(8))))
    msg = b.recv(1.0)
    assert (msg.arbitration_id, bytes(msg.data)) == (0x110, bytes(range(8)))
    t = [0.0]
    bad = CanLink("no-such-interface", "x", backoff_initial=0.1, backoff_max=0.4,
                  clock=lambda: t[0])
    assert not bad.send(Frame(1, b"")) and bad.failures == 1
    assert not bad.send(Frame(1, b"")) and bad.failures == 1  # within the backoff: no retry
    t[0] = 0.11
    assert not bad.send(Frame(1, b"")) and bad.failures == 2
    assert "open no-such-interface:x" in bad.status().last_error
    a.close(), b.close()


def test_mcu_model_takes_over_a_rolling_vehicle():
    m = McuModel()
    m.measure_speed(4.0)
    m.on_command(ActuatorRequest(0.0, 4.2, True, True, False), 0)
    m.step(0.02)
    assert m.speed == pytest.approx(4.0 + 1.5 * 0.02)  # from the measured speed, not from 0
    m.measure_speed(3.0)                                 # later measurements: feedback only
    assert m.speed == pytest.approx(4.03) and m.feedback(1).speed == 3.0
