"""can_bridge (and mcu_emulator) on a real SocketCAN interface, in real processes over DDS.

The bytes on the wire are read with a raw AF_CAN socket (test/vcan/raw_socket.py) and compared
with frames packed by hand (test/can_frames.py: struct + a CRC-8/SAE-J1850 written from its
definition), independently of the bridge's cantools codec.

Times are the kernel's timestamps of the frames, on the guest's monotonic clock
(test/vcan/bus.py), so the test process's own scheduling (it also runs DDS) does not enter
them. Each bound is the bridge's or the MCU's parameter (config/can_bridge.yaml: 20 ms frames,
command_timeout 0.2 s, feedback_timeout 0.1 s, reconnect backoff <= 2 s; the MCU's own command
timeout 0.1 s, config/mcu_chassis.dbc) plus, where a thread's scheduling enters, SLACK.
"""

from __future__ import annotations

import subprocess
import time

import pytest
from can_frames import (COMMAND_ID, FEEDBACK_ID, HEARTBEAT_ID, command_bytes, feedback_bytes,
                        heartbeat_bytes)
from ros_graph import NodeProcess, new_domain_id, set_parameters, test_node, wait_for
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from vcan.bus import (COMMAND_TIMEOUT_BIT, MODES, Commands, Diagnostics, FakeMcu, Frames,
                      call_trigger, feedback_fields, intervals, median_interval)
from vcan.raw_socket import CAN_ERR_FLAG, CAN_FRAME, RawCanSocket

from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.tools.can_bench import run_bench

STARTUP = 120.0     # s: a node's start in the software-emulated VM (5-13 s idle; a wait, not a bound)
PERIOD = 0.02       # s: the command frame's GenMsgCycleTime (config/mcu_chassis.dbc)
# s: how late a node's thread may run in the VM when it should send (its lateness), on top of
# the period it is due in: an allowance of 5 periods, not yet measured with the host busy
SLACK = 0.1
MCU_TIMEOUT = 0.1   # s: the MCU stops by itself when the command frame is missing this long
STAMP = 0.001       # s: the kernel stamps a frame during its send call, the bridge times its
#                     rules around that call: the two differ by less than this
STEER, SPEED = 0.1234, 3.0
STEER_RAW, SPEED_RAW = 1234, 300  # / 0.0001 rad, / 0.01 m/s (DBC scales)
LAST_SPEED, LAST_SPEED_RAW = 3.01, 301  # the last command's speed: marks its frame


def start_bridge(iface, domain, log_dir, *params):
    args = ["-p", f"channel:={iface}", "-p", "diagnostics_period:=0.2", *params]
    return NodeProcess("vmpc_can_bridge", domain, log_dir, *args)


def command_frames(frames, since=-float("inf"), until=float("inf")):
    return frames.of(COMMAND_ID, since, until)


def expect_counter_sequence(datas):
    counters = [d[6] for d in datas]
    for a, b in zip(counters, counters[1:]):
        assert b == (a + 1) % 16, f"AliveCounter not consecutive: {counters}"


def stopped(f) -> bool:
    return bool(f.data[4] & 0b100)


@pytest.fixture
def domain():
    return new_domain_id()


