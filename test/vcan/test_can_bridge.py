"""can_bridge (and mcu_emulator) on a real SocketCAN interface, in real processes over DDS.

The bytes on the wire are read with a raw AF_CAN socket (test/vcan/raw_socket.py) and compared
with frames packed by hand (test/can_frames.py: struct + a CRC-8/SAE-J1850 written from its
definition), independently of the bridge's cantools codec.

One bridge serves the module (a node's start costs a minute or more in the
software-emulated VM): the tests run in file order on it, and each one first brings the bridge
into the state it starts from (feedback, commands, engage). The first ones play the MCU
themselves from a raw socket (FakeMcu); the MCU emulator starts when a test first needs it
and then serves the rest; the last test starts a bridge of its own, as the module's leaves
in the test before.

The bus runs in slow motion. The VM of make test-vcan emulates its CPUs in software (TCG) on a
shared host: there the bridge could not keep the DBC's 50 Hz (36 frames/s on an idle host, 7/s
at host load 8, with 95 % of an emulated CPU), and every timing rule was then a rule about the
emulator. So every CAN time of the bridge, the MCU emulator and the test's fake MCU and command
publisher is SCALE (5) times the DBC's and config/'s: 100 ms frames (20 ms), 0.5 s heartbeat
(0.1 s), command_timeout 1.0 s (0.2 s), feedback_timeout 0.5 s (0.1 s), enable_timeout 2.5 s
(0.5 s), the MCU's own command timeout 0.5 s (0.1 s); rules, order and bytes are the same.
How closely the bridge keeps the real 20 ms period and its command-to-frame latency is
vmpc-can-bench's figure (make can-bench), not a CI bound.

Times are the kernel's timestamps of the frames, on the guest's monotonic clock
(test/vcan/bus.py), so the test process's own scheduling (it also runs DDS) does not enter
them. Each bound is such a time plus, where a node's thread has to run, SLACK.
"""

from __future__ import annotations

import socket
import subprocess
import time
from dataclasses import dataclass
from statistics import median

import pytest
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool

from can_frames import (
    COMMAND_ID,
    FEEDBACK_ID,
    HEARTBEAT_ID,
    command_bytes,
    feedback_bytes,
    heartbeat_bytes,
)
from ros_graph import NodeProcess, new_domain_id, set_parameters, test_node
from vcan.bus import (
    COMMAND_TIMEOUT_BIT,
    MODES,
    Commands,
    Diagnostics,
    FakeMcu,
    Frames,
    call_trigger,
    feedback_fields,
    intervals,
    median_interval,
    until,
)
from vcan.raw_socket import CAN_ERR_FLAG, CAN_FRAME, RawCanSocket, exact_id_filter
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.tools.can_bench import cpu_seconds

STARTUP = 180.0     # s: a node's start in the software-emulated VM (a wait, not a bound)
SCALE = 5.0         # every CAN time x this (module docstring)
PERIOD = 0.02 * SCALE           # s: the command frame's GenMsgCycleTime (config/mcu_chassis.dbc)
HEARTBEAT = 0.1 * SCALE         # s: the heartbeat's (ditto)
COMMAND_TIMEOUT = 0.2 * SCALE   # s: the bridge's (config/can_bridge.yaml)
FEEDBACK_TIMEOUT = 0.1 * SCALE  # s: the bridge's
ENABLE_TIMEOUT = 0.5 * SCALE    # s: the bridge's
MCU_TIMEOUT = 0.1 * SCALE       # s: the MCU stops by itself when the command frame is missing
#                                 this long (the DBC's contract; config/mcu_emulator.yaml)
# s: how late a thread (the bridge's sending or receiving one, the emulator's step) may run in
# the emulated guest when it should act, on top of the period it is due in (module docstring)
SLACK = 0.25
# the median spacing of the bridge's periodic frames: its schedule is absolute (a late frame
# does not move the next ones), so the median is the period while the sending thread is on
# time for most frames; 10 % of it for the guest's timer and scheduling jitter
PERIOD_TOLERANCE = 0.1 * PERIOD
STAMP = 0.001       # s: the kernel stamps a frame during its send call, the bridge times its
#                     rules around that call: the two differ by less than this
STEER, SPEED = 0.1234, 3.0
STEER_RAW, SPEED_RAW = 1234, 300  # / 0.0001 rad, / 0.01 m/s (DBC scales)
LAST_SPEED, LAST_SPEED_RAW = 3.01, 301  # the last command's speed: marks its frame
FAKE_STEER_RAW = -1000  # FakeMcu's measured angle, -0.1 rad
FOREIGN_ID = 0x6F0      # foreign traffic's id (vmpc-can-bench's)
FOREIGN_PHASE = 4.0     # s of each phase, quiet and foreign


