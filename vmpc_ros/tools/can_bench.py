"""vmpc-can-bench: command-to-frame latency of the can_bridge node on a real SocketCAN bus.

Starts `vmpc_can_bridge` as its own process on CHANNEL (default vcan0), plays the MCU (feedback
frames at 50 Hz, so the bridge tracks), publishes commands at 50 Hz from this process with a
unique, increasing speed each (1.00, 1.01, ... m/s), and timestamps (CLOCK_MONOTONIC, shared
by all processes) the publish and the first command frame on the bus that carries that speed
or a newer one (the bridge frames the latest command; one overtaken before the next frame is
not sent itself). Two
phases of --seconds each: a quiet bus, then --foreign-rate frames/s of foreign traffic (id
0x6F0; from can-utils' `cangen` where installed, else from a thread of this process, which
costs this process CPU). The foreign frames reported are the ones counted on the bus, and the
bridge's CPU time per phase is read from /proc.
Prints per phase the latency's median, p99 and max, the command frames' rate and largest gap
(the kernel's receive stamps; the DBC's period is 20 ms, the MCU stops after 100 ms without a
frame), and JSON with --json.

Needs the CAN interface in this network namespace: `make can-bench` provides one (a vcan, in
a VM where the kernel has none). Without it: exit 2 with the reason.
"""

from __future__ import annotations

import argparse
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

PROG = "vmpc-can-bench"
FOREIGN_ID = 0x6F0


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


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (/proc/<pid>/stat fields 14 and 15)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _p99(values: list[float]) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(0.99 * len(s)))]


class _Bus:
    """The bench's own python-can socketcan bus: the MCU's feedback and the foreign traffic
    out, the bridge's command frames in (timestamped at receipt)."""

    def __init__(self, channel: str, codec):
        import can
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
        # (monotonic at receipt, SpeedTarget raw, the kernel's receive stamp: CLOCK_REALTIME)
        self.frames: list[tuple[float, int, float]] = []
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True)
                         for f in (self._mcu, self._listen)]
        for t in self._threads:
            t.start()

    def _mcu(self):
        from vmpc_ros.can.codec import McuFeedback
        n = 0
        while not self._stop.wait(0.02):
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
                self.frames.append((time.monotonic(), int.from_bytes(msg.data[2:4], "little"),
                                    msg.timestamp))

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
    """This process's command publisher: 50 Hz, each with a unique, increasing speed (1.00,
    1.01, ... m/s, the frame's raw SpeedTarget 100, 101, ...), each send time recorded."""

    def __init__(self, node, pub):
        self.node, self.pub = node, pub
        self.sent: list[tuple[float, int]] = []   # (monotonic at publish, raw speed)
        self.k = 0

    @property
    def next_raw(self) -> int:
        return 100 + self.k

    def publish_for(self, duration: float) -> tuple[float, float]:
        from vmpc_ros.ros import interfaces as ifc
        t0 = time.monotonic()
        t_next = t0
        while time.monotonic() < t0 + duration:
            t_next += 0.02
            time.sleep(max(0.0, t_next - time.monotonic()))
            raw = 100 + self.k                 # 1.00, 1.01, ... m/s: increasing, unique
            self.k += 1
            msg = ifc.command_to_msg(ifc.Command(0.0, raw / 100.0),
                                     self.node.get_clock().now().to_msg())
            self.sent.append((time.monotonic(), raw))
            self.pub.publish(msg)
        return t0, time.monotonic()