def test_wire_bytes_stop_and_silent_mcu(can_interface, domain, tmp_path):
    """Known command -> exact bytes; the frames' spacing and period; commands stop -> stop
    frames after command_timeout; the MCU falls silent -> drive disabled after
    feedback_timeout."""
    frames, mcu = Frames(can_interface), FakeMcu(can_interface, steer_raw=-1000)
    bridge = start_bridge(can_interface, domain, tmp_path)
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node, "can_bridge")
            assert wait_for(lambda: diag.latest is not None, STARTUP), bridge.log()
            cmds = Commands(node, STEER, SPEED)
            # the bridge needs the command: the steering target then ramps from the measured
            # -0.1 rad at 0.8 rad/s (vehicle_chassis.yaml) and reaches 0.1234 rad in 0.28 s
            # the first command needs the test's publisher discovered: a start-up wait
            assert wait_for(lambda: diag.value("state") == "tracking", STARTUP), bridge.log()
            t_tracking = time.monotonic()
            assert wait_for(lambda: len(command_frames(frames, t_tracking + 0.5)) >= 50, 20.0)
            cmds.stop(last_speed=LAST_SPEED)
            marked = lambda: [t for t, f in command_frames(frames)  # noqa: E731
                              if f.data[2:4] == LAST_SPEED_RAW.to_bytes(2, "little")]
            assert wait_for(lambda: marked(), 10.0)
            # 0.5 s of stop frames after the command timeout, then the MCU falls silent
            assert wait_for(lambda: len([f for _, f in command_frames(frames, marked()[0])
                                         if stopped(f)]) >= 25, 10.0)
            mcu.stop()
            t_silent = frames.of(FEEDBACK_ID)[-1][0]  # the last feedback frame on the wire
            assert wait_for(lambda: len([f for _, f in command_frames(frames, t_silent)
                                         if not f.data[4] & 0b010]) >= 10, 10.0)
            silent_level, silent_message = diag.level, diag.message
        frames.stop()
        t_silent = frames.of(FEEDBACK_ID)[-1][0]  # now that every frame has been read
        # before the command: the wheel stands at -0.1 rad (the fake MCU's feedback); no frame
        # may drive it elsewhere: steering disabled, or held at exactly -0.1 rad
        first_track = next(t for t, f in command_frames(frames) if not stopped(f))
        for t, f in command_frames(frames, until=first_track):
            if f.data[4] & 0b001:
                assert int.from_bytes(f.data[0:2], "little", signed=True) == -1000, f.data
        t_marker = marked()[0]
        tracking = [f.data for t, f in command_frames(frames, until=t_marker)][-26:-1]
        assert len(tracking) == 25
        for data in tracking:
            assert data == command_bytes(STEER_RAW, SPEED_RAW, 0b011, data[6])
        expect_counter_sequence(tracking)
        # spacing while tracking (commands every ~20 ms, each sent at once): no two frames
        # closer than half a period (the bridge's rule, counted from the end of a send, so it
        # holds however late its thread ran), no gap as long as the MCU's own timeout (the
        # vehicle would stop)
        times = [t for t, _ in command_frames(frames, t_tracking, t_marker)]
        gaps = intervals(times)
        print(f"tracking: {len(times)} frames, spacing {min(gaps) * 1e3:.1f}.."
              f"{max(gaps) * 1e3:.1f} ms, median {median_interval(times) * 1e3:.1f} ms")
        assert min(gaps) >= 0.5 * PERIOD - STAMP
        assert max(gaps) < MCU_TIMEOUT
        hb = frames.of(HEARTBEAT_ID, t_tracking, t_marker)
        assert hb[-1][1].data == heartbeat_bytes(1, hb[-1][1].data[2])  # HostState tracking
        # the periodic schedule (no commands: stop frames only): the median spacing is the
        # period, whatever a few late frames (the DBC: 20 ms, 100 ms the heartbeat)
        stop_times = [t for t, f in command_frames(frames, t_marker + 0.3, t_silent)]
        print(f"stop frames: median spacing {median_interval(stop_times) * 1e3:.2f} ms; "
              f"heartbeat {median_interval([t for t, _ in hb]) * 1e3:.2f} ms")
        assert median_interval(stop_times) == pytest.approx(PERIOD, abs=0.002)
        assert median_interval([t for t, _ in hb]) == pytest.approx(0.1, abs=0.005)
        # stop frames: speed 0, steering held at the last target, StopRequest, both enabled.
        # The first one: the marked command's frame left at most half a period after its
        # receipt (send_on_command), the timeout runs from the receipt, and a stop frame is
        # due within a period after it: [0.2 - 0.5 period, 0.2 + period] plus lateness
        after = command_frames(frames, t_marker)
        first_stop = next(t for t, f in after if stopped(f))
        print(f"first stop frame {first_stop - t_marker:.3f} s after the last command's")
        assert 0.2 - 0.5 * PERIOD - SLACK <= first_stop - t_marker <= 0.2 + PERIOD + SLACK
        stop = [f for t, f in after if first_stop <= t < t_silent]
        assert stop and all(f.data == command_bytes(STEER_RAW, 0, 0b111, f.data[6])
                            for f in stop)
        # MCU silent: DriveEnable 0 (steering held, stop requested) once the last feedback
        # is older than feedback_timeout (the bridge ages it from the same kernel stamp)
        first_disabled = next(t for t, f in command_frames(frames, t_silent)
                              if not f.data[4] & 0b010)
        print(f"drive disabled {first_disabled - t_silent:.3f} s after the last feedback")
        assert 0.1 - STAMP <= first_disabled - t_silent <= 0.1 + PERIOD + SLACK
        last = command_frames(frames)[-1][1]
        assert last.data == command_bytes(STEER_RAW, 0, 0b101, last.data[6])
        assert silent_level == 2 and "MCU feedback silent" in silent_message
    finally:
        assert bridge.alive(), bridge.log()
        bridge.stop()


