"""vmpc-can-bench: command-to-frame latency of the can_bridge node on a real SocketCAN bus.

Starts `vmpc_can_bridge` as its own process on CHANNEL (default vcan0) with its
`thread_priority` parameter at --thread-priority (SCHED_FIFO priority of its threads, 0: the
normal policy; default the node's, 50), plays the MCU (feedback frames at 50 Hz, so the bridge
tracks), publishes commands at 50 Hz from this process with a unique, increasing speed each
(1.00, 1.01, ... m/s), and timestamps (CLOCK_MONOTONIC, shared by all processes) the publish
and the first command frame on the bus that carries that speed or a newer one (the bridge
frames the latest command; one overtaken before the next frame is not sent itself). A frame's
time is the kernel's stamp (taken in the bridge's send call on a vcan; CLOCK_REALTIME, moved
onto the monotonic clock by the offset between the two measured when the bench's bus opens),
so that this process's own receiving thread does not enter the latency. Two phases of
--seconds each: a quiet bus, then --foreign-rate frames/s of foreign traffic (id 0x6F0; from
can-utils' `cangen` where installed, else from a thread of this process, which costs this
process CPU). With --busy N the two phases run again with N CPU-bound processes beside the
bridge (each a plain shell loop, `while :; do :; done`, at the normal policy; started before
those phases and ended by their PIDs after them): a busy host. --bench-priority P puts this
process's own threads (the MCU's and the controller's stand-ins: on the chassis the MCU is
hardware that no host load delays, the controller runs at SCHED_FIFO) at SCHED_FIFO P, and
so the foreign traffic's generator (the other ECUs); the loops keep the normal policy.
--scale K runs the bus in slow motion, as test/vcan does for an emulated host that cannot keep
the DBC's 20 ms: the bridge's command and heartbeat periods and its command, feedback and
enable timeouts, and this process's command and feedback periods, are K times the DBC's and
the bridge's defaults (the latencies are then to be read against a period of K x 20 ms).
The foreign frames reported are the ones counted on the bus, and the CPU time per phase of the
bridge and of the loops is read from /proc; so are the scheduling policies of the bridge's
threads (the priority in force: a refused priority leaves them at the normal policy, and the
bridge's WARN is printed).
Prints per phase the latency's median, p99 and max (NaN in a phase that framed no command),
the command frames' rate and largest gap (the kernel's receive stamps; the DBC's period is
20 ms, the MCU stops after 100 ms without a frame) and how many were stop frames (StopRequest:
the bridge's command or feedback timeout ran out), and JSON with --json (a list of the phases,
each a Phase's fields).

Needs the CAN interface in this network namespace: `make can-bench` provides one (a vcan, in
a VM where the kernel has none). Without it: exit 2 with the reason.
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from vmpc_ros.can.foreign import ForeignFrameCounter
from vmpc_ros.ros.realtime import DEFAULT_PRIORITY, MAX_PRIORITY, apply_fifo, thread_policies
from vmpc_ros.tools.cli import fail

PROG = "vmpc-can-bench"
FOREIGN_ID = 0x6F0
RATE = 50.0              # commands (and the MCU's feedback frames) per second at --scale 1
# --scale K: these CAN times of the bridge x K (its defaults; the DBC's periods: command frame
# 20 ms, heartbeat 100 ms)
SCALED_BRIDGE_TIMES = {"command_period": 0.02, "heartbeat_period": 0.1, "command_timeout": 0.2,
                       "feedback_timeout": 0.1, "enable_timeout": 0.5}
MAX_SCALE = 10.0         # enable_timeout's range ends at 5 s
MAX_RAW = 4000           # the DBC's SpeedTarget range: 0..40 m/s in 0.01 m/s
MAX_COMMAND_TIME = 60.0  # s: the phases' commands in all (1.00 m/s + 0.01 per command, with
#                          the warm-up's, stay below 40 m/s)
MAX_BUSY = 8
STOP_REQUEST = 0b100     # the command frame's StopRequest bit in byte 4 (config/mcu_chassis.dbc)
BUSY_LOOP = ["sh", "-c", "while :; do :; done"]   # a plain CPU loop, no system calls


@dataclass(frozen=True)
class Phase:
    name: str
    foreign_rate: float      # frames/s
    commands: int
    matched: int
    median: float            # s
    p99: float               # s
    max: float               # s
    foreign_frames: int
    bridge_cpu: float        # s of CPU time the bridge process used during the phase
    frame_rate: float        # command frames per second on the wire
    max_frame_gap: float     # s: the largest gap between two command frames (kernel stamps)
    busy: int = 0            # CPU-bound processes beside the bridge during the phase
    busy_cpu: float = 0.0    # s of CPU time they used during the phase, all together
    thread_priority: int = DEFAULT_PRIORITY  # the bridge's thread_priority parameter
    bridge_priority: int = 0      # the SCHED_FIFO priority its threads ran at (0: normal)
    bridge_fifo_threads: int = 0  # how many of its threads ran at SCHED_FIFO ...
    bridge_threads: int = 0       # ... of all its threads (at the phase's end, /proc)
    bench_priority: int = 0       # the SCHED_FIFO priority of this process's threads in force
    bench_cpu: float = 0.0        # s of CPU time this process used during the phase
    stop_frames: int = 0          # command frames with StopRequest set (the bridge's command
    #                               or feedback timeout: the MCU brakes)
    scale: float = 1.0            # the CAN times' factor (--scale)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (/proc/<pid>/stat fields 14 and 15)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def fifo_threads(pid: int | str) -> tuple[int, int, int]:
    """(highest SCHED_FIFO priority, threads at SCHED_FIFO, all threads) of process `pid`."""
    policies = thread_policies(pid)
    fifo = [prio for policy, prio in policies.values() if policy == getattr(os, "SCHED_FIFO", -1)]
    return max(fifo, default=0), len(fifo), len(policies)


def _p99(values: list[float]) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(0.99 * len(s)))]


class _Bus:
    """The bench's own python-can socketcan bus: the MCU's feedback and the foreign traffic
    out, the bridge's command frames in (with the kernel's stamps)."""

    def __init__(self, channel: str, codec, period: float):
        import can
        self.period = period   # s between two feedback frames
        self.can = can
        # kernel filter: only the command frames reach this process in Python; the foreign
        # frames on the bus are counted by a raw socket in batches
        self.bus = can.Bus(interface="socketcan", channel=channel, receive_own_messages=False,
                           can_filters=[{"can_id": codec.command.frame_id, "can_mask": 0x7FF,
                                         "extended": False}])
        self.counter = ForeignFrameCounter(channel, {codec.command.frame_id,
                                                     codec.heartbeat.frame_id,
                                                     codec.feedback.frame_id})
        self.codec = codec
        # the kernel's stamps are CLOCK_REALTIME; this moves them onto the monotonic clock (no
        # time service steps the realtime clock in the test VM during a run)
        self.offset = time.time() - time.monotonic()
        # (the kernel's stamp on the monotonic clock, SpeedTarget raw, the kernel's stamp,
        # StopRequest)
        self.frames: list[tuple[float, int, float, bool]] = []
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True)
                         for f in (self._mcu, self._listen)]
        for t in self._threads:
            t.start()

    def _mcu(self):
        from vmpc_ros.can.codec import McuFeedback
        n = 0
        while not self._stop.wait(self.period):
            frame = self.codec.encode_feedback(McuFeedback(0.0, 1.0, "auto", True, True, (), n), n)
            self._send(frame.arbitration_id, frame.data)
            n += 1

    def _send(self, can_id: int, data: bytes) -> None:
        try:
            self.bus.send(self.can.Message(arbitration_id=can_id, data=data,
                                           is_extended_id=False))
        except self.can.CanError:
            pass

    def _listen(self):
        command_id = self.codec.command.frame_id
        while not self._stop.is_set():
            msg = self.bus.recv(0.02)
            self.counter.drain()
            if msg is not None and msg.arbitration_id == command_id:
                self.frames.append((msg.timestamp - self.offset,
                                    int.from_bytes(msg.data[2:4], "little"), msg.timestamp,
                                    bool(msg.data[4] & STOP_REQUEST)))

    @property
    def foreign_seen(self) -> int:
        return self.counter.count

    def foreign(self, rate: float, stop: threading.Event) -> None:
        n, t_next = 0, time.monotonic()
        while not stop.is_set():
            t_next += 1.0 / rate
            time.sleep(max(0.0, t_next - time.monotonic()))
            self._send(FOREIGN_ID, n.to_bytes(8, "little"))
            n += 1

    def close(self):
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        self.bus.shutdown()
        self.counter.close()


class _Commands:
    """This process's command publisher: one every `period` (1 / RATE, 50 Hz, at --scale 1),
    each with a unique, increasing speed (1.00, 1.01, ... m/s, the frame's raw SpeedTarget 100,
    101, ...), each send time recorded."""

    def __init__(self, node, pub, period: float):
        self.node, self.pub, self.period = node, pub, period
        self.sent: list[tuple[float, int]] = []   # (monotonic at publish, raw speed)
        self.k = 0

    @property
    def next_raw(self) -> int:
        return 100 + self.k

    def publish_for(self, duration: float, fixed: bool = False) -> tuple[float, float]:
        """Commands for `duration`, each a new speed, or (`fixed`: the warm-up, however long
        it takes, uses up none of the speeds below the DBC's 40 m/s) all the current one."""
        from vmpc_ros.ros import interfaces as ifc
        t0 = time.monotonic()
        t_next = t0
        while time.monotonic() < t0 + duration:
            t_next += self.period
            time.sleep(max(0.0, t_next - time.monotonic()))
            raw = 100 + self.k                 # 1.00, 1.01, ... m/s: increasing, unique
            self.k += 0 if fixed else 1
            msg = ifc.command_to_msg(ifc.Command(0.0, raw / 100.0),
                                     self.node.get_clock().now().to_msg())
            self.sent.append((time.monotonic(), raw))
            self.pub.publish(msg)
        return t0, time.monotonic()


def _with_priority(tid: int, priority: int) -> None:
    """SCHED_FIFO at `priority` for thread or process `tid` (0: leave it at its policy)."""
    if priority:
        os.sched_setscheduler(tid, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0),
                              os.sched_param(priority))