def start_bridge(iface, domain, log_dir, *params):
    args = ["-p", f"channel:={iface}", "-p", "diagnostics_period:=0.3",
            "-p", f"command_period:={PERIOD}", "-p", f"heartbeat_period:={HEARTBEAT}",
            "-p", f"command_timeout:={COMMAND_TIMEOUT}",
            "-p", f"feedback_timeout:={FEEDBACK_TIMEOUT}",
            "-p", f"enable_timeout:={ENABLE_TIMEOUT}", *params]
    return NodeProcess("vmpc_can_bridge", domain, log_dir, *args)


def fake_mcu(iface, **kw) -> FakeMcu:
    return FakeMcu(iface, period=PERIOD, **kw)


def command_publisher(node, steer, speed) -> Commands:
    return Commands(node, steer, speed, period=PERIOD)


def command_frames(frames, since=-float("inf"), until_=float("inf")):
    return frames.of(COMMAND_ID, since, until_)


def expect_counter_sequence(datas):
    counters = [d[6] for d in datas]
    for a, b in zip(counters, counters[1:]):
        assert b == (a + 1) % 16, f"AliveCounter not consecutive: {counters}"


def stopped(f) -> bool:
    return bool(f.data[4] & 0b100)


@dataclass
class Rig:
    iface: str
    domain: int
    log_dir: object
    node: object
    bridge: NodeProcess
    frames: Frames
    diag: Diagnostics
    engaged: list
    mcu: NodeProcess | None = None

    def logs(self) -> str:
        return self.bridge.log_path.read_text()[-3000:] + \
            (self.mcu.log_path.read_text()[-2000:] if self.mcu else "")

    def emulator(self, **values) -> None:
        """Set parameters of the MCU emulator, started first if it is not running yet (only
        the tests after those with FakeMcu need it: it costs guest CPU while it runs)."""
        if self.mcu is None:
            self.mcu = NodeProcess("mcu_emulator", self.domain, self.log_dir,
                                   "-p", f"channel:={self.iface}",
                                   "-p", f"feedback_period:={PERIOD}",
                                   "-p", f"command_timeout:={MCU_TIMEOUT}")
            client = self.node.create_client(SetParameters, "/mcu_emulator/set_parameters")
            t0 = time.monotonic()
            assert client.wait_for_service(timeout_sec=STARTUP), self.logs()
            self.node.destroy_client(client)
            print(f"emulator up {time.monotonic() - t0:.1f} s after its start")
        results = set_parameters(self.node, "mcu_emulator", **values)
        assert all(r.successful for r in results), (values, results)

    def engage(self, timeout: float = 20.0) -> None:
        """~/engage until it is accepted. It is refused while the MCU's feedback is older than
        feedback_timeout (the supervisor's rule, test_can_safety.py); in the guest the bridge's
        receiving thread can run that late (measured: 0.73 s against the slowed 0.5 s), so an
        operator's retry is part of the procedure here."""
        answers = []
        ok = until(lambda: answers.append(call_trigger(self.node, "/can_bridge/engage"))
                   or answers[-1] == (True, "engaged"), timeout)
        assert ok, answers[-3:]

    def fresh(self, key: str, value: str, timeout: float = 10.0) -> bool:
        """The diagnostics say key = value in a status published after this call."""
        self.diag.latest = None
        return until(lambda: self.diag.latest is not None and self.diag.value(key) == value,
                     timeout)