def test_round_trip_with_emulator_faults_and_bridge_killed(can_interface, domain, tmp_path):
    """bridge <-> mcu_emulator over the bus: measured steering and speed come back; a fault
    bit and a muted MCU reach the bridge's diagnostics and frames. Then the bridge is killed
    (SIGKILL: no last frames) while the MCU drives at 2 m/s: the MCU stops by itself after its
    command timeout."""
    bridge = start_bridge(can_interface, domain, tmp_path)
    mcu = NodeProcess("mcu_emulator", domain, tmp_path, "-p", f"channel:={can_interface}")
    fb: list[tuple[float, float]] = []
    try:
        with test_node(domain) as node:
            node.create_subscription(JointState, ifc.TOPIC_ACTUATOR_FEEDBACK,
                                     lambda m: fb.append((m.position[0], m.velocity[1])),
                                     ifc.QOS_DEFAULT)
            diag = Diagnostics(node, "can_bridge")
            assert wait_for(lambda: diag.value("mcu_mode") != "", STARTUP), \
                bridge.log() + mcu.log()
            cmds = Commands(node, 0.2, 2.0)
            # servo: 0.8 rad/s rate limit and 50 ms lag -> 0.2 rad after ~0.4 s; drive:
            # 1.5 m/s^2 -> 2 m/s after 1.33 s (config/mcu_emulator.yaml)
            at_target = lambda: fb and abs(fb[-1][0] - 0.2) <= 1e-4 \
                and abs(fb[-1][1] - 2.0) <= 0.01  # noqa: E731
            assert wait_for(at_target, STARTUP), fb[-3:]  # incl. discovery of the publisher
            assert diag.level == 0 and diag.value("mcu_mode") == "auto"
            assert (diag.value("unknown_frames"), diag.value("malformed_frames"),
                    diag.value("counter_errors")) == ("0", "0", "0")
            assert set_parameters(node, "mcu_emulator", faults="DriveFault")[0].successful
            assert wait_for(lambda: diag.message == "MCU fault: DriveFault", 5.0), diag.message
            assert wait_for(lambda: fb and fb[-1][1] < 1.0, 5.0)  # stopping at 3 m/s^2
            assert set_parameters(node, "mcu_emulator", faults="")[0].successful
            assert set_parameters(node, "mcu_emulator", mute=True)[0].successful
            assert wait_for(lambda: "MCU feedback silent" in diag.message, 5.0), diag.message
            assert diag.level == 2
            # back: tracking again (the fault and the silence are not latched)
            assert set_parameters(node, "mcu_emulator", mute=False)[0].successful
            assert wait_for(lambda: diag.value("state") == "tracking" and at_target(), 10.0), \
                (diag.message, fb[-3:])
            frames = Frames(can_interface)
            assert wait_for(lambda: len(frames.of(FEEDBACK_ID)) >= 10, 5.0)
            bridge.kill()
            cmds.stop()
            t_kill = time.monotonic()
            # the MCU's stop: 2 m/s at 3 m/s^2 is 0.67 s
            assert wait_for(lambda: frames.of(FEEDBACK_ID, t_kill) and feedback_fields(
                frames.of(FEEDBACK_ID, t_kill)[-1][1].data)[1] == 0.0, 5.0), mcu.log()
            time.sleep(0.1)
        frames.stop()
        last_command = command_frames(frames)[-1][0]
        assert all(not stopped(f) for _, f in command_frames(frames))  # no goodbye: killed
        after = [(t, *feedback_fields(f.data)) for t, f in frames.of(FEEDBACK_ID, last_command)]
        first_timeout = next(t for t, *_, faults in after if faults & COMMAND_TIMEOUT_BIT)
        # the emulator flags it at its first step (every 20 ms) after 0.1 s without a frame
        print(f"MCU timed out {first_timeout - last_command:.3f} s after the last frame")
        assert MCU_TIMEOUT - STAMP <= first_timeout - last_command <= \
            MCU_TIMEOUT + PERIOD + SLACK
        speeds = [v for t, _, v, *_ in after if t >= first_timeout]
        assert all(b <= a + 1e-9 for a, b in zip(speeds, speeds[1:])), speeds  # braking only
        t_rest = next(t for t, _, v, *_ in after if v == 0.0)
        # 2 m/s / 3 m/s^2 (stop_decel) = 0.67 s, from the timeout on
        assert t_rest - first_timeout <= 2.0 / 3.0 + PERIOD + SLACK
        assert after[-1][3] == MODES["standby"]
    finally:
        alive = mcu.alive()
        logs = bridge.log() + mcu.log()
        bridge.stop(), mcu.stop()
        assert alive, logs