def _start_foreign(channel: str, rate: float, bus: _Bus):
    """Foreign traffic at `rate` frames/s: (cangen process or None, thread or None, its stop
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
    elif rate > 0:
        thread = threading.Thread(target=bus.foreign, args=(rate, stop), daemon=True)
        thread.start()
    return generator, thread, stop


def _stop_foreign(generator, thread, stop: threading.Event) -> None:
    stop.set()
    if thread:
        thread.join(2.0)
    if generator:
        generator.kill()
        generator.wait(5)


def _phase(name: str, rate: float, channel: str, seconds: float, bus: _Bus,
           commands: _Commands, bridge) -> Phase:
    """One phase: commands for `seconds` with `rate` foreign frames/s; the figures."""
    foreign = _start_foreign(channel, rate, bus)
    n_before = bus.foreign_seen
    cpu0 = cpu_seconds(bridge.pid)
    t0, t1 = commands.publish_for(seconds)
    cpu = cpu_seconds(bridge.pid) - cpu0
    _stop_foreign(*foreign)
    time.sleep(0.1)
    foreign_frames = bus.foreign_seen - n_before
    frames = list(bus.frames)
    latencies = []
    window = [(t, raw) for t, raw in commands.sent if t0 <= t <= t1 - 0.05]
    for t, raw in window:
        # the first frame that carries this command or a newer one (a command that a
        # newer one overtook before the next frame is never framed itself)
        t_frame = next((tf for tf, r, _ in frames if r >= raw and tf >= t), None)
        if t_frame is not None:
            latencies.append(t_frame - t)
    if not latencies:
        raise RuntimeError(f"no command frame matched in phase {name}")
    stamps = [ts for tf, _, ts in frames if t0 <= tf <= t1]
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    frame_rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
    return Phase(name, rate, len(window), len(latencies), statistics.median(latencies),
                 _p99(latencies), max(latencies), foreign_frames, cpu, frame_rate,
                 max(gaps, default=float("nan")))


def _start_bridge(channel: str, log):
    exe = Path(sys.executable).parent / "vmpc_can_bridge"
    return subprocess.Popen([str(exe), "--ros-args", "-p", f"channel:={channel}",
                             "-p", "max_speed:=40.0"], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL)


def _stop_bridge(bridge) -> None:
    bridge.send_signal(signal.SIGINT)
    try:
        bridge.wait(10)
    except subprocess.TimeoutExpired:
        bridge.kill()


def run_bench(channel: str, seconds: float, foreign_rate: float, log_dir: Path,
              startup_timeout: float = 120.0) -> list[Phase]:
    """Both phases against a freshly started bridge; raises RuntimeError if it cannot run."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from vmpc_ros.can.codec import McuCodec
    from vmpc_ros.core.params import config_dir
    from vmpc_ros.ros import interfaces as ifc

    codec = McuCodec(config_dir() / "mcu_chassis.dbc")
    bus = _Bus(channel, codec)
    log = (log_dir / "vmpc_can_bridge.log").open("w")
    bridge = _start_bridge(channel, log)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("can_bench", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    pub = node.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
    commands = _Commands(node, pub)
    try:
        deadline = time.monotonic() + startup_timeout
        while pub.get_subscription_count() == 0:
            if bridge.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the bridge did not come up (see {log.name})")
            executor.spin_once(timeout_sec=0.1)
        # warm-up: until the bridge frames the commands (it tracks once it has both the MCU's
        # feedback and a command)
        first = commands.next_raw
        while not any(r >= first for _, r, _ in bus.frames):
            if bridge.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the bridge did not start tracking (see {log.name})")
            commands.publish_for(0.5)
        commands.publish_for(0.5)
        return [_phase(name, rate, channel, seconds, bus, commands, bridge)
                for name, rate in (("quiet", 0.0), ("foreign", foreign_rate))]
    finally:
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
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    parser.add_argument("--log-dir", type=Path, default=Path("/tmp"),
                        help="where the bridge's log goes")
    args = parser.parse_args(argv)
    if not 1.0 <= args.seconds <= 30.0:  # 50 Hz x (1 + 2 x 30) s of speeds up to 40 m/s
        raise SystemExit(f"{PROG}: error: --seconds {args.seconds:g} is out of range [1, 30]")
    if not 1.0 <= args.foreign_rate <= 5000.0:
        raise SystemExit(f"{PROG}: error: --foreign-rate {args.foreign_rate:g} is out of range "
                         "[1, 5000]")
    try:
        socket.if_nametoindex(args.channel)
    except OSError:
        print(f"{PROG}: error: no CAN interface {args.channel!r} here (`make can-bench` runs "
              "this on a vcan, in a VM where the kernel has none)", file=sys.stderr)
        return 2
    try:
        phases = run_bench(args.channel, args.seconds, args.foreign_rate, args.log_dir)
    except (RuntimeError, OSError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    for p in phases:
        print(f"{p.name:8s} foreign {p.foreign_rate:6.0f} frames/s: command-to-frame median "
              f"{p.median * 1e3:.3f} ms, p99 {p.p99 * 1e3:.3f} ms, max {p.max * 1e3:.3f} ms "
              f"({p.matched}/{p.commands} commands matched, {p.foreign_frames} foreign frames "
              f"counted = {p.foreign_frames / args.seconds:.0f}/s); bridge CPU "
              f"{p.bridge_cpu / args.seconds * 100:.1f} % of a core; command frames "
              f"{p.frame_rate:.1f}/s, largest gap {p.max_frame_gap * 1e3:.1f} ms")
    if args.json:
        args.json.write_text(json.dumps([asdict(p) for p in phases], indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
