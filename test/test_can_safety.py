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


# -- stop faults, one by one and combined (which rule wins) ---------------------------------

def _fb(faults=(), mode="auto", steer=0.05, steer_enabled=True, drive_enabled=True):
    return McuFeedback(steer, 3.0, mode, steer_enabled, drive_enabled, tuple(faults), 0)


def _tracking(sup, steer=0.2, until=1.0):
    """Track a command of `steer` rad at 5 m/s every 20 ms up to `until` s."""
    n = round(until / 0.02)
    for i in range(n + 1):
        sup.on_feedback(FB_OK, i * 0.02)
        sup.on_command(steer, 5.0, i * 0.02)
        d = sup.decide(i * 0.02)
    assert d.state == "tracking"
    return d


@pytest.mark.parametrize("fault", ["SteerFault", "DriveFault", "EmergencyStop"])
def test_each_stop_fault_stops(sup, fault):
    # the default stop_faults of SafetyLimits: the bridge's own rules, not a test's list
    _tracking(sup)
    sup.on_feedback(_fb([fault], "fault"), 1.0)
    sup.on_command(0.2, 5.0, 1.0)
    d = sup.decide(1.02)
    assert (d.state, d.reason) == ("error", f"MCU fault: {fault}")
    # rule 4: stop, speed 0, steering held at the last target (0.2 rad), drive enabled
    assert d.request == ActuatorRequest(pytest.approx(0.2), 0.0, True, True, True)
    sup.on_feedback(_fb(), 1.04)
    assert sup.decide(1.04).state == "tracking"  # the fault cleared: not latched


@pytest.mark.parametrize("fault", ["CommandTimeout", "CommandChecksumError"])
def test_report_only_faults_do_not_stop(sup, fault):
    sup.on_command(0.0, 5.0, 0.0)
    sup.on_feedback(_fb([fault]), 0.0)
    assert sup.decide(0.0).state == "tracking"


def test_combined_stop_faults_all_named(sup):
    sup.on_command(0.0, 5.0, 0.0)
    sup.on_feedback(_fb(["SteerFault", "DriveFault", "EmergencyStop", "CommandTimeout"],
                        "fault"), 0.0)
    d = sup.decide(0.0)
    assert (d.state, d.reason) == ("error", "MCU fault: SteerFault, DriveFault, EmergencyStop")
    assert d.request.stop_request and d.request.speed == 0.0


def test_fault_beats_stale_command(sup):
    # rule 4 before rule 5: a fault with a stale command is "error", not "stopping"
    sup.on_command(0.0, 5.0, 0.0)
    sup.on_feedback(_fb(["EmergencyStop"], "fault"), 0.5)
    d = sup.decide(0.5)
    assert (d.state, d.reason) == ("error", "MCU fault: EmergencyStop")


def test_silent_feedback_beats_fault(sup):
    # rule 3 before rule 4: the last feedback had a fault, and it is 0.15 s old: silent wins,
    # so the drive is disabled (a silent MCU's braking cannot be relied on)
    sup.on_command(0.0, 5.0, 0.15)
    sup.on_feedback(_fb(["SteerFault"], "fault"), 0.0)
    d = sup.decide(0.15)
    assert (d.state, d.reason) == ("error", "MCU feedback silent for 0.150 s")
    assert not d.request.drive_enable and d.request.stop_request


def test_take_over_beats_fault(sup):
    # rule 2 before rule 4: a driver take-over with a fault bit enables nothing
    sup.on_command(0.0, 5.0, 0.0)
    sup.on_feedback(_fb(["DriveFault"], "manual_override", steer_enabled=False,
                        drive_enabled=False), 0.0)
    d = sup.decide(0.0)
    assert d.state == "disengaged"
    assert d.request == ActuatorRequest(pytest.approx(0.05), 0.0, False, False, True)


# -- driver take-over and lost enables -------------------------------------------------------