def test_driver_take_over_re_engage_and_goodbye(can_interface, domain, tmp_path):
    """The MCU in manual override, then an enable dropped by the MCU: the bridge disengages
    (frames enable nothing), says why, stays so when the override ends, and resumes only on
    ~/engage. Then SIGINT: the bridge's last frames are stop frames, and the MCU stops on
    them (before its own timeout)."""
    bridge = start_bridge(can_interface, domain, tmp_path)
    mcu = NodeProcess("mcu_emulator", domain, tmp_path, "-p", f"channel:={can_interface}")
    engaged: list[bool] = []
    try:
        with test_node(domain) as node:
            node.create_subscription(Bool, "/can_bridge/engaged",
                                     lambda m: engaged.append(m.data), ifc.QOS_LATCHED)
            diag = Diagnostics(node, "can_bridge")
            assert wait_for(lambda: diag.value("mcu_mode") != "", STARTUP), \
                bridge.log() + mcu.log()
            frames = Frames(can_interface)
            cmds = Commands(node, STEER, 2.0)
            assert wait_for(lambda: diag.value("state") == "tracking"  # incl. discovery
                            and diag.value("mcu_mode") == "auto", STARTUP), diag.latest
            assert engaged and engaged[-1] is True
            # the driver takes over
            assert set_parameters(node, "mcu_emulator", manual_override=True)[0].successful
            assert wait_for(lambda: diag.value("state") == "disengaged", 5.0), diag.latest
            assert diag.message == "disengaged: MCU in manual_override (driver take-over); " \
                "call ~/engage to resume"
            assert diag.level == 1 and diag.value("disengage_cause") == "take_over"
            assert wait_for(lambda: engaged[-1] is False, 5.0)
            assert call_trigger(node, "/can_bridge/engage") == \
                (False, "engage refused: MCU still in manual_override")
            # the driver lets go; for 1 s nothing engages by itself
            assert set_parameters(node, "mcu_emulator", manual_override=False)[0].successful
            assert wait_for(lambda: diag.value("mcu_mode") == "standby", 5.0), diag.latest
            t_released = time.monotonic()
            assert not wait_for(lambda: diag.value("state") != "disengaged", 1.0)
            t_engage = time.monotonic()
            assert call_trigger(node, "/can_bridge/engage") == (True, "engaged")
            assert wait_for(lambda: diag.value("state") == "tracking"
                            and diag.value("mcu_mode") == "auto", 5.0), diag.latest
            assert engaged[-1] is True
            # the MCU drops the drive's enable by itself: disengaged, ERROR
            assert set_parameters(node, "mcu_emulator", drop_enables="drive")[0].successful
            assert wait_for(lambda: diag.value("state") == "disengaged", 5.0), diag.latest
            assert diag.level == 2 and diag.value("disengage_cause") == "enable_lost"
            assert diag.message.startswith("disengaged: MCU reports DriveEnabled 0 although "
                                           "asked for "), diag.message
            assert set_parameters(node, "mcu_emulator", drop_enables="")[0].successful
            assert not wait_for(lambda: diag.value("state") != "disengaged", 0.5)
            assert call_trigger(node, "/can_bridge/engage") == (True, "engaged")
            assert wait_for(lambda: diag.value("state") == "tracking"
                            and diag.value("mcu_mode") == "auto", 5.0), diag.latest
            t_goodbye = time.monotonic()
            assert bridge.stop() == 0
            assert wait_for(lambda: len(frames.of(FEEDBACK_ID, t_goodbye + 0.5)) > 5, 5.0)
            cmds.stop()
        frames.stop()
        feedback = [(t, *feedback_fields(f.data)) for t, f in frames.of(FEEDBACK_ID)]
        commands = command_frames(frames)
        # the take-over: from the first feedback in manual_override on, within a period of
        # the frames and the receiving thread's lateness, every frame enables nothing until
        # the engage: StopRequest, speed 0, the steering at the measured angle
        t_override = next(t for t, _, _, mode, *_ in feedback if mode == MODES["manual_override"])
        off = [(t, f) for t, f in commands if t_override <= t <= t_engage]
        first_off = next(t for t, f in off if not f.data[4] & 0b011)
        assert first_off - t_override <= PERIOD + SLACK
        for t, f in off:
            if t >= first_off:
                assert f.data[2:4] == b"\x00\x00" and f.data[4] & 0b111 == 0b100, f.data
        assert len([t for t, _ in off if t >= t_released]) >= 10  # frames went on, for 1 s
        # the goodbye: the last two frames stop with the steering held and both enabled
        last = [f.data for _, f in commands[-2:]]
        assert last == [command_bytes(STEER_RAW, 0, 0b111, d[6]) for d in last], last
        expect_counter_sequence([f.data for _, f in commands[-3:]])
        t_last = commands[-1][0]
        # the MCU answers the stop request in its next feedback, before its own timeout
        # would (no CommandTimeout bit yet): mode stopping, braking
        answers = [(mode, faults) for t, _, _, mode, _, faults in feedback if t > t_last]
        assert (MODES["stopping"], 0) in answers, answers
    finally:
        logs = bridge.log_path.read_text() + mcu.log()
        alive = mcu.alive()
        bridge.stop(), mcu.stop()
        assert alive, logs


