"""vmpc-path-bench: the controller's command rate while its path topics are flooded.

Starts vmpc_controller (config/vmpc_controller.yaml) in its own process, plays localization
in this one (odometry at 50 Hz, from a thread of its own, of a vehicle on a straight path at
5 m/s), and measures the commands it receives (receipt times, this process's monotonic clock)
in three phases:
  idle     the path once, nothing else;
  flood    a new --poses-pose path/profile pair (new stamp) every 1/--rate s;
  big      one pair of --big poses (above the controller's maximum it is refused from its
           pose count; below it, processed off the control thread); the phase lasts until
           the controller has answered it, at most ANSWER_WAIT s more;
  restart  with --kill-intake N (default 0, only with the process intake): N times, the
           controller's path intake child killed (SIGKILL), the phase lasting until the
           path in use has come again through the new child (the diagnostics'
           paths_processed grows), at most RESTART_WAIT s; one after the other, so the
           controller's restart waits double (1, 2, 4 ... s; vmpc_ros.ros.path_process).
Per phase: commands, rate (Hz, over the phase), largest and p99 gap between commands (the
phase's start and end included), and the controller's
own view from its diagnostics (command_rate_hz, command_max_gap_s, the last message); per
restart also the seconds from the kill to the new child up (`up_s`: the ERROR gone) and to the
path again (`path_s`). `--json FILE` writes them. The target: 50 Hz with no gap above 30 ms
whatever arrives. A run that cannot be measured (an argument out of range, the controller not
started or ended before it answered, no intake child to kill) ends with one line on stderr
and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from vmpc_ros.conventions import stamp_parts
from vmpc_ros.core.params import config_dir

PROG = "vmpc-path-bench"
CONFIG = config_dir() / "vmpc_controller.yaml"
SPEED = 5.0  # m/s
ODOM_PERIOD = 0.02  # s: 50 Hz
ANSWER_WAIT = 30.0  # s: the big phase's longest extension
RESTART_WAIT = 120.0  # s: a restart phase's longest duration
# the big pair's publisher process (`publish_pair`); a SIGINT during its imports ends it quietly
PUBLISHER_BOOT = ("try:\n    import sys\n    from vmpc_ros.tools.path_bench import publish_pair\n"
                  "    publish_pair(int(sys.argv[1]))\nexcept KeyboardInterrupt:\n    pass\n")


def _straight(n: int):
    from vmpc_ros.core.path import ReferencePath
    x = np.arange(n) * 0.5
    return ReferencePath.from_points(x, np.zeros(n))


def _serialized_pair(n: int):
    """A path of n poses and its profile, serialized; the stamp is patched per message."""
    from builtin_interfaces.msg import Time
    from rclpy.serialization import serialize_message

    from vmpc_ros.ros import interfaces as ifc
    path, profile = ifc.path_to_msgs(_straight(n), SPEED, Time(sec=1))
    return bytearray(serialize_message(path)), bytearray(serialize_message(profile))


def _stamped(data: bytearray, stamp_ns: int) -> bytes:
    """The message with its top-level header stamp replaced (bytes 4-11 of the CDR)."""
    out = bytearray(data)
    sec, nanosec = stamp_parts(stamp_ns)
    out[4:8] = sec.to_bytes(4, "little", signed=True)
    out[8:12] = nanosec.to_bytes(4, "little")
    return bytes(out)


def _gaps(times: list[float], start: float, end: float) -> dict:
    """Commands received in [start, end]: their rate over the whole phase, and the largest
    and p99 gap, the phase's start and end counting as the edges of the first and last."""
    t = np.asarray([x for x in times if start <= x <= end])
    d = np.diff(np.concatenate(([start], t, [end])))
    return {"commands": int(t.size), "rate_hz": float(t.size / (end - start)),
            "max_gap_s": float(d.max()), "p99_gap_s": float(np.percentile(d, 99))}


def intake_child(pid: int) -> int | None:
    """The path intake child among the descendants of process `pid` (/proc lists a child
    under the thread that started it), or None."""
    todo, seen = [pid], set()
    while todo:
        p = todo.pop()
        seen.add(p)
        try:
            tasks = list(Path(f"/proc/{p}/task").iterdir())
        except OSError:
            continue
        for task in tasks:
            try:
                children = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            for c in children:
                try:
                    if b"vmpc_ros.ros.path_process" in Path(f"/proc/{c}/cmdline").read_bytes():
                        return c
                except OSError:
                    continue
                if c not in seen:
                    todo.append(c)
    return None