@pytest.fixture(scope="module")
def rig(can_interface, tmp_path_factory):
    domain, log_dir = new_domain_id(), tmp_path_factory.mktemp("can_bridge")
    # the recorder passes only the bridge's and the MCU's ids: reading 1 kHz of foreign
    # frames in Python would take the guest CPU the bridge needs
    frames = Frames(can_interface, [exact_id_filter(i)
                                    for i in (COMMAND_ID, HEARTBEAT_ID, FEEDBACK_ID)])
    bridge = start_bridge(can_interface, domain, log_dir)
    r = None
    try:
        with test_node(domain) as node:
            engaged: list[bool] = []
            node.create_subscription(Bool, "/can_bridge/engaged",
                                     lambda m: engaged.append(m.data), ifc.QOS_LATCHED)
            r = Rig(can_interface, domain, log_dir, node, bridge, frames,
                    Diagnostics(node, "can_bridge"), engaged)
            t0 = time.monotonic()
            assert until(lambda: r.diag.latest is not None, STARTUP), r.logs()
            print(f"bridge up {time.monotonic() - t0:.1f} s after its start")
            yield r
    finally:
        frames.stop()
        mcu = r.mcu if r is not None else None
        alive = mcu is None or mcu.alive()
        # read from the files: a test may have stopped the bridge (its log closed) already
        logs = bridge.log_path.read_text()[-3000:] + \
            (mcu.log_path.read_text()[-2000:] if mcu else "")
        bridge.stop()
        if mcu is not None:
            mcu.stop()
        assert alive, logs


