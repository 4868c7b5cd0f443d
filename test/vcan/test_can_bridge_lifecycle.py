"""can_bridge's lifecycle on a real SocketCAN interface: nothing on the bus while unconfigured
or inactive, commands only while active, and a deactivate's last frames are the stop frames.

A bridge of its own with `autostart: false`, its transitions requested over DDS through its
lifecycle services (~/change_state, ~/get_state), the MCU played by FakeMcu (test/vcan/bus.py)
from a raw socket, the frames read with the kernel's timestamps (test/vcan/bus.py) and compared
with frames packed by hand (test/can_frames.py). CAN times slowed by SCALE as in
test_can_bridge.py (whose start_bridge this uses). Windows of silence are counted in the fake
MCU's feedback frames on the wire (the bus's time), not in the test's sleeps.
"""

from __future__ import annotations

import time

from lifecycle_msgs.msg import Transition

from can_frames import COMMAND_ID, FEEDBACK_ID, HEARTBEAT_ID, command_bytes
from ros_graph import Lifecycle, new_domain_id, test_node
from vcan.bus import Diagnostics, Frames, until
from vcan.raw_socket import exact_id_filter
from vcan.test_can_bridge import (
    FAKE_STEER_RAW,
    SPEED,
    STARTUP,
    STEER,
    command_frames,
    command_publisher,
    expect_counter_sequence,
    fake_mcu,
    start_bridge,
    stopped,
)

QUIET = 10  # feedback frames (10 of the slowed periods, 1 s) of a window that must stay silent


def feedback_after(frames, t: float, count: int, timeout: float = 60.0) -> float:
    """Wait until the fake MCU has put `count` feedback frames on the bus after `t`; returns
    the time of the last of them."""
    assert until(lambda: frames.count(FEEDBACK_ID, t) >= count, timeout)
    return frames.of(FEEDBACK_ID, t)[count - 1][0]


def test_lifecycle_inactive_sends_nothing_and_deactivate_stops(can_interface, tmp_path):
    domain = new_domain_id()
    frames = Frames(can_interface, [exact_id_filter(i)
                                    for i in (COMMAND_ID, HEARTBEAT_ID, FEEDBACK_ID)])
    mcu = fake_mcu(can_interface, steer_raw=FAKE_STEER_RAW)
    bridge = start_bridge(can_interface, domain, tmp_path, "-p", "autostart:=false")
    cmds = None
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node, "can_bridge")
            t0 = time.monotonic()
            life = Lifecycle(node, "can_bridge", STARTUP)
            print(f"bridge's lifecycle services up {time.monotonic() - t0:.1f} s after start")
            assert life.state() == "unconfigured"
            cmds = command_publisher(node, STEER, SPEED)  # commands all along: taken only
            #                                                while active
            assert until(lambda: diag.value("lifecycle_state") == "unconfigured", STARTUP)
            t_unconfigured = time.monotonic()
            feedback_after(frames, t_unconfigured, QUIET)
            assert life.set(Transition.TRANSITION_CONFIGURE), bridge.log()[-2000:]
            assert life.state() == "inactive"
            # the receiving thread runs while inactive: the MCU's frames are counted
            assert until(lambda: diag.value("lifecycle_state") == "inactive"
                         and int(diag.value("feedback_frames", "0")) > 0, 60.0), bridge.log()
            t_inactive = time.monotonic()
            t_quiet_end = feedback_after(frames, t_inactive, QUIET)
            # unconfigured, then configured and inactive: no frame of the bridge at all
            assert command_frames(frames, t_unconfigured, t_quiet_end) == []
            assert frames.of(HEARTBEAT_ID, t_unconfigured, t_quiet_end) == []

            assert life.set(Transition.TRANSITION_ACTIVATE), bridge.log()[-2000:]
            t_active = time.monotonic()
            assert life.state() == "active"
            # tracking frames (StopRequest 0) once the commands come through
            assert until(lambda: any(not stopped(f) for _, f in command_frames(
                frames, t_active)), 60.0), bridge.log()[-2000:]
            assert until(lambda: frames.count(HEARTBEAT_ID, t_active) > 0, 30.0)

            t_request = time.monotonic()
            assert life.set(Transition.TRANSITION_DEACTIVATE), bridge.log()[-2000:]
            t_deactivated = time.monotonic()
            assert life.state() == "inactive"
            t_end = feedback_after(frames, t_deactivated, QUIET)
            sent = command_frames(frames, t_active, t_end)
            datas = [bytes(f.data) for _, f in sent]
            # the last two: stop request, speed 0, both enabled, the steering held at the
            # last target sent (the frame before them), in sequence and with their checksums
            # (packed by hand)
            steer_raw = int.from_bytes(datas[-3][0:2], "little", signed=True)
            for d in datas[-2:]:
                assert d == command_bytes(steer_raw, 0, 0b111, d[6]), datas[-3:]
            expect_counter_sequence(datas)
            # the stop frames are the deactivate's: sent between its request and its answer
            assert t_request <= sent[-2][0] and sent[-1][0] <= t_deactivated
            # then nothing, although the commands keep coming: no command, no heartbeat
            assert frames.of(HEARTBEAT_ID, sent[-1][0] + 1e-6, t_end) == []
            assert until(lambda: diag.value("lifecycle_state") == "inactive", 30.0)
            cmds.stop()
            # leaving while inactive (SIGINT: the shutdown transition) sends nothing either
            assert bridge.stop() == 0, bridge.log()[-2000:]
            t_left = time.monotonic()
            feedback_after(frames, t_left, 3)
            assert command_frames(frames, sent[-1][0] + 1e-6) == []
            print(f"deactivate: stop frames {sent[-2][0] - t_request:.3f} s after the request, "
                  f"answered {t_deactivated - t_request:.3f} s after it; {len(sent)} command "
                  "frames while active")
    finally:
        if cmds is not None:
            cmds.stop()
        mcu.stop()
        frames.stop()
        bridge.stop()