def test_manual_override_disengages_until_engage(sup):
    _tracking(sup)
    override = _fb(mode="manual_override", steer=-0.1, steer_enabled=False,
                   drive_enabled=False)
    sup.on_feedback(override, 1.02)
    sup.on_command(0.2, 5.0, 1.02)
    d = sup.decide(1.04)
    assert (d.state, d.reason) == ("disengaged", "MCU in manual_override (driver take-over)")
    # nothing enabled, stop requested, the target at the measured angle (the driver's)
    assert d.request == ActuatorRequest(pytest.approx(-0.1), 0.0, False, False, True)
    assert sup.disengagement.cause == "take_over" and not sup.engaged
    assert sup.engage(1.04) == "MCU still in manual_override"
    # the driver lets go: the MCU is in standby, commands keep coming, feedback is fresh:
    # the bridge stays disengaged (never by itself), for as long as nobody engages
    standby = _fb(mode="standby", steer=-0.1, steer_enabled=False, drive_enabled=False)
    for i in range(100):
        t = 1.06 + i * 0.02
        sup.on_feedback(standby, t)
        sup.on_command(0.2, 5.0, t)
        assert sup.decide(t).state == "disengaged"
    t = 3.1
    sup.on_feedback(standby, t)
    assert sup.engage(t) is None and sup.engaged
    sup.on_command(0.2, 5.0, t)
    d = sup.decide(t)
    assert d.state == "tracking"
    # the steering starts from the measured -0.1 rad (not the 0.2 rad sent before the
    # take-over) and moves 0.8 rad/s x the time since the last frame (3.04 s)
    assert d.request.steer == pytest.approx(-0.1 + 0.8 * 0.06, abs=1e-12)
    d = sup.decide(t + 0.02)
    assert d.request.steer == pytest.approx(-0.1 + 0.8 * 0.08, abs=1e-12)
    # the MCU raises its enables within enable_timeout (0.5 s): no disengage
    sup.on_feedback(_fb(steer=-0.08), t + 0.04)
    assert sup.decide(t + 0.04).state == "tracking" and sup.engaged


@pytest.mark.parametrize("lost", ["steer", "drive"])
def test_enable_lost_disengages(sup, lost):
    _tracking(sup)  # both enables asked for since t = 0
    fb = _fb(steer_enabled=lost != "steer", drive_enabled=lost != "drive")
    sup.on_feedback(fb, 1.02)
    d = sup.decide(1.04)
    signal = {"steer": "SteerEnabled", "drive": "DriveEnabled"}[lost]
    assert (d.state, d.reason) == ("disengaged", f"MCU reports {signal} 0 although asked for "
                                   "1.020 s")
    assert sup.disengagement.cause == "enable_lost"
    assert not (d.request.steer_enable or d.request.drive_enable) and d.request.speed == 0.0
    sup.on_feedback(FB_OK, 1.06)      # the enable is back: still disengaged
    assert sup.decide(1.06).state == "disengaged"


def test_enable_off_within_enable_timeout_is_not_lost():
    # after the first feedback the bridge asks for both enables; the MCU's feedback still
    # shows them off for up to 0.5 s (its state before it saw the request): no disengage
    s = CommandSupervisor(LIMITS)
    standby = _fb(mode="standby", steer_enabled=False, drive_enabled=False)
    s.on_feedback(standby, 0.0)
    s.on_command(0.0, 5.0, 0.0)
    assert s.decide(0.0).state == "tracking"       # asked for since 0.0
    s.on_feedback(standby, 0.5)
    assert s.engaged
    s.on_feedback(standby, 0.52)                    # 0.52 s > enable_timeout
    assert not s.engaged and s.disengagement.reason == \
        "MCU reports SteerEnabled 0 although asked for 0.520 s"


def test_drive_disabled_by_the_bridge_is_not_lost(sup):
    # the bridge itself disabled the drive (silent MCU): the MCU's "drive off" afterwards is
    # its answer, not a lost enable; the timer restarts when the bridge asks again
    _tracking(sup)
    d = sup.decide(1.2)                             # feedback 0.2 s old: drive disabled
    assert not d.request.drive_enable
    sup.on_feedback(_fb(drive_enabled=False), 1.22)
    assert sup.decide(1.22).request.drive_enable    # asked again from 1.22
    sup.on_feedback(_fb(drive_enabled=False), 1.7)  # 0.48 s later: within enable_timeout
    assert sup.engaged


def test_engage_refused_without_fresh_feedback():
    s = CommandSupervisor(LIMITS, engaged=False)
    assert s.engage(0.0) == "no MCU feedback yet"
    s.on_feedback(_fb(mode="standby", steer_enabled=False, drive_enabled=False), 0.0)
    d = s.decide(0.0)
    assert (d.state, d.reason) == ("disengaged", "not engaged at start (call engage)")
    assert s.engage(0.2) == "MCU feedback silent for 0.200 s"
    assert s.engage(0.05) is None and s.engaged


def test_disengage_on_request(sup):
    _tracking(sup)
    sup.disengage(1.0)
    d = sup.decide(1.02)
    assert (d.state, d.reason) == ("disengaged", "disengage requested")
    assert sup.disengagement.cause == "request"


# -- the stop frames of a leaving bridge -----------------------------------------------------

def test_stop_request_of_a_leaving_bridge(sup, codec):
    from can_frames import command_bytes
    _tracking(sup, steer=0.2)
    r = sup.stop_request()
    assert r == ActuatorRequest(pytest.approx(0.2), 0.0, True, True, True)
    # the bytes the node sends (its codec): 0.2 rad = 2000 x 0.0001, speed 0,
    # SteerEnable | DriveEnable | StopRequest
    assert codec.encode_command(r, 5).data == command_bytes(2000, 0, 0b111, 5)