def test_wire_bytes_stop_and_silent_mcu(rig):
    """Known command -> exact bytes; the frames' spacing and period; commands stop -> stop
    frames after command_timeout; the MCU falls silent -> drive disabled after
    feedback_timeout."""
    frames, diag, node = rig.frames, rig.diag, rig.node
    mcu = fake_mcu(rig.iface, steer_raw=FAKE_STEER_RAW)
    try:
        assert rig.fresh("mcu_mode", "auto"), rig.logs()
        # engage again: the steering starts from the measured angle (whatever an earlier
        # test left as the last target)
        assert call_trigger(node, "/can_bridge/disengage")[0]
        rig.engage()
        t_engaged = time.monotonic()
        cmds = command_publisher(node, STEER, SPEED)
        # the steering target then ramps from the measured -0.1 rad at 0.8 rad/s
        # (vehicle_chassis.yaml) and reaches 0.1234 rad in 0.28 s; the first command needs
        # the test's publisher discovered (a wait, not a bound)
        assert rig.fresh("state", "tracking", STARTUP), rig.logs()
        t_tracking = time.monotonic()
        assert until(lambda: frames.count(COMMAND_ID, t_tracking + 5 * PERIOD) >= 30, 30.0)
        cmds.stop(last_speed=LAST_SPEED)
        marked = lambda: [t for t, f in command_frames(frames, t_tracking)  # noqa: E731
                          if f.data[2:4] == LAST_SPEED_RAW.to_bytes(2, "little")]
        assert until(lambda: marked(), 10.0)
        # 30 stop frames after the command timeout, then the MCU falls silent
        assert until(lambda: len([f for _, f in command_frames(frames, marked()[0])
                                  if stopped(f)]) >= 30, 30.0)
        mcu.stop()
        t_silent = frames.of(FEEDBACK_ID)[-1][0]  # the last feedback frame on the wire
        assert until(lambda: len([f for _, f in command_frames(frames, t_silent)
                                  if not f.data[4] & 0b010]) >= 5, 20.0)
        assert rig.fresh("state", "error")
        silent_level, silent_message = diag.level, diag.message
    finally:
        mcu.stop()
    time.sleep(PERIOD)  # the recorder has read every frame up to here
    t_silent = frames.of(FEEDBACK_ID, t_tracking)[-1][0]
    # after the engage and before the command: the wheel stands at -0.1 rad (the fake MCU's
    # feedback); no frame may drive it elsewhere: steering disabled, or held at exactly -0.1
    first_track = next(t for t, f in command_frames(frames, t_engaged) if not stopped(f))
    for t, f in command_frames(frames, t_engaged, first_track):
        if t < first_track and f.data[4] & 0b001:   # `until_` is inclusive: not the first track
            assert int.from_bytes(f.data[0:2], "little", signed=True) == FAKE_STEER_RAW, f.data
    t_marker = marked()[0]
    tracking = [f.data for t, f in command_frames(frames, until_=t_marker)][-26:-1]
    assert len(tracking) == 25
    for data in tracking:
        assert data == command_bytes(STEER_RAW, SPEED_RAW, 0b011, data[6])
    expect_counter_sequence(tracking)
    # spacing while tracking (a command every period, each sent at once): no two frames closer
    # than half a period (the bridge's rule, counted from the end of a send, so it holds
    # however late its thread ran); no gap longer than the MCU's own timeout (the vehicle
    # would stop) plus the guest's lateness
    times = [t for t, _ in command_frames(frames, t_tracking, t_marker)]
    gaps = intervals(times)
    rate = (len(times) - 1) / (times[-1] - times[0])
    print(f"tracking: {len(times)} frames, {rate:.1f} /s, spacing {min(gaps) * 1e3:.1f}.."
          f"{max(gaps) * 1e3:.1f} ms, median {median_interval(times) * 1e3:.1f} ms")
    assert min(gaps) >= 0.5 * PERIOD - STAMP
    assert max(gaps) < MCU_TIMEOUT + SLACK
    hb = frames.of(HEARTBEAT_ID, t_tracking, t_marker)
    assert hb[-1][1].data == heartbeat_bytes(1, hb[-1][1].data[2])  # HostState tracking
    # the periodic schedule (no commands: stop frames only): the median spacing is the
    # period (and the heartbeat's)
    stop_times = [t for t, f in command_frames(frames, t_marker + COMMAND_TIMEOUT + PERIOD,
                                               t_silent)]
    hb_times = [t for t, _ in frames.of(HEARTBEAT_ID, t_tracking, t_silent)]
    print(f"stop frames: {len(stop_times)}, median spacing "
          f"{median_interval(stop_times) * 1e3:.2f} ms, largest "
          f"{max(intervals(stop_times)) * 1e3:.1f} ms; heartbeat median "
          f"{median_interval(hb_times) * 1e3:.2f} ms")
    assert median_interval(stop_times) == pytest.approx(PERIOD, abs=PERIOD_TOLERANCE)
    assert median_interval(hb_times) == pytest.approx(HEARTBEAT, abs=PERIOD_TOLERANCE)
    # stop frames: speed 0, steering held at the last target, StopRequest, both enabled.
    # The first one: the marked command's frame left at most half a period after its receipt
    # (send_on_command), the timeout runs from the receipt, and a stop frame is due within a
    # period after it: [timeout - 0.5 period, timeout + period] plus lateness
    after = command_frames(frames, t_marker)
    first_stop = next(t for t, f in after if stopped(f))
    print(f"first stop frame {first_stop - t_marker:.3f} s after the last command's")
    assert COMMAND_TIMEOUT - 0.5 * PERIOD - SLACK <= first_stop - t_marker \
        <= COMMAND_TIMEOUT + PERIOD + SLACK
    stop = [f for t, f in after if first_stop <= t < t_silent]
    assert stop and all(f.data == command_bytes(STEER_RAW, 0, 0b111, f.data[6]) for f in stop)
    # MCU silent: DriveEnable 0 (steering held, stop requested) once the last feedback is
    # older than feedback_timeout (the bridge ages it from the same kernel stamp)
    first_disabled = next(t for t, f in command_frames(frames, t_silent)
                          if not f.data[4] & 0b010)
    print(f"drive disabled {first_disabled - t_silent:.3f} s after the last feedback")
    assert FEEDBACK_TIMEOUT - STAMP <= first_disabled - t_silent \
        <= FEEDBACK_TIMEOUT + PERIOD + SLACK
    last = command_frames(frames)[-1][1]
    assert last.data == command_bytes(STEER_RAW, 0, 0b101, last.data[6])
    assert silent_level == 2 and "MCU feedback silent" in silent_message
    assert rig.bridge.alive(), rig.logs()