def _start_foreign(channel: str, rate: float, bus: _Bus, priority: int = 0):
    """Foreign traffic at `rate` frames/s, at SCHED_FIFO `priority` (the other ECUs on the
    bus: no host load delays them): (cangen process or None, thread or None, its stop
    event)."""
    stop = threading.Event()
    thread = generator = None
    if rate > 0 and shutil.which("cangen"):
        # can-utils' generator at little CPU cost: a burst of rate/50 frames every
        # 20 ms (-c, -g; a 1 ms gap is stretched by timer slack), counting up (-D i)
        burst = max(1, round(rate / 50.0))
        generator = subprocess.Popen(
            ["cangen", channel, "-g", f"{1e3 * burst / rate:g}", "-c", str(burst),
             "-I", f"{FOREIGN_ID:X}", "-L", "8", "-D", "i"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            _with_priority(generator.pid, priority)
        except OSError:       # it ended at once (its exit shows as no foreign frames)
            pass
    elif rate > 0:
        thread = threading.Thread(target=bus.foreign, args=(rate, stop), daemon=True)
        thread.start()
        _with_priority(thread.native_id, priority)
    return generator, thread, stop


def _stop_foreign(generator, thread, stop: threading.Event) -> None:
    stop.set()
    if thread:
        thread.join(2.0)
    if generator:
        generator.kill()
        generator.wait(5)


def match(sent: list[tuple[float, int]], frames: list[tuple[float, int, float, bool]],
          t0: float, t1: float):
    """The commands published in [t0, t1 - 50 ms] (`sent`: (monotonic time, raw speed)), the
    latency of each that a frame carried, and the frames stamped in [t0, t1] (`frames`: the
    bus's tuples, the kernel's stamp on the monotonic clock first). A command's frame is the
    first one after its publish that carries its speed or a higher one (a command that a newer
    one overtook before the next frame is never framed itself); the last 50 ms of commands are
    left out (their frames may come after t1)."""
    frames = sorted(frames)   # by the kernel's stamps (a socket's are in order anyway)
    times = [f[0] for f in frames]
    window = [(t, raw) for t, raw in sent if t0 <= t <= t1 - 0.05]
    latencies = []
    for t, raw in window:
        t_frame = next((tf for tf, r, _, _ in frames[bisect.bisect_left(times, t):]
                        if r >= raw), None)
        if t_frame is not None:
            latencies.append(t_frame - t)
    return window, latencies, frames[bisect.bisect_left(times, t0):bisect.bisect_right(times, t1)]


def _start_busy(n: int, procs: list[subprocess.Popen]) -> None:
    """`n` CPU-bound processes (BUSY_LOOP; the normal policy: this process's SCHED_FIFO, if
    any, is reset on fork), appended to `procs` as each starts (a failed start leaves the
    ones started there for `_stop_busy`)."""
    for _ in range(n):
        procs.append(subprocess.Popen(BUSY_LOOP, stdin=subprocess.DEVNULL,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))


def _stop_busy(procs: list[subprocess.Popen]) -> None:
    for proc in procs:   # each by its own PID
        proc.kill()
    for proc in procs:
        proc.wait(5)


def _phase(name: str, rate: float, channel: str, seconds: float, bus: _Bus,
           commands: _Commands, bridge, busy: list[subprocess.Popen], thread_priority: int,
           bench_priority: int) -> Phase:
    """One phase: commands for `seconds` with `rate` foreign frames/s and the `busy` loops
    running; the figures."""
    if commands.next_raw + (seconds + 1.0) / commands.period > MAX_RAW:
        raise RuntimeError(f"phase {name}: the commands' speeds would pass the DBC's 40 m/s")
    foreign = _start_foreign(channel, rate, bus, bench_priority)
    try:   # the foreign traffic's generator ended whatever happens (the bridge gone, Ctrl-C)
        n_before = bus.foreign_seen
        cpu0, own0 = cpu_seconds(bridge.pid), cpu_seconds(os.getpid())
        busy0 = sum(cpu_seconds(p.pid) for p in busy)
        t0, t1 = commands.publish_for(seconds)
        cpu = cpu_seconds(bridge.pid) - cpu0
        bench_cpu = cpu_seconds(os.getpid()) - own0
        busy_cpu = sum(cpu_seconds(p.pid) for p in busy) - busy0
        bridge_priority, n_fifo, n_threads = fifo_threads(bridge.pid)
    finally:
        _stop_foreign(*foreign)
    time.sleep(0.1)
    foreign_frames = bus.foreign_seen - n_before
    window, latencies, in_phase = match(commands.sent, bus.frames, t0, t1)
    stamps = [ts for _, _, ts, _ in in_phase]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    frame_rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
    nan = float("nan")   # no command framed in the phase: no latency
    return Phase(name, rate, len(window), len(latencies),
                 statistics.median(latencies) if latencies else nan,
                 _p99(latencies) if latencies else nan, max(latencies, default=nan),
                 foreign_frames, cpu, frame_rate, max(gaps, default=nan), len(busy), busy_cpu,
                 thread_priority, bridge_priority, n_fifo, n_threads, bench_priority, bench_cpu,
                 sum(stop for *_, stop in in_phase), round(commands.period * RATE, 9))


def _start_bridge(channel: str, thread_priority: int, scale: float, log):
    exe = Path(sys.executable).parent / "vmpc_can_bridge"
    params = [f"channel:={channel}", "max_speed:=40.0", f"thread_priority:={thread_priority}"]
    if scale != 1.0:
        # repr of a float: "1.0", never "1" (ROS would take that for an integer parameter)
        params += [f"{k}:={round(v * scale, 9)!r}" for k, v in SCALED_BRIDGE_TIMES.items()]
    return subprocess.Popen([str(exe), "--ros-args", *(a for p in params for a in ("-p", p))],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)


def scheduling_warnings(log: Path) -> list[str]:
    """The bridge's log lines about its thread_priority that are not INFO (a refusal's WARN)."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return []
    return [line.strip() for line in lines if "thread_priority" in line and "INFO" not in line]


def _ended(bridge, log: str) -> str:
    """Why the bridge is not there: its exit code and last log line, or its log's name."""
    if bridge.poll() is None:
        return f" in time (see {log})"
    try:
        lines = Path(log).read_text(errors="replace").strip().splitlines()
    except OSError:
        lines = []
    return (f": it exited with code {bridge.returncode}"
            + (f" ({log}: {lines[-1].strip()})" if lines else f" (see {log})"))


def _stop_bridge(bridge) -> None:
    bridge.send_signal(signal.SIGINT)
    try:
        bridge.wait(10)
    except subprocess.TimeoutExpired:
        bridge.kill()


def run_bench(channel: str, seconds: float, foreign_rate: float, log_dir: Path,
              thread_priority: int = DEFAULT_PRIORITY, busy: int = 0, bench_priority: int = 0,
              scale: float = 1.0, startup_timeout: float = 300.0) -> tuple[list[Phase], str]:
    """The phases against a freshly started bridge (quiet, foreign; with `busy` > 0 the two
    again beside `busy` CPU loops) and the refusal of `bench_priority` ("" if none); raises
    RuntimeError if it cannot run."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from vmpc_ros.can.codec import McuCodec
    from vmpc_ros.core.params import config_dir
    from vmpc_ros.ros import interfaces as ifc

    codec = McuCodec(config_dir() / "mcu_chassis.dbc")
    bus = _Bus(channel, codec, scale / RATE)
    log = (log_dir / "vmpc_can_bridge.log").open("w")
    bridge = _start_bridge(channel, thread_priority, scale, log)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("can_bench", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    pub = node.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
    commands = _Commands(node, pub, scale / RATE)
    # after every thread of this process has started (rclpy's, the bus's); threads and
    # processes started later begin at the normal policy (the loops), the foreign traffic's
    # generator is given this priority when it starts
    own = apply_fifo(bench_priority, reset_on_fork=True)
    loops: list[subprocess.Popen] = []
    try:
        # a wait, not a bound: a bridge starts in 60-160 s in the emulated VM on a busy host
        deadline = time.monotonic() + startup_timeout
        while pub.get_subscription_count() == 0:
            if bridge.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the bridge did not come up{_ended(bridge, log.name)}")
            executor.spin_once(timeout_sec=0.1)
        # warm-up: until the bridge frames the commands (it tracks once it has both the MCU's
        # feedback and a command)
        first = commands.next_raw
        while not any(r >= first for _, r, _, _ in bus.frames):
            if bridge.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the bridge did not start tracking{_ended(bridge, log.name)}")
            commands.publish_for(0.5, fixed=True)
        commands.publish_for(0.5, fixed=True)
        commands.k += 1   # the phases' speeds: all above the warm-up's
        args = (channel, seconds, bus, commands, bridge)
        phases = [_phase(name, rate, *args, [], thread_priority, own.priority)
                  for name, rate in (("quiet", 0.0), ("foreign", foreign_rate))]
        if busy:
            _start_busy(busy, loops)
            phases += [_phase(name, rate, *args, loops, thread_priority, own.priority)
                       for name, rate in (("quiet_busy", 0.0), ("foreign_busy", foreign_rate))]
        return phases, own.refusal
    finally:
        _stop_busy(loops)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        bus.close()
        _stop_bridge(bridge)
        log.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--channel", default=os.environ.get("VCAN_IFACE", "vcan0"),
                        help="SocketCAN interface (default vcan0 or $VCAN_IFACE)")
    parser.add_argument("--seconds", type=float, default=5.0, help="length of each phase")
    parser.add_argument("--foreign-rate", type=float, default=1000.0,
                        help="foreign frames per second in the second phase")
    parser.add_argument("--thread-priority", type=int, default=DEFAULT_PRIORITY, metavar="P",
                        help="the bridge's thread_priority parameter (SCHED_FIFO priority of its "
                             f"threads, 0: the normal policy; default {DEFAULT_PRIORITY}, the "
                             "node's)")
    parser.add_argument("--busy", type=int, default=0, metavar="N",
                        help="run both phases again with N CPU-bound processes beside the "
                             "bridge (default 0: no busy phases)")
    parser.add_argument("--bench-priority", type=int, default=0, metavar="P",
                        help="SCHED_FIFO priority of this process's threads (the MCU's and the "
                             "controller's stand-ins; default 0: the normal policy)")
    parser.add_argument("--scale", type=float, default=1.0, metavar="K",
                        help="every CAN time x K: the bridge's command and heartbeat periods "
                             "and timeouts, this process's command and feedback periods (slow "
                             f"motion for a slow, emulated host; [1, {MAX_SCALE:g}], default 1)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    parser.add_argument("--log-dir", type=Path, default=Path("/tmp"),
                        help="where the bridge's log goes")
    args = parser.parse_args(argv)
    if not 0 <= args.busy <= MAX_BUSY:
        fail(PROG, f"--busy {args.busy} is out of range [0, {MAX_BUSY}]")
    n_phases = 4 if args.busy else 2
    # RATE x (warm-up + n_phases x seconds) commands, 0.01 m/s apart, stay below 40 m/s
    top = MAX_COMMAND_TIME / n_phases
    if not 1.0 <= args.seconds <= top:  # also refuses NaN
        fail(PROG, f"--seconds {args.seconds:g} is out of range [1, {top:g}]"
                   + (" with --busy (four phases)" if args.busy else ""))
    if not 1.0 <= args.scale <= MAX_SCALE:
        fail(PROG, f"--scale {args.scale:g} is out of range [1, {MAX_SCALE:g}]")
    if not 1.0 <= args.foreign_rate <= 5000.0:
        fail(PROG, f"--foreign-rate {args.foreign_rate:g} is out of range [1, 5000]")
    for flag, value in (("--thread-priority", args.thread_priority),
                        ("--bench-priority", args.bench_priority)):
        if not 0 <= value <= MAX_PRIORITY:
            fail(PROG, f"{flag} {value} is out of range [0, {MAX_PRIORITY}]")
    try:
        socket.if_nametoindex(args.channel)
    except OSError:
        fail(PROG, f"no CAN interface {args.channel!r} here (`make can-bench` runs this on a "
                   "vcan, in a VM where the kernel has none)")
    try:
        phases, refusal = run_bench(args.channel, args.seconds, args.foreign_rate,
                                    args.log_dir, args.thread_priority, args.busy,
                                    args.bench_priority, args.scale)
    except (RuntimeError, OSError) as exc:
        fail(PROG, str(exc))
    first = phases[0]
    print(f"{PROG}: {os.cpu_count()} CPUs here; the bridge's thread_priority "
          f"{args.thread_priority}: its threads at "
          + (f"SCHED_FIFO {first.bridge_priority} ({first.bridge_fifo_threads} of "
             f"{first.bridge_threads})" if first.bridge_fifo_threads else
             f"the normal policy (all {first.bridge_threads})")
          + "; this process's threads at "
          + (f"SCHED_FIFO {first.bench_priority}" if first.bench_priority else "the normal policy")
          + (f" (--bench-priority {args.bench_priority} refused: {refusal})" if refusal else "")
          + (f"; every CAN time x {args.scale:g} (command period "
             f"{SCALED_BRIDGE_TIMES['command_period'] * args.scale * 1e3:g} ms)"
             if args.scale != 1.0 else ""))
    for line in scheduling_warnings(args.log_dir / "vmpc_can_bridge.log"):
        print(f"{PROG}: the bridge logged: {line}")
    for p in phases:
        busy = (f"; {p.busy} busy loops: {p.busy_cpu / args.seconds * 100:.0f} % of a core"
                if p.busy else "")
        latency = (f"command-to-frame median {p.median * 1e3:.3f} ms, p99 {p.p99 * 1e3:.3f} ms, "
                   f"max {p.max * 1e3:.3f} ms" if p.matched else "no command framed")
        print(f"{p.name:12s} foreign {p.foreign_rate:6.0f} frames/s: {latency} "
              f"({p.matched}/{p.commands} commands matched, {p.foreign_frames} foreign frames "
              f"counted = {p.foreign_frames / args.seconds:.0f}/s); bridge CPU "
              f"{p.bridge_cpu / args.seconds * 100:.1f} % of a core, the bench's "
              f"{p.bench_cpu / args.seconds * 100:.0f} %; command frames "
              f"{p.frame_rate:.1f}/s, largest gap {p.max_frame_gap * 1e3:.1f} ms, "
              f"{p.stop_frames} stop frames{busy}")
        if (p.bridge_priority, p.bridge_fifo_threads) != (first.bridge_priority,
                                                          first.bridge_fifo_threads):
            print(f"{PROG}: note: in phase {p.name} {p.bridge_fifo_threads} of the bridge's "
                  f"{p.bridge_threads} threads at SCHED_FIFO {p.bridge_priority}")
    if args.json:
        args.json.write_text(json.dumps([asdict(p) for p in phases], indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