def test_interface_down_and_up(can_interface, domain, tmp_path):
    """`ip link set down` / `up`: the bridge reports the bus down, keeps running, and sends
    again within the longest reconnect backoff (2 s) after the interface is back."""
    frames, mcu = Frames(can_interface), FakeMcu(can_interface)
    bridge = start_bridge(can_interface, domain, tmp_path)
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node, "can_bridge")
            cmds = Commands(node, STEER, SPEED)
            assert wait_for(lambda: diag.value("state") == "tracking", STARTUP), bridge.log()
            subprocess.run(["ip", "link", "set", "down", "dev", can_interface], check=True)
            assert wait_for(lambda: diag.value("link_up") == "False", 5.0), diag.latest
            assert "Network is down" in diag.value("last_link_error")
            time.sleep(1.0)
            subprocess.run(["ip", "link", "set", "up", "dev", can_interface], check=True)
            t_up = time.monotonic()
            assert wait_for(lambda: command_frames(frames, t_up), 10.0), bridge.log()
            resumed = command_frames(frames, t_up)[0][0] - t_up
            assert wait_for(lambda: diag.value("state") == "tracking", 5.0), diag.latest
            assert int(diag.value("link_opens")) >= 2
            cmds.stop()
        # the next reopen comes within the longest backoff, then the send thread's lateness
        print(f"frames again {resumed:.3f} s after the interface came up")
        assert resumed <= 2.0 + SLACK
        frames.stop()
        mcu.stop()
    finally:
        assert bridge.alive(), bridge.log()
        bridge.stop()