def test_interface_down_and_up(rig):
    """`ip link set down` / `up`: the bridge reports the bus down, keeps running, and sends
    again within the longest reconnect backoff (2 s) after the interface is back."""
    frames, diag = rig.frames, rig.diag
    mcu = fake_mcu(rig.iface)
    try:
        cmds = command_publisher(rig.node, STEER, SPEED)
        assert rig.fresh("mcu_mode", "auto", 20.0), rig.logs()
        if diag.value("engaged") == "False":
            rig.engage()
        assert rig.fresh("state", "tracking", 20.0), rig.logs()
        subprocess.run(["ip", "link", "set", "down", "dev", rig.iface], check=True)
        assert rig.fresh("link_up", "False"), diag.latest
        assert "Network is down" in diag.value("last_link_error")
        opens = int(diag.value("link_opens"))
        time.sleep(1.0)
        subprocess.run(["ip", "link", "set", "up", "dev", rig.iface], check=True)
        t_up = time.monotonic()
        assert until(lambda: frames.count(COMMAND_ID, t_up), 10.0), rig.logs()
        resumed = command_frames(frames, t_up)[0][0] - t_up
        assert rig.fresh("state", "tracking"), diag.latest
        assert int(diag.value("link_opens")) >= opens + 1
        cmds.stop()
    finally:
        mcu.stop()
    # the next reopen comes within the longest backoff, the next frame within a period, then
    # the send thread's lateness
    print(f"frames again {resumed:.3f} s after the interface came up")
    assert resumed <= 2.0 + PERIOD + SLACK
    assert rig.bridge.alive(), rig.logs()


def test_malformed_and_unknown_frames_counted(rig):
    mcu = fake_mcu(rig.iface)
    injector = RawCanSocket(rig.iface)
    diag = rig.diag
    try:
        assert rig.fresh("mcu_mode", "auto"), rig.logs()
        unknown0, malformed0 = int(diag.value("unknown_frames")), \
            int(diag.value("malformed_frames"))
        errors0 = int(diag.value("error_frames"))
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
        assert until(lambda: int(diag.value("unknown_frames")) == unknown0 + 8
                     and int(diag.value("malformed_frames")) == malformed0 + 8, 10.0), \
            diag.latest
        assert "bad checksum" in diag.value("last_problem") or \
            "error frame" in diag.value("last_problem")
        assert int(diag.value("error_frames")) == errors0 + (1 if error_frame_sent else 0)
        assert diag.value("state") != "error"  # the good feedback still flows
    finally:
        injector.close()
        mcu.stop()
    assert rig.bridge.alive(), rig.logs()


