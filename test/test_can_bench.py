"""vmpc-can-bench's parts that need no CAN interface: its argument checks (the installed
executable: one line, exit code 2, before it looks for the interface), its CPU loops beside the
bridge (--busy) and how it reads the bridge's scheduling. The bench itself runs on a vcan
(`make can-bench`, in the VM of test/vcan where the kernel has no CAN)."""

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from vmpc_ros.ros.realtime import Scheduling, log_scheduling
from vmpc_ros.tools import can_bench

BIN = Path(sys.executable).parent
NO_CAN = "vmpc_nocan0"   # an interface name no test machine has


def run(*args):
    return subprocess.run([str(BIN / "vmpc-can-bench"), "--channel", NO_CAN, *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("args, words", [
    (["--thread-priority", "100"], "--thread-priority 100 is out of range [0, 99]"),
    (["--thread-priority", "-1"], "--thread-priority -1 is out of range [0, 99]"),
    (["--bench-priority", "100"], "--bench-priority 100 is out of range [0, 99]"),
    (["--busy", "9"], "--busy 9 is out of range [0, 8]"),
    (["--busy", "-1"], "--busy -1 is out of range [0, 8]"),
    # four phases of commands 0.01 m/s apart at 50 Hz: 60 s in all stay below the DBC's 40 m/s
    (["--busy", "2", "--seconds", "16"], "--seconds 16 is out of range [1, 15] with --busy"),
    (["--seconds", "31"], "--seconds 31 is out of range [1, 30]"),
    (["--seconds", "nan"], "--seconds nan is out of range [1, 30]"),
    (["--foreign-rate", "0"], "--foreign-rate 0 is out of range [1, 5000]"),
    (["--scale", "0.5"], "--scale 0.5 is out of range [1, 10]"),
    (["--scale", "11"], "--scale 11 is out of range [1, 10]"),
])
def test_bad_arguments_exit_2_with_one_line(args, words):
    proc = run(*args)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("vmpc-can-bench: error: ") and words in lines[0], lines


def test_the_ranges_ends_are_accepted():
    """Every flag at the end of its range passes the checks: the error is then the missing
    interface's (the last check before the bench starts)."""
    proc = run("--thread-priority", "99", "--bench-priority", "0", "--busy", "8",
               "--seconds", "15", "--scale", "10")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"vmpc-can-bench: error: no CAN interface '{NO_CAN}' here")


def test_busy_loops_burn_cpu_at_the_normal_policy_and_end_by_pid():
    """--busy's processes: each a CPU loop at SCHED_OTHER (their CPU time grows by about the
    wall time they run, bounded below by a tenth of it for a shared 2-core machine), gone once
    stopped (SIGKILL: exit code -9)."""
    loops: list = []
    try:
        can_bench._start_busy(2, loops)
        for p in loops:
            assert os.sched_getscheduler(p.pid) & ~getattr(os, "SCHED_RESET_ON_FORK", 0) \
                == os.SCHED_OTHER
        cpu0 = [can_bench.cpu_seconds(p.pid) for p in loops]
        t0 = time.monotonic()
        deadline = t0 + 30.0
        while time.monotonic() < deadline and min(
                can_bench.cpu_seconds(p.pid) - c for p, c in zip(loops, cpu0)) < 0.05:
            time.sleep(0.05)
        wall = time.monotonic() - t0
        used = [can_bench.cpu_seconds(p.pid) - c for p, c in zip(loops, cpu0)]
        assert all(u >= 0.05 for u in used), used   # the loops run
        assert all(u <= wall + 0.05 for u in used), (used, wall)  # one core each at most
    finally:
        can_bench._stop_busy(loops)
    assert [p.returncode for p in loops] == [-9, -9]


def test_fifo_threads_of_a_normal_process():
    """A process at the normal policy (a child of the tests, which run at it): no thread at
    SCHED_FIFO, and every thread counted (the shell loop has one)."""
    loops: list = []
    try:
        can_bench._start_busy(1, loops)
        assert can_bench.fifo_threads(loops[0].pid) == (0, 0, 1)
    finally:
        can_bench._stop_busy(loops)


class _Logger:
    """The two calls of an rclpy logger that realtime.log_scheduling makes, as rclpy prints
    them (severity, time, node name)."""

    def __init__(self):
        self.lines = []

    def warning(self, msg):
        self.lines.append(f"[WARN] [1797585517.720440220] [can_bridge]: {msg}")

    def info(self, msg):
        self.lines.append(f"[INFO] [1797585517.720440220] [can_bridge]: {msg}")


def test_scheduling_warnings_are_the_refusal_lines(tmp_path):
    """The bridge's log: its refusal (realtime.log_scheduling's WARN) is picked, its INFO and
    other lines are not."""
    refused, applied = _Logger(), _Logger()
    log_scheduling(refused, Scheduling(0, 0, "SCHED_FIFO priority 50 refused: Operation not "
                                             "permitted"), 50)
    log_scheduling(applied, Scheduling(50, 16), 50)
    log = tmp_path / "vmpc_can_bridge.log"
    log.write_text("\n".join(["[INFO] [1797585517.5] [can_bridge]: active: commanding the MCU",
                              *refused.lines, *applied.lines]) + "\n")
    assert can_bench.scheduling_warnings(log) == refused.lines
    assert "thread_priority 50: SCHED_FIFO priority 50 refused" in refused.lines[0]
    assert can_bench.scheduling_warnings(tmp_path / "missing.log") == []


def test_match_takes_the_first_frame_after_the_publish_with_that_speed_or_newer():
    """Commands at 50 Hz (raw 100, 101, ...) and frames by hand: each command's latency is the
    stamp of the first later frame whose speed is at least its own (closed form below); a
    frame before the publish, or one with an older speed, does not count; the last 50 ms of
    commands are left out; the phase's frames are those stamped in [t0, t1]."""
    sent = [(10.0 + 0.02 * k, 100 + k) for k in range(6)]     # 10.00 .. 10.10 s
    frames = [
        (9.99, 100, 0.0, False),     # before every publish: matches nothing
        (10.005, 100, 0.0, False),   # command 0: 5 ms
        (10.021, 100, 0.0, False),   # an old speed after command 1's publish: not its frame
        (10.030, 102, 0.0, False),   # command 1: 10 ms (a newer speed: 1 was overtaken)
        (10.047, 102, 0.0, False),   # command 2 (published 10.04): 7 ms
        (10.065, 104, 0.0, False),   # command 3 (10.06): 5 ms (4 overtook it)
        (10.200, 0, 0.0, True),      # a stop frame after t1
    ]
    # the frames out of order: match sorts them by their stamps
    window, latencies, in_phase = can_bench.match(sent, list(reversed(frames)), 10.0, 10.12)
    assert [raw for _, raw in window] == [100, 101, 102, 103]   # 10.08, 10.10 > t1 - 50 ms
    assert latencies == pytest.approx([0.005, 0.010, 0.007, 0.005])
    assert [f[0] for f in in_phase] == [10.005, 10.021, 10.030, 10.047, 10.065]


def test_match_without_a_framed_command():
    """Only stop frames (speed 0) after the commands: no latency, the frames still counted."""
    sent = [(1.0 + 0.02 * k, 500 + k) for k in range(10)]
    frames = [(1.0 + 0.02 * k + 0.001, 0, 0.0, True) for k in range(10)]
    window, latencies, in_phase = can_bench.match(sent, frames, 1.0, 1.2)
    assert len(window) == 8 and latencies == [] and len(in_phase) == 10