def test_malformed_and_unknown_frames_counted(can_interface, domain, tmp_path):
    mcu = FakeMcu(can_interface)
    injector = RawCanSocket(can_interface)
    bridge = start_bridge(can_interface, domain, tmp_path)
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node, "can_bridge")
            assert wait_for(lambda: diag.value("mcu_mode") == "auto", STARTUP), bridge.log()
            good = feedback_bytes(0, 0, 1, 0b11, 0, 0)
            for i in range(7):
                injector.send(0x7A0 + i, bytes(8))                 # unknown ids
            for _ in range(3):
                injector.send(FEEDBACK_ID, good[:7])                # wrong length
            for _ in range(5):
                injector.send(FEEDBACK_ID, good[:7] + bytes([good[7] ^ 0x5A]))  # bad CRC
            injector.send(FEEDBACK_ID, good, extended=True)         # extended id: unknown
            error_frame_sent = True
            try:
                injector.send_raw(CAN_FRAME.pack(CAN_ERR_FLAG | 0x004, 8, bytes(8)))  # CRTL
            except OSError:
                error_frame_sent = False
            assert wait_for(lambda: diag.value("unknown_frames") == "8"
                            and diag.value("malformed_frames") == "8", 5.0), diag.latest
            assert "bad checksum" in diag.value("last_problem") or \
                "error frame" in diag.value("last_problem")
            assert diag.value("error_frames") == ("1" if error_frame_sent else "0")
            assert diag.value("state") != "error"  # the good feedback still flows
    finally:
        injector.close()
        mcu.stop()
        assert bridge.alive(), bridge.log()
        bridge.stop()


def test_foreign_traffic_does_not_delay_commands(can_interface, tmp_path):
    """1 kHz of foreign frames on the bus: the command-to-frame latency (publish -> frame on
    the wire, matched by a unique speed per command; vmpc-can-bench's measurement) does not
    grow."""
    quiet, busy = run_bench(can_interface, 4.0, 1000.0, tmp_path, startup_timeout=STARTUP)
    print(f"command-to-frame latency: {quiet}\n{busy}")
    assert quiet.matched >= 0.9 * quiet.commands and busy.matched >= 0.9 * busy.commands
    assert busy.foreign_frames >= 0.8 * 4000  # 1 kHz for 4 s, less the generator's timer slack
    # no growth. The VM emulates its CPUs, so the figures are noisy: over runs the quiet
    # median was 10-13 ms and the busy one 11.6-12.4 ms, the p99s 24-34 ms with one busy p99 of
    # 91 ms. What the bounds must catch is the bridge handling every foreign frame in Python
    # (before its kernel filter): median 130 ms to 0.9 s with 1 kHz of traffic.
    assert busy.median <= 1.5 * quiet.median + 0.002
    assert busy.p99 <= quiet.p99 + 0.1
    # With two vCPUs even a bridge that reads every foreign frame in Python keeps these bounds
    # (measured: median 11.8 ms); what its kernel filter saves shows in its CPU time, which the
    # foreign traffic must not raise by more than 30 % (+0.2 s for the /proc tick resolution)
    assert busy.bridge_cpu <= 1.3 * quiet.bridge_cpu + 0.2