def test_foreign_traffic_filtered(rig):
    """1 kHz of foreign frames (can-utils' cangen, id 0x6F0): counted as unknown, the commands
    keep their frames, and the bridge's CPU time does not grow: its bus has a kernel filter
    (only the feedback id reaches Python) and a raw socket counts the rest in batches. A
    bridge handling every foreign frame in Python took 2.47 -> 3.77 s of CPU over 4 s (+53 %)
    in this guest, with the filter 2.76 -> 2.57 s. Each command has a speed of its own (1.00,
    1.01, ... m/s), so that its frame is found on the wire: the command-to-frame latency is
    printed (vmpc-can-bench measures it; the guest's figure is no bound)."""
    frames, diag = rig.frames, rig.diag
    mcu = fake_mcu(rig.iface)
    # the foreign frames on the wire, counted independently of the bridge: a raw socket that
    # passes only their id, drained at the end (its buffer holds them all)
    counter = RawCanSocket(rig.iface, [exact_id_filter(FOREIGN_ID)])
    counter.sock.setsockopt(socket.SOL_SOCKET, 33, 16 << 20)  # SO_RCVBUFFORCE (root)
    cmds = command_publisher(rig.node, STEER, SPEED)
    phases = {}
    try:
        assert until(lambda: diag.latest and float(diag.value("feedback_age_s"))
                     < FEEDBACK_TIMEOUT, 20.0), rig.logs()
        if diag.value("engaged") == "False":
            rig.engage()
        # tracking on this test's commands (an earlier test's last command keeps the bridge
        # tracking for its command timeout)
        assert until(lambda: cmds.sent, 20.0)
        assert rig.fresh("state", "tracking", 20.0), rig.logs()
        cmds.stop()
        speeds = iter(range(100, 1000))  # 90 s of commands; the phases take 8 s
        cmds = command_publisher(rig.node, STEER, lambda: next(speeds) / 100.0)
        unknown0 = int(diag.value("unknown_frames"))
        for name in ("quiet", "foreign"):
            generator = None
            if name == "foreign":
                # bursts of 20 frames every 20 ms (-c, -g), counting up (-D i)
                generator = subprocess.Popen(
                    ["cangen", rig.iface, "-g", "20", "-c", "20", "-I", f"{FOREIGN_ID:X}",
                     "-L", "8", "-D", "i"], stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL)
            t0, cpu0 = time.monotonic(), cpu_seconds(rig.bridge.proc.pid)
            time.sleep(FOREIGN_PHASE)
            cpu, t1 = cpu_seconds(rig.bridge.proc.pid) - cpu0, time.monotonic()
            if generator is not None:
                generator.kill()
                generator.wait(5)
            phases[name] = (t0, t1, cpu)
        cmds.stop()
        time.sleep(0.2)
        foreign = counter.drain()
        assert until(lambda: int(diag.value("unknown_frames")) >= unknown0 + foreign, 10.0), \
            (foreign, diag.latest)
    finally:
        cmds.stop()
        mcu.stop()
        counter.close()
    commands = command_frames(frames, phases["quiet"][0])
    for name, (t0, t1, cpu) in phases.items():
        sent = [(t, round(v * 100)) for t, v in cmds.sent if t0 <= t <= t1 - 2 * PERIOD]
        latencies = []
        for t, raw in sent:
            t_frame = next((tf for tf, f in commands if tf >= t
                            and int.from_bytes(f.data[2:4], "little") >= raw), None)
            if t_frame is not None:
                latencies.append(t_frame - t)
        n_frames = len([t for t, _ in commands if t0 <= t <= t1])
        phases[name] = (len(sent), len(latencies), n_frames, cpu)
        print(f"{name}: {len(sent)} commands, {len(latencies)} framed, {n_frames} frames, "
              f"command-to-frame median {median(latencies) * 1e3:.1f} ms, max "
              f"{max(latencies) * 1e3:.1f} ms; bridge CPU {cpu:.2f} s in {t1 - t0:.1f} s")
        assert len(latencies) >= 0.9 * len(sent)  # the bridge frames the latest command
    print(f"foreign frames on the bus: {foreign}")
    # cangen's 1 kHz less its timer slack: a precondition of the CPU comparison (in a guest
    # starved by a busy host cangen made 320 frames in 4 s)
    assert foreign >= 0.5 * 1000 * FOREIGN_PHASE, \
        f"only {foreign} foreign frames in {FOREIGN_PHASE} s: the guest is too slow for this test"

    # what the kernel filter saves (+0.2 s: the /proc tick resolution and the guest's noise)
    assert phases["foreign"][3] <= 1.3 * phases["quiet"][3] + 0.2
    assert phases["foreign"][2] >= 0.8 * phases["quiet"][2]  # the frames go on
    assert rig.bridge.alive(), rig.logs()


def test_round_trip_with_emulator_and_faults(rig):
    """bridge <-> mcu_emulator over the bus: measured steering and speed come back; a fault
    bit and a muted MCU reach the bridge's diagnostics and frames."""
    diag, node = rig.diag, rig.node
    fb: list[tuple[float, float]] = []
    sub = node.create_subscription(JointState, ifc.TOPIC_ACTUATOR_FEEDBACK,
                                   lambda m: fb.append((m.position[0], m.velocity[1])),
                                   ifc.QOS_DEFAULT)
    rig.emulator(mute=False, faults="")
    cmds = command_publisher(node, 0.2, 2.0)
    try:
        # the emulator's feedback (this subscription is newer than any FakeMcu's)
        assert until(lambda: fb, 30.0), rig.logs()
        if rig.fresh("engaged", "False", 2.0):
            rig.engage()
        # servo: 0.8 rad/s rate limit and 50 ms lag -> 0.2 rad after ~0.4 s; drive:
        # 1.5 m/s^2 -> 2 m/s after 1.33 s (config/mcu_emulator.yaml)
        at_target = lambda: fb and abs(fb[-1][0] - 0.2) <= 1e-4 \
            and abs(fb[-1][1] - 2.0) <= 0.01  # noqa: E731
        assert until(at_target, 30.0), (fb[-3:], diag.latest)  # incl. discovery
        assert rig.fresh("state", "tracking") and diag.level == 0 \
            and diag.value("mcu_mode") == "auto", diag.latest
        counter_errors = diag.value("counter_errors")
        rig.emulator(faults="DriveFault")
        assert until(lambda: diag.message == "MCU fault: DriveFault", 10.0), diag.message
        assert until(lambda: fb and fb[-1][1] < 1.0, 10.0)  # stopping at 3 m/s^2
        rig.emulator(faults="")
        rig.emulator(mute=True)
        assert until(lambda: "MCU feedback silent" in diag.message, 10.0), diag.message
        assert diag.level == 2
        # back: tracking again (the fault and the silence are not latched)
        rig.emulator(mute=False)
        assert until(lambda: diag.value("state") == "tracking" and at_target(), 20.0), \
            (diag.message, fb[-3:])
        assert diag.value("counter_errors") == counter_errors  # one MCU, consecutive counters
    finally:
        cmds.stop()
        node.destroy_subscription(sub)
    assert rig.bridge.alive(), rig.logs()


