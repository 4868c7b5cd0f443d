"""The controller's path subscriptions in a child process: a path's size never reaches the
control loop's process.

rclpy takes a serialized message while holding the interpreter lock, copying the sample
several times (a 7.2 MB path of 100 000 poses: 24 ms of CPU during which no other thread of
the process runs Python), so no thread of the controller's process may take a big path. Here
a child process (a fresh interpreter, `python -c` importing this module only, in a process
group of its own so that a terminal's Ctrl-C does not reach it; its own rclpy context and DDS
participant, a node named `<controller>_path_intake` in the controller's namespace) holds the
raw `path` and `path_profile` subscriptions, under their names as the controller resolved
them (remappings included), with `vmpc_ros.ros.path_intake.PathIntake`: it pairs them by
stamp, refuses a path above the maximum size from its pose count, and decodes a pair with
numpy. Once its subscriptions exist it runs at a lower priority (nice +CHILD_NICE) so that
the control thread wins a contended core; its start-up (importing rclpy, about 1 s of CPU) runs
at the controller's priority. +10 leaves it about a tenth of a core against a busy process of
normal priority (CFS weights 110 : 1024), so that a new path still arrives within a fraction
of a second on a host with both cores busy (+19 would leave about 1.5 %: seconds). It sends
over a pipe only what the controller needs:
  ("pairing", Pairing)                     after each message (for the pairing WARN);
  ("result", stamp, reason, poses, None)   a refusal;
  ("result", stamp, "", poses, Decoded)    a pair decoded: frame id and the x, y, curvature
                                           and speed arrays (at most 4 x 8 B per pose).
In the controller's process a reader thread receives them, runs `prepare`
(`CommandLoop.prepare_path`: the checks and the geometry, off the control thread) and hands the
result to the control thread as PathIntake does (`take`, `deliver`).

The pipe is a socket pair; the child's end is its inherited file descriptor, and its first
message is the child's arguments. The child ends when the controller stops it (`stop`), when
the pipe closes (the controller died) or on a signal of its own (SIGINT is ignored; rclpy
installs no handlers there). A child that ends otherwise (killed, or an error) is
`failure`: "path intake process ended (exit code N)"; the controller reports it (ERROR in
its diagnostics) and keeps tracking the path it has, and no new path can arrive.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from vmpc_ros.loop.command_loop import PathRefused, PreparedPath
from vmpc_ros.ros.path_intake import (
    MAX_PATH_POSES,
    PAIR_TIMEOUT,
    IntakeResult,
    Pairing,
    PathIntake,
    pairing_problem,
)

CHILD_NICE = 10         # the child's nice increment after start-up (module docstring)
START_TIMEOUT = 30.0    # s: the controller waits this long for the child's subscriptions
STOP_TIMEOUT = 5.0      # s: the child's clean end, then it is killed


@dataclass(frozen=True)
class Decoded:
    """A path/profile pair as numpy decoded it (the arguments of `prepare` after the stamp)."""
    frame_id: str
    x: np.ndarray
    y: np.ndarray
    curvature: np.ndarray
    speed: np.ndarray


def _decoded(stamp: int, frame_id: str, x, y, curvature, speed) -> Decoded:
    return Decoded(frame_id, x, y, curvature, speed)


class PathIntakeProcess:
    """The controller's side: the child's start, its results and its end (module
    docstring). The same interface as PathIntake's for the node: start, stop, take,
    pairing_problem, pair_timeout, max_poses."""

    def __init__(self, prepare: Callable[..., PreparedPath], deliver: Callable[[], None],
                 path_topic: str, profile_topic: str, node_name: str, namespace: str = "/",
                 domain_id: int | None = None, max_poses: int = MAX_PATH_POSES,
                 pair_timeout: float = PAIR_TIMEOUT):
        self._prepare, self._deliver = prepare, deliver
        self.max_poses, self.pair_timeout = int(max_poses), float(pair_timeout)
        self._args = (path_topic, profile_topic, node_name, namespace, domain_id,
                      self.max_poses, self.pair_timeout)
        self._lock = threading.Lock()
        self._pairing = Pairing(None, False, False, None, None)
        self._ready: IntakeResult | None = None
        self._failure: str | None = None
        self._stopping = False
        self._started = threading.Event()    # the child's subscriptions exist
        self._process = None
        self._conn = None
        self._reader: threading.Thread | None = None
        self.processed = 0                   # results received (accepted or refused)

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    @property
    def failure(self) -> str | None:
        """Why the child is gone (None while it runs, and after `stop`)."""
        with self._lock:
            return self._failure

    def start(self) -> None:
        ours, theirs = socket.socketpair()
        fd = theirs.fileno()
        # this package where the controller found it (first), whatever its sys.path
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            p for p in (root, os.environ.get("PYTHONPATH", "")) if p))
        self._process = subprocess.Popen(
            [sys.executable, "-c", CHILD_BOOT, str(fd)], pass_fds=(fd,), env=env,
            stdin=subprocess.DEVNULL, process_group=0)
        theirs.close()              # the child's end: EOF here once the child is gone
        self._conn = Connection(ours.detach())
        self._conn.send(self._args)
        self._reader = threading.Thread(target=self._read, name="path_intake_reader",
                                        daemon=True)
        self._reader.start()

    def wait_started(self, timeout: float) -> bool:
        """Wait until the child's subscriptions exist (False: not within `timeout` s, or the
        child ended: `failure`)."""
        return self._started.wait(timeout) and self.failure is None

    def stop(self) -> None:
        self._stopping = True
        proc, conn = self._process, self._conn
        if proc is None:
            return
        try:
            conn.send(("stop",))
        except (OSError, ValueError):
            pass                      # the child is gone already
        try:
            proc.wait(STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(STOP_TIMEOUT)
        if self._reader is not None:
            self._reader.join(STOP_TIMEOUT)
        conn.close()

    def take(self) -> IntakeResult | None:
        """The latest result not taken yet (the control thread installs it)."""
        with self._lock:
            result, self._ready = self._ready, None
            return result

    def pairing_problem(self, now: float | None = None) -> str | None:
        """Why no pair has formed for longer than pair_timeout, or None."""
        with self._lock:
            state = self._pairing
        return pairing_problem(state, self.pair_timeout, now)

    # -- the reader thread --------------------------------------------------------------------

    def _read(self) -> None:
        conn = self._conn
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            except Exception as exc:  # noqa: BLE001 - an unreadable message ends the intake
                self._end(f"path intake: unreadable message from the child: "
                          f"{type(exc).__name__}: {exc}")
                return
            if msg[0] == "pairing":
                with self._lock:
                    self._pairing = msg[1]
            elif msg[0] == "started":
                self._started.set()
            elif msg[0] == "result":
                self._result(*msg[1:])
            elif msg[0] == "error":
                self._end(f"path intake process failed: {msg[1]}")
                return
        proc = self._process
        try:
            proc.wait(STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            pass                      # closed its end and lives on: exit code None
        self._end(f"path intake process ended (exit code {proc.returncode})")

    def _end(self, reason: str) -> None:
        if self._stopping:
            return
        with self._lock:
            if self._failure is None:
                self._failure = reason
        self._started.set()           # a start-up wait ends too
        self._deliver()

    def _result(self, stamp: int, reason: str, poses: int, decoded: Decoded | None) -> None:
        if decoded is None:
            result = IntakeResult(stamp, None, reason, poses)
        else:
            try:
                prepared = self._prepare(stamp, decoded.frame_id, decoded.x, decoded.y,
                                         decoded.curvature, decoded.speed)
                result = IntakeResult(stamp, prepared, "", poses)
            except PathRefused as exc:
                result = IntakeResult(stamp, None, str(exc), 0)
            except Exception as exc:  # noqa: BLE001 - the reader must survive any input
                result = IntakeResult(stamp, None, f"path intake error: "
                                      f"{type(exc).__name__}: {exc}", 0)
        with self._lock:
            self._ready = result
            self.processed += 1
        self._deliver()


# -- the child process --------------------------------------------------------------------------

# the child's command: SIGINT ignored first, then this module, then child_main
CHILD_BOOT = ("import signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
              "from vmpc_ros.ros.path_process import child_main; child_main(int(sys.argv[1]))")


def child_main(fd: int) -> None:
    """The child's body (module docstring): subscriptions and intake until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn = Connection(fd)
    try:
        (path_topic, profile_topic, node_name, namespace, domain_id, max_poses,
         pair_timeout) = conn.recv()
    except (EOFError, OSError, ValueError):
        return                        # the controller is gone already
    send_lock = threading.Lock()

    def send(msg) -> bool:
        try:
            with send_lock:
                conn.send(msg)
            return True
        except (OSError, ValueError):
            stop.set()                # the controller is gone
            return False

    stop = threading.Event()
    try:
        import rclpy
        from nav_msgs.msg import Path
        from sensor_msgs.msg import PointCloud2

        from vmpc_ros.ros import interfaces as ifc
        context = rclpy.Context()
        # rclpy's own SIGINT/SIGTERM handlers would replace the SIG_IGN above
        rclpy.init(args=[], context=context, domain_id=domain_id,
                   signal_handler_options=rclpy.SignalHandlerOptions.NO)
        node = rclpy.create_node(node_name, namespace=namespace, context=context,
                                 start_parameter_services=False)
        intake: PathIntake

        def deliver() -> None:
            r = intake.take()
            if r is not None:
                send(("result", r.stamp_ns, r.reason, r.poses, r.prepared))

        intake = PathIntake(_decoded, deliver, max_poses, pair_timeout)

        def offer(method):
            def callback(data: bytes) -> None:
                method(data)
                send(("pairing", intake.pairing()))
            return callback
        node.create_subscription(Path, path_topic, offer(intake.offer_path),
                                 ifc.QOS_LATCHED, raw=True)
        node.create_subscription(PointCloud2, profile_topic, offer(intake.offer_profile),
                                 ifc.QOS_LATCHED, raw=True)
        intake.start()
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        try:
            os.nice(CHILD_NICE)       # from here on below the control thread (docstring)
        except OSError:
            pass                      # not permitted here: the same priority, still apart
    except Exception as exc:  # noqa: BLE001 - reported to the controller, never a traceback
        send(("error", f"{type(exc).__name__}: {exc}"))
        return

    def watch() -> None:
        """The controller's "stop", or the pipe's end (the controller died)."""
        while True:
            try:
                if conn.recv()[0] == "stop":
                    break
            except (EOFError, OSError):
                break
        stop.set()
    threading.Thread(target=watch, name="path_intake_watch", daemon=True).start()
    send(("started",))
    try:
        while not stop.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        intake.stop()
        executor.shutdown(1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        conn.close()