def test_stop_request_before_feedback_and_when_disengaged(sup):
    assert CommandSupervisor(LIMITS).stop_request() == \
        ActuatorRequest(0.0, 0.0, False, False, True)
    _tracking(sup, steer=0.2)
    sup.on_feedback(_fb(mode="manual_override", steer=-0.1, steer_enabled=False,
                        drive_enabled=False), 1.02)
    # the driver has the vehicle: a leaving bridge must not enable (and brake) anything
    assert sup.stop_request() == ActuatorRequest(pytest.approx(-0.1), 0.0, False, False, True)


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


def test_mcu_model_manual_override_and_dropped_enable():
    m = McuModel()
    go = ActuatorRequest(0.2, 2.0, True, True, False)
    for i in range(50):
        m.on_command(go, i)
        m.step(0.02)
    steer, speed = m.steer, m.speed
    m.set_manual_override(True)
    for i in range(50, 60):  # 0.2 s: the frames still ask for 0.2 rad and 2 m/s
        m.on_command(ActuatorRequest(0.3, 2.0, True, True, False), i)
        m.step(0.02)
    fb = m.feedback(0)
    assert (fb.mode, fb.steer_enabled, fb.drive_enabled) == ("manual_override", False, False)
    assert m.steer == steer                                   # not driven by the host
    assert m.speed == pytest.approx(speed - 10 * 0.02 * 0.5)  # coasting at 0.5 m/s^2
    m.set_manual_override(False)
    m.drop_enables({"drive"})
    m.on_command(go, 60)
    m.step(0.02)
    fb = m.feedback(1)
    assert (fb.mode, fb.steer_enabled, fb.drive_enabled) == ("auto", True, False)
    with pytest.raises(ValueError, match="unknown actuator"):
        m.drop_enables({"brake"})
    # the check alone (the emulator's on-set callback): the same reason, nothing dropped
    assert m.drop_enables_problem({"brake", "steer"}) == \
        "unknown actuator(s) ['brake'] (steer, drive)"
    assert m.drop_enables_problem({"steer", "drive"}) is None
    assert m.enabled() == (True, False)


def test_mcu_model_takes_over_a_rolling_vehicle():
    m = McuModel()
    m.measure_speed(4.0)
    m.on_command(ActuatorRequest(0.0, 4.2, True, True, False), 0)
    m.step(0.02)
    assert m.speed == pytest.approx(4.0 + 1.5 * 0.02)  # from the measured speed, not from 0
    m.measure_speed(3.0)                                 # later measurements: feedback only
    assert m.speed == pytest.approx(4.03) and m.feedback(1).speed == 3.0


def test_restart_commanding_forgets_command_and_target_keeps_engagement(sup):
    """The bridge's activate after a pause (supervisor docstring): the command before the
    pause is not taken up again (even within command_timeout), the steering starts from the
    measured angle, and a disengagement stays."""
    sup.on_command(0.3, 5.0, 0.0)
    for i in range(1, 5):  # frames at 0.02 (dt 0: the measured angle), 0.04, 0.06, 0.08
        sup.on_feedback(FB_OK, i * 0.02)
        sup.decide(i * 0.02)
    # steering walks from 0.05 towards 0.3 at 0.8 rad/s: 0.016 per 0.02 s, 4 steps by 0.1 s
    assert sup.decide(0.1).request.steer == pytest.approx(0.05 + 4 * 0.016, abs=1e-12)
    sup.restart_commanding()
    d = sup.decide(0.11)  # 0.11 s after the command: fresh by its age, but forgotten
    assert (d.state, d.reason) == ("stopping", "no command yet")
    assert d.request == ActuatorRequest(0.05, 0.0, True, True, True)  # the measured angle
    sup.disengage(0.12)
    sup.restart_commanding()
    assert sup.decide(0.13).state == "disengaged"


def test_open_checked_names_the_bus():
    """The configure's bus check: a virtual bus opens; an interface python-can does not know
    fails with the interface and channel in the reason, counted, the link left closed."""
    good = CanLink("virtual", "unit-test-open-checked")
    assert good.open_checked() is None and good.status().up
    good.close()
    bad = CanLink("no-such-interface", "x")
    reason = bad.open_checked()
    assert reason.startswith("open no-such-interface:x: ") and bad.failures == 1
    assert not bad.status().up


def test_interface_problem_of_missing_and_up_interfaces():
    from vmpc_ros.can.link import interface_problem
    assert interface_problem("lo") is None  # up in every network namespace run-isolated makes
    assert interface_problem("nosuchcan0") == "interface nosuchcan0: No such device"