def test_driver_take_over_re_engage_and_goodbye(rig):
    """The MCU in manual override, then an enable dropped by the MCU: the bridge disengages
    (frames enable nothing), says why, stays so when the override ends, and resumes only on
    ~/engage. Then SIGINT: the bridge's last frames are stop frames, and the MCU stops on them
    (before its own timeout). The module's bridge ends here."""
    frames, diag, node, engaged = rig.frames, rig.diag, rig.node, rig.engaged
    rig.emulator(mute=False)
    cmds = command_publisher(node, STEER, 2.0)
    try:
        assert until(lambda: diag.latest and float(diag.value("feedback_age_s"))
                     < FEEDBACK_TIMEOUT, 20.0), \
            rig.logs()
        if diag.value("engaged") == "False":
            rig.engage()
        assert until(lambda: diag.value("state") == "tracking"
                     and diag.value("mcu_mode") == "auto", 20.0), diag.latest
        assert until(lambda: engaged and engaged[-1] is True, 10.0), engaged
        # the driver takes over
        rig.emulator(manual_override=True)
        assert rig.fresh("state", "disengaged"), diag.latest
        assert diag.message == "disengaged: MCU in manual_override (driver take-over); " \
            "call ~/engage to resume"
        assert diag.level == 1 and diag.value("disengage_cause") == "take_over"
        assert until(lambda: engaged[-1] is False, 10.0)
        assert call_trigger(node, "/can_bridge/engage") == \
            (False, "engage refused: MCU still in manual_override")
        # the driver lets go; for 1 s nothing engages by itself
        rig.emulator(manual_override=False)
        assert rig.fresh("mcu_mode", "standby"), diag.latest
        t_released = time.monotonic()
        assert not until(lambda: diag.value("state") != "disengaged", ENABLE_TIMEOUT)
        t_engage = time.monotonic()
        rig.engage()
        assert until(lambda: diag.value("state") == "tracking"
                     and diag.value("mcu_mode") == "auto", 10.0), diag.latest
        assert engaged[-1] is True
        # the MCU drops the drive's enable by itself: disengaged, ERROR
        rig.emulator(drop_enables="drive")
        assert rig.fresh("state", "disengaged"), diag.latest
        assert diag.level == 2 and diag.value("disengage_cause") == "enable_lost"
        assert diag.message.startswith("disengaged: MCU reports DriveEnabled 0 although "
                                       "asked for "), diag.message
        rig.emulator(drop_enables="")
        assert not until(lambda: diag.value("state") != "disengaged", ENABLE_TIMEOUT)
        rig.engage()
        assert until(lambda: diag.value("state") == "tracking"
                     and diag.value("mcu_mode") == "auto", 10.0), diag.latest
        t_goodbye = time.monotonic()
        assert rig.bridge.stop() == 0
        assert until(lambda: frames.count(FEEDBACK_ID, t_goodbye + 0.5) > 5, 20.0)
    finally:
        cmds.stop()
    time.sleep(0.2)
    feedback = [(t, *feedback_fields(f.data)) for t, f in frames.of(FEEDBACK_ID, t_released - 5)]
    commands = command_frames(frames, t_released - 5)
    # the take-over: from the first feedback in manual_override on, within a period of the
    # frames and the receiving thread's lateness, every frame enables nothing until the
    # engage: StopRequest, speed 0, the steering at the measured angle
    t_override = next(t for t, _, _, mode, *_ in feedback if mode == MODES["manual_override"])
    off = [(t, f) for t, f in commands if t_override <= t <= t_engage]
    first_off = next(t for t, f in off if not f.data[4] & 0b011)
    print(f"take-over: frames enable nothing {first_off - t_override:.3f} s after the MCU "
          "reported it")
    assert first_off - t_override <= PERIOD + SLACK
    for t, f in off:
        if t >= first_off:
            assert f.data[2:4] == b"\x00\x00" and f.data[4] & 0b111 == 0b100, f.data
    # frames went on while nothing engaged by itself
    assert len([t for t, _ in off if t >= t_released]) >= 0.5 * ENABLE_TIMEOUT / PERIOD
    # the goodbye: the last two frames stop with the steering held and both enabled
    last = [f.data for _, f in commands[-2:]]
    assert last == [command_bytes(STEER_RAW, 0, 0b111, d[6]) for d in last], last
    expect_counter_sequence([f.data for _, f in commands[-3:]])
    t_last = commands[-1][0]
    # the MCU answers the stop request in its next feedback, before its own timeout would (no
    # CommandTimeout bit yet): mode stopping, braking
    answers = [(mode, faults) for t, _, _, mode, _, faults in feedback if t > t_last]
    assert (MODES["stopping"], 0) in answers, answers
    assert rig.mcu.alive(), rig.logs()