def measure(seconds: float, poses: int, rate: float, big: int, log: Path,
            controller_cmd: list[str] | None = None, intake: str = "",
            kill_intake: int = 0) -> dict:
    """Run the three phases (module docstring) and return their figures."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry, Path as PathMsg
    from sensor_msgs.msg import JointState, PointCloud2

    from vmpc_ros.ros import interfaces as ifc
    small = _serialized_pair(poses)
    big_publisher: list[subprocess.Popen] = []
    cmd = controller_cmd or [str(Path(sys.executable).parent / "vmpc_controller")]
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w") as log_file:
        extra = [] if not intake else ["-p", f"path_intake_process:={intake == 'process'}"]
        proc = subprocess.Popen([*cmd, "--ros-args", "--params-file", str(CONFIG), *extra],
                                stdout=log_file, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=dict(os.environ))
    rclpy.init()
    node = rclpy.create_node("vmpc_path_bench")
    times: list[float] = []
    odom_times: list[float] = []     # when this process published each odometry
    diags: list[dict] = []
    node.create_subscription(JointState, ifc.TOPIC_COMMAND,
                             lambda m: times.append(time.monotonic()), ifc.QOS_DEFAULT)

    def on_diag(m):
        for st in m.status:
            if st.name == "vmpc_controller":
                diags.append({"message": st.message, "level": int.from_bytes(st.level, "little")
                              if isinstance(st.level, bytes) else int(st.level),
                              **{kv.key: kv.value for kv in st.values}})
    node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, on_diag, ifc.QOS_DEFAULT)
    pub_path = node.create_publisher(PathMsg, ifc.TOPIC_PATH, ifc.QOS_LATCHED)
    pub_prof = node.create_publisher(PointCloud2, ifc.TOPIC_PATH_PROFILE, ifc.QOS_LATCHED)
    pub_odom = node.create_publisher(Odometry, ifc.TOPIC_ODOM, ifc.QOS_DEFAULT)

    def odom():
        msg = Odometry()
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.header.frame_id, msg.child_frame_id = ifc.MAP_FRAME, ifc.BASE_FRAME
        msg.pose.pose.position.x, msg.pose.pose.position.y = 10.0, 0.1
        msg.pose.pose.orientation.w = 1.0
        msg.twist.twist.linear.x = SPEED
        pub_odom.publish(msg)
        odom_times.append(time.monotonic())

    # the odometry from a thread of its own: publishing a big path takes this process tens of
    # milliseconds (400 000 poses: about 0.1 s), which must not delay the controller's input
    stop_odom = threading.Event()

    def odom_thread() -> None:
        next_t = time.monotonic()
        while not stop_odom.wait(max(0.0, next_t - time.monotonic())):
            odom()
            next_t = max(next_t + ODOM_PERIOD, time.monotonic() - ODOM_PERIOD)
    odom_worker = threading.Thread(target=odom_thread, name="odometry", daemon=True)
    odom_worker.start()

    def spin_for(duration: float, every: float = 0.0, action=None) -> None:
        end, next_action = time.monotonic() + duration, time.monotonic()
        while time.monotonic() < end:
            if action is not None and time.monotonic() >= next_action:
                action()
                next_action += every
            rclpy.spin_once(node, timeout_sec=0.005)

    stamp = [node.get_clock().now().nanoseconds]

    def send(pair) -> None:
        stamp[0] += 1_000_000        # a new stamp: a new path for the controller
        pub_path.publish(_stamped(pair[0], stamp[0]))
        pub_prof.publish(_stamped(pair[1], stamp[0]))

    def start_big() -> subprocess.Popen:
        """The big pair's publisher, a process of its own (publishing megabytes holds this
        process and its odometry thread for tens of milliseconds, which would be the bench's
        stall, not the controller's), started before the phases: it builds the pair (seconds
        of CPU for 100 000 poses) and discovers the graph, then waits for `go`. The bench's
        SIGINT (`_end`) may come while it still imports (a run that ends early): quiet then
        too, no traceback on the bench's stderr."""
        return subprocess.Popen(
            [sys.executable, "-c", PUBLISHER_BOOT, str(big)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=dict(os.environ), text=True)

    def send_big() -> None:
        stamp[0] += 1_000_000
        big_publisher[0].stdin.write(f"{stamp[0]}\n")
        big_publisher[0].stdin.flush()

    result: dict = {"poses": poses, "rate_hz": rate, "big_poses": big, "seconds": seconds,
                    "intake": intake or "default"}
    try:
        big_publisher.append(start_big())   # built while the controller starts
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and (pub_path.get_subscription_count() == 0
                                               or len(times) < 10):
            if proc.poll() is not None:
                lines = [x for x in log.read_text(errors="replace").splitlines() if x.strip()]
                raise RuntimeError(f"vmpc_controller ended (exit code {proc.returncode}) "
                                   f"before it answered: {lines[-1] if lines else 'no output'}"
                                   f" (its log: {log})")
            spin_for(0.1)
        ready = ""
        while ready != "ready":   # read without blocking: this process keeps spinning
            if select.select([big_publisher[0].stdout], [], [], 0.0)[0]:
                ready = big_publisher[0].stdout.readline().strip()
            if not ready and big_publisher[0].poll() is not None:
                raise RuntimeError("the big pair's publisher ended before it was ready")
            spin_for(0.05)
        send(small)
        # the first path taken, tracking; the controller's figures (over COMMAND_WINDOW s)
        # then cover no start-up
        spin_for(2.0)
        for phase, every, action, pre in (
                ("idle", 0.0, None, None),
                ("flood", 1.0 / rate, lambda: send(small), None),
                ("big", 0.0, None, send_big)):
            n_diags, start = len(diags), time.monotonic()
            if pre is not None:
                pre()
            spin_for(seconds, every, action)
            if phase == "big":
                # a big path takes a while through DDS on a busy host: the phase lasts until
                # the controller has answered it (at most ANSWER_WAIT s more)
                def answered(first: int = n_diags) -> bool:
                    return any(d["message"].startswith("path refused")
                               or d.get("path_stamp_ns") == str(stamp[0]) for d in diags[first:])
                end = time.monotonic() + ANSWER_WAIT
                while not answered() and time.monotonic() < end:
                    spin_for(0.1)
            figures = _gaps(times, start, time.monotonic())
            figures["odom_max_gap_s"] = _gaps(odom_times, start, time.monotonic())["max_gap_s"]
            seen = diags[n_diags:]
            # tick diagnostics only: a refused path's diagnostic carries no command figures
            ticks = [d for d in seen if "command_rate_hz" in d]
            last = ticks[-1] if ticks else {}
            figures["controller_command_rate_hz"] = float(last.get("command_rate_hz", "nan"))
            figures["controller_command_max_gap_s"] = max(
                (float(d["command_max_gap_s"]) for d in ticks), default=float("nan"))
            figures["messages"] = sorted({d["message"] for d in seen})
            figures["last_path_stamp_ns"] = last.get("path_stamp_ns", "")
            figures["last_sent_stamp_ns"] = str(stamp[0])
            result[phase] = figures
        restarts = []
        for _ in range(kill_intake):
            child = intake_child(proc.pid)
            if child is None:
                raise RuntimeError("no path intake child to kill: the controller runs its "
                                   "path intake in a thread (path_intake_process false), or "
                                   f"its child has not been restarted yet (its log: {log})")
            n_diags = len(diags)
            last = next((d for d in reversed(diags) if "paths_processed" in d), {})
            before = int(last.get("paths_processed", 0))
            restarted = int(last.get("path_intake_restarts", 0))
            start = time.monotonic()
            os.kill(child, signal.SIGKILL)   # the controller's child, started for this bench
            up = path = None
            while time.monotonic() < start + RESTART_WAIT and path is None:
                spin_for(0.02)
                for d in diags[n_diags:]:
                    if "paths_processed" not in d:
                        continue
                    # up: restarted, and no "...; restart N in/starting" any more
                    if up is None and int(d["path_intake_restarts"]) > restarted and \
                            "; restart " not in d.get("path_intake", ""):
                        up = time.monotonic() - start
                    if int(d["paths_processed"]) > before:
                        path = time.monotonic() - start
                        break
            figures = _gaps(times, start, time.monotonic())
            seen = [d for d in diags[n_diags:] if "command_max_gap_s" in d]
            figures["controller_command_max_gap_s"] = max(
                (float(d["command_max_gap_s"]) for d in seen), default=float("nan"))
            figures["up_s"] = float("nan") if up is None else up
            figures["path_s"] = float("nan") if path is None else path
            # what the diagnostics said of the intake, its seconds left out
            figures["messages"] = sorted({re.sub(r"\d+\.\d s", "N s", d.get("path_intake", ""))
                                          for d in seen} - {""})
            restarts.append(figures)
        result["restart"] = restarts
    finally:
        for other in big_publisher:
            _end(other)
        stop_odom.set()
        odom_worker.join(2.0)
        node.destroy_node()
        rclpy.try_shutdown()
        _end(proc)
    return result


def publish_pair(n: int) -> None:
    """Build one path/profile pair of `n` poses, print `ready`, then publish it (latched)
    stamped with the nanoseconds of the first line read from stdin, and keep it until SIGINT
    (the big phase runs this in a process of its own)."""
    import rclpy
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import PointCloud2

    from vmpc_ros.ros import interfaces as ifc
    path, profile = _serialized_pair(n)
    rclpy.init()
    node = rclpy.create_node("vmpc_path_bench_big")
    pub_path = node.create_publisher(PathMsg, ifc.TOPIC_PATH, ifc.QOS_LATCHED)
    pub_prof = node.create_publisher(PointCloud2, ifc.TOPIC_PATH_PROFILE, ifc.QOS_LATCHED)
    deadline = time.monotonic() + 10.0   # the controller's path subscriptions found
    while pub_path.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    print("ready", flush=True)
    try:
        line = sys.stdin.readline()
        if line.strip():
            stamp_ns = int(line)
            pub_path.publish(_stamped(path, stamp_ns))
            pub_prof.publish(_stamped(profile, stamp_ns))
        while rclpy.ok():
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def _end(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _error(reason: str) -> int:
    """One line on stderr; the exit code of a bad run (2)."""
    print(f"{PROG}: error: {' '.join(reason.split())}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds per phase")
    parser.add_argument("--poses", type=int, default=3000, help="poses of the flood's paths")
    parser.add_argument("--rate", type=float, default=10.0, help="flood rate, pairs per second")
    parser.add_argument("--big", type=int, default=100_000, help="poses of the big path")
    parser.add_argument("--intake", choices=("process", "thread"), default=None,
                        help="the controller's path intake (its parameter "
                             "path_intake_process; default: the controller's default)")
    parser.add_argument("--kill-intake", type=int, default=0, metavar="N",
                        help="then kill the controller's path intake child N times, one "
                             "after the other (module docstring), default 0")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--log", type=Path, default=Path("out/path_bench/vmpc_controller.log"))
    parser.add_argument("--controller-cmd", nargs="+", default=None, metavar="ARG",
                        help="command that starts the controller (default: the installed "
                             "vmpc_controller), e.g. to measure another checkout")
    args = parser.parse_args(argv)
    if not 1.0 <= args.seconds <= 600.0:
        return _error(f"--seconds {args.seconds:g} is out of range [1, 600]")
    if not (3 <= args.poses <= 1_000_000 and 3 <= args.big <= 1_000_000):
        return _error("--poses and --big must be in [3, 1000000]")
    if not 0.1 <= args.rate <= 100.0:
        return _error(f"--rate {args.rate:g} is out of range [0.1, 100]")
    if not 0 <= args.kill_intake <= 10 or (args.kill_intake and args.intake == "thread"):
        return _error(f"--kill-intake {args.kill_intake} must be in [0, 10] and needs the "
                      "process intake")
    try:
        result = measure(args.seconds, args.poses, args.rate, args.big, args.log,
                         args.controller_cmd, args.intake or "", args.kill_intake)
    except (RuntimeError, OSError) as exc:   # the controller not started, ended, no child
        return _error(str(exc))
    for phase in ("idle", "flood", "big"):
        f = result[phase]
        print(f"{PROG}: {phase:5s}: {f['commands']} commands, {f['rate_hz']:.1f} Hz, max gap "
              f"{1000 * f['max_gap_s']:.1f} ms, p99 gap {1000 * f['p99_gap_s']:.1f} ms; the "
              f"controller says {f['controller_command_rate_hz']:.1f} Hz, max gap "
              f"{1000 * f['controller_command_max_gap_s']:.1f} ms; odometry sent with max gap "
              f"{1000 * f['odom_max_gap_s']:.1f} ms; {'; '.join(f['messages'])}")
    for i, f in enumerate(result["restart"], 1):
        print(f"{PROG}: restart {i}: {f['commands']} commands, {f['rate_hz']:.1f} Hz, max gap "
              f"{1000 * f['max_gap_s']:.1f} ms, p99 gap {1000 * f['p99_gap_s']:.1f} ms; the "
              f"controller says max gap {1000 * f['controller_command_max_gap_s']:.1f} ms; "
              f"child up again {f['up_s']:.2f} s, the path again {f['path_s']:.2f} s after "
              f"the kill")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