def test_bridge_killed_mcu_stops_by_itself(rig, tmp_path):
    """A bridge killed (SIGKILL: no last frames) while the MCU drives at 2 m/s: the MCU stops
    by itself after its command timeout. A bridge of its own (the module's left in the test
    before; stopped here if this test runs alone)."""
    frames, node = rig.frames, rig.node
    if rig.bridge.alive():
        rig.bridge.stop()
    rig.emulator(mute=False, faults="", manual_override=False, drop_enables="")
    bridge = start_bridge(rig.iface, rig.domain, tmp_path)
    diag = Diagnostics(node, "can_bridge")
    fb: list[tuple[float, float]] = []
    node.create_subscription(JointState, ifc.TOPIC_ACTUATOR_FEEDBACK,
                             lambda m: fb.append((m.position[0], m.velocity[1])),
                             ifc.QOS_DEFAULT)
    cmds = command_publisher(node, 0.2, 2.0)
    try:
        assert until(lambda: diag.value("state") == "tracking", STARTUP), bridge.log()
        assert until(lambda: fb and abs(fb[-1][1] - 2.0) <= 0.01, 20.0), fb[-3:]
        t0 = time.monotonic()
        assert until(lambda: frames.count(COMMAND_ID, t0) >= 10, 10.0)
        bridge.kill()
        cmds.stop()
        t_kill = time.monotonic()
        # the MCU's stop: 2 m/s at 3 m/s^2 is 0.67 s
        assert until(lambda: frames.of(FEEDBACK_ID, t_kill) and feedback_fields(
            frames.of(FEEDBACK_ID, t_kill)[-1][1].data)[1] == 0.0, 10.0), rig.mcu.log()
        time.sleep(0.2)
    finally:
        cmds.stop()
        if bridge.alive():
            bridge.stop()
    last_command = command_frames(frames, t0)[-1][0]
    assert all(not stopped(f) for _, f in command_frames(frames, t0))  # no goodbye: killed
    after = [(t, *feedback_fields(f.data)) for t, f in frames.of(FEEDBACK_ID, last_command)]
    first_timeout = next(t for t, *_, faults in after if faults & COMMAND_TIMEOUT_BIT)
    # the emulator flags it at its first step (every period) after its timeout without a frame;
    # it counts a command's age in whole steps from the step the frame arrived in
    # (vmpc_ros.can.mcu_model), so the flag comes up to one period early (measured 0.466 s)
    print(f"MCU timed out {first_timeout - last_command:.3f} s after the last frame")
    assert MCU_TIMEOUT - PERIOD - STAMP <= first_timeout - last_command \
        <= MCU_TIMEOUT + PERIOD + SLACK
    speeds = [v for t, _, v, *_ in after if t >= first_timeout]
    assert all(b <= a + 1e-9 for a, b in zip(speeds, speeds[1:])), speeds  # braking only
    t_rest = next(t for t, _, v, *_ in after if v == 0.0)
    # 2 m/s / 3 m/s^2 (stop_decel) = 0.67 s, from the timeout on
    assert t_rest - first_timeout <= 2.0 / 3.0 + PERIOD + SLACK
    assert after[-1][3] == MODES["standby"]
    assert rig.mcu.alive(), rig.logs()
