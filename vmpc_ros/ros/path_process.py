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
at nice 0 with the normal policy (the intake's thread that starts it keeps the normal policy
under the controller's thread_priority). +10 leaves it about a tenth of a core against a busy
process of normal priority (CFS weights 110 : 1024), so that a new path still arrives within a
fraction of a second on a host with both cores busy (+19 would leave about 1.5 %: seconds). It
sends over a pipe only what the controller needs:
  ("pairing", Pairing)                     after each message (for the pairing WARN);
  ("result", stamp, reason, poses, None)   a refusal;
  ("result", stamp, "", poses, Decoded)    a pair decoded: frame id and the x, y, curvature
                                           and speed arrays (at most 4 x 8 B per pose).
In the controller's process one thread (`path_intake`) starts the child and reads it: it
receives those messages, runs `prepare` (`CommandLoop.prepare_path`: the checks and the
geometry, off the control thread) and hands the result to the control thread as PathIntake
does (`take`, `deliver`).

The pipe is a socket pair; the child's end is its inherited file descriptor, and its first
message is the child's arguments. The child ends when the controller stops it (`stop`: a
"stop" message, then SIGKILL after STOP_TIMEOUT s), when the pipe closes (the controller
died) or on a signal of its own (SIGINT is ignored; rclpy installs no handlers there).

A child that ends otherwise (killed, an error, a message that cannot be read or of the wrong
shape, the `deliver` callback raising while the child runs), or that is not up (its "started"
not received) within `start_timeout` s of its spawn (300 s: a hung start; it is then killed
with SIGKILL at once, since a child still starting reads no "stop", and the reason is "path
intake process not up within 300 s"), is restarted by the same thread
(before that, the old child is reaped: its pipe closed, which ends it, and killed after
STOP_TIMEOUT s; the error's text is the reason of its end), never by the control thread, which
never waits for a start: after a wait of `restart_delay` s (1 s), doubling with each further
end up to `restart_max_delay` s (30 s); a child that was up STABLE_RUN s (60 s) or longer makes
the next wait `restart_delay` again. While no child is up, `failure` says why and when the next
start is ("path intake process ended (exit code -9); restart 1 in 0.8 s", "...; restart 1
starting" while the new child imports rclpy and subscribes); for RESTARTED_WARN s (10 s) after
a restarted child is up `restarted` says so; `restarts` counts the children started after the
first. `deliver` raising when told of a child's end does not end the restarts: `deliver_error`
keeps it. The new child receives the latched path topics again (transient local), so the path
in use comes again with its stamp: the controller's `CommandLoop.install_path` returns False
for it and nothing of the loop's state changes; a path of another stamp is taken as always.
`stop` ends the restarts: a stop during a backoff ends it at once, and a child started while
`stop` runs is stopped by the starting thread.

The start timeout's default is far above a healthy start: about 1 s of CPU on a PC (1-3 s of
wall time on a busy 2-core host), 60-115 s for a Python process's start inside the software-
emulated VM of the CAN tests at host load 7-14; a timeout below a machine's start time would
kill every child before it is up. The controller's own wait for the first child at its start
(START_TIMEOUT, 30 s) is shorter: a slower first child is not killed then, the controller ticks
without a path until it is up (or replaced after `start_timeout`).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np

from vmpc_ros.loop.prepared_path import PathRefused, PreparedPath
from vmpc_ros.ros.path_intake import (
    MAX_PATH_POSES,
    PAIR_TIMEOUT,
    IntakeResult,
    Pairing,
    PathIntake,
    pairing_problem,
)

CHILD_NICE = 10         # the child's nice increment after start-up (module docstring)
START_TIMEOUT = 30.0    # s: the controller waits this long for the first child's subscriptions
CHILD_START_TIMEOUT = 300.0  # s: a child not up this long after its spawn is killed (docstring)
STOP_TIMEOUT = 5.0      # s: the child's clean end, then it is killed
RESTART_DELAY = 1.0     # s: the first restart's wait after a child ended (doubling ...)
RESTART_MAX_DELAY = 30.0  # s: ... up to this
STABLE_RUN = 60.0       # s: a child that ran this long makes the next wait RESTART_DELAY again
RESTARTED_WARN = 10.0   # s: how long `restarted` reports a restarted child that is up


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


_NO_PAIRING = Pairing(None, False, False, None, None)


def restart_delays(first: float, longest: float):
    """The waits before the restarts after a child's end: first, doubling, up to longest."""
    delay = first
    while True:
        yield delay
        delay = min(2.0 * delay, longest)


class PathIntakeProcess:
    """The controller's side: the children's starts, their results and their ends (module
    docstring). The same interface as PathIntake's for the node: start, stop, take,
    pairing_problem, failure, restarts, restarted, processed, pair_timeout, max_poses."""

    def __init__(self, prepare: Callable[..., PreparedPath], deliver: Callable[[], None],
                 path_topic: str, profile_topic: str, node_name: str, namespace: str = "/",
                 domain_id: int | None = None, max_poses: int = MAX_PATH_POSES,
                 pair_timeout: float = PAIR_TIMEOUT, restart_delay: float = RESTART_DELAY,
                 restart_max_delay: float = RESTART_MAX_DELAY, stable_run: float = STABLE_RUN,
                 start_timeout: float = CHILD_START_TIMEOUT):
        if not 0.0 < restart_delay <= restart_max_delay:
            raise ValueError(f"restart delays {restart_delay} s, {restart_max_delay} s: need "
                             "0 < restart_delay <= restart_max_delay")
        if not start_timeout > 0.0:
            raise ValueError(f"start timeout {start_timeout} s: need > 0")
        self._prepare, self._deliver = prepare, deliver
        self.max_poses, self.pair_timeout = int(max_poses), float(pair_timeout)
        self.restart_delay, self.restart_max_delay = float(restart_delay), \
            float(restart_max_delay)
        self.stable_run, self.start_timeout = float(stable_run), float(start_timeout)
        self._args = (path_topic, profile_topic, node_name, namespace, domain_id,
                      self.max_poses, self.pair_timeout)
        self._lock = threading.Lock()
        self._pairing = _NO_PAIRING
        self._ready: IntakeResult | None = None
        self._ended: str | None = None        # why the last child ended (None: none has)
        self._next_start: float | None = None  # monotonic time of the next start (backoff)
        self._up_since: float | None = None   # monotonic time the running child came up
        self._restarts = 0                    # children started after the first
        self._stopping = False
        self._wake = threading.Event()        # set by stop: ends a backoff at once
        self._started = threading.Event()     # the first child is up, or it ended
        self._process: subprocess.Popen | None = None  # the child from spawn to reaping
        self._conn: Connection | None = None  # the running child's pipe
        self._send_lock = threading.Lock()    # the pipe's sends: the arguments, "stop"
        self._thread: threading.Thread | None = None
        self.processed = 0                    # results received (accepted or refused)
        self.delay: float | None = None       # s: the wait before the latest restart
        self.deliver_error: str | None = None  # the latest error of `deliver` after an end

    @property
    def pid(self) -> int | None:
        """The child's process id from just after its spawn until it is reaped, starting or
        up (None before the first spawn, during a backoff and after `stop`)."""
        with self._lock:
            proc = self._process
        return None if proc is None else proc.pid

    @property
    def restarts(self) -> int:
        """Children started after the first one."""
        with self._lock:
            return self._restarts

    @property
    def failure(self) -> str | None:
        """Why no child takes the path topics now, with the restart it waits for (None while
        a child's subscriptions exist, before the first child ended, and after `stop`)."""
        with self._lock:
            ended, up, nxt, n = self._ended, self._up_since, self._next_start, self._restarts
        if ended is None or up is not None:
            return None
        if nxt is None:
            return f"{ended}; restart {n} starting"
        return f"{ended}; restart {n + 1} in {max(nxt - time.monotonic(), 0.0):.1f} s"

    def restarted(self, now: float | None = None) -> str | None:
        """For RESTARTED_WARN s after a restarted child came up: which restart it was, since
        when it is up and why the one before ended; else None."""
        now = time.monotonic() if now is None else now
        with self._lock:
            ended, up, n = self._ended, self._up_since, self._restarts
        if n == 0 or up is None or now - up > RESTARTED_WARN:
            return None
        return (f"path intake process restarted ({n} restart{'s' if n > 1 else ''}), up "
                f"{max(now - up, 0.0):.1f} s: the one before {_past(ended)}")

    def start(self) -> None:
        """Start the first child (from the supervising thread: `_supervise`)."""
        self._thread = threading.Thread(target=self._supervise, name="path_intake",
                                        daemon=True)
        self._thread.start()

    def wait_started(self, timeout: float) -> bool:
        """Wait until the first child's subscriptions exist (False: not within `timeout` s,
        or it ended: `failure`)."""
        return self._started.wait(timeout) and self.failure is None

    def wait_up(self, timeout: float, restarts: int = 0) -> bool:
        """Wait until a child started after `restarts` restarts or later is up (for tests
        and tools; polls at 20 Hz)."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                if self._up_since is not None and self._restarts >= restarts:
                    return True
            if time.monotonic() >= deadline or self._wake.wait(0.05):
                return False

    def stop(self) -> None:
        """End the intake: no restart from here on, the running child told to stop (killed
        after STOP_TIMEOUT s), the supervising thread joined."""
        with self._lock:
            self._stopping = True
            proc, conn = self._process, self._conn
        self._wake.set()
        if proc is not None:
            self._stop_child(proc, conn)
        if self._thread is not None:
            self._thread.join(2 * STOP_TIMEOUT)
        with self._lock:
            self._ended = None            # stopped: no failure to report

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

    # -- the supervising thread ---------------------------------------------------------------

    def _supervise(self) -> None:
        """Start a child, read it until it ends, wait the backoff, start the next one; until
        `stop`. An error here (the `deliver` callback raising, a message of the wrong shape)
        ends the child like its exit; its text is the reason."""
        delays = restart_delays(self.restart_delay, self.restart_max_delay)
        while True:
            try:
                reason = self._run_child()
            except Exception as exc:  # noqa: BLE001 - the restarts must outlive any error
                reason = f"path intake: {type(exc).__name__}: {exc}"
            with self._lock:
                if self._stopping:
                    return
                up = self._up_since           # set by _read when this child came up
                ran = 0.0 if up is None else time.monotonic() - up
                if ran >= self.stable_run:
                    delays = restart_delays(self.restart_delay, self.restart_max_delay)
                delay = self.delay = next(delays)
                self._ended, self._up_since = reason, None
                self._next_start = time.monotonic() + delay
                self._pairing = _NO_PAIRING   # the next child pairs what it receives anew
            self._started.set()           # a start-up wait ends too
            try:
                self._deliver()
            except Exception as exc:  # noqa: BLE001 - e.g. the node's guard condition gone
                self.deliver_error = f"{type(exc).__name__}: {exc}"
            if self._wake.wait(delay):
                return                    # stopped during the backoff
            with self._lock:
                if self._stopping:
                    return
                self._next_start = None
                self._restarts += 1

    def _run_child(self) -> str:
        """One child from its start to its end: why it ended. The child is reaped (killed
        after STOP_TIMEOUT s) whatever ends the reading, an exception included; `pid` is
        None from then on. A child that SIGKILL has not ended STOP_TIMEOUT s later (waited at
        most twice) is left to end when it wakes (the reason names it)."""
        ours, theirs = socket.socketpair()
        fd = theirs.fileno()
        # this package where the controller found it (first), whatever its sys.path
        root = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            p for p in (root, os.environ.get("PYTHONPATH", "")) if p))
        try:
            proc = subprocess.Popen(
                [sys.executable, "-c", CHILD_BOOT, str(fd)], pass_fds=(fd,), env=env,
                stdin=subprocess.DEVNULL, process_group=0)
            deadline = time.monotonic() + self.start_timeout
        except OSError as exc:
            ours.close()
            return f"path intake process not started: {exc}"
        finally:
            theirs.close()            # the child's end: EOF here once the child is gone
        reason = ""
        try:
            conn = Connection(ours.detach())
            with self._lock:
                self._process, self._conn = proc, conn
                stopping = self._stopping
            try:
                if stopping:          # stop() came during the start: it may not have seen it
                    self._stop_child(proc, conn)
                    return "stopped"
                with self._send_lock:
                    conn.send(self._args)
                reason = self._read(conn, proc, deadline)
            except (OSError, ValueError):
                pass                  # the child is gone already: its exit code says why
            finally:
                with self._send_lock:
                    conn.close()      # a child still running sees EOF and ends
        finally:
            try:
                proc.wait(STOP_TIMEOUT)
            except subprocess.TimeoutExpired:
                _kill(proc)           # closed its end and lives on: no second one beside it
            with self._lock:
                self._process = self._conn = None
        if proc.returncode is None:
            # SIGKILL is pending (e.g. in an uninterruptible sleep): it ends when it wakes, and
            # subprocess reaps it at a later spawn; the next child is started meanwhile
            return (f"path intake process {proc.pid} not reaped after SIGKILL "
                    f"({reason or 'it ended its pipe'})")
        return reason or f"path intake process ended (exit code {proc.returncode})"

    def _read(self, conn: Connection, proc: subprocess.Popen, deadline: float) -> str:
        """The child's messages until its end: an error it reported or "" (the time it came
        up is `_up_since`). A child not up at `deadline` (monotonic) is killed (it reads no
        "stop" before it is up)."""
        reason, up = "", False
        while True:
            try:
                if not up and not conn.poll(max(deadline - time.monotonic(), 0.0)):
                    _kill(proc)
                    return f"path intake process not up within {self.start_timeout:g} s"
                msg = conn.recv()
            except (EOFError, OSError):
                return reason
            except Exception as exc:  # noqa: BLE001 - an unreadable message ends the child
                _kill(proc)
                return (f"path intake: unreadable message from the child: "
                        f"{type(exc).__name__}: {exc}")
            if msg[0] == "pairing":
                with self._lock:
                    self._pairing = msg[1]
            elif msg[0] == "started":
                up = True
                with self._lock:
                    self._up_since = time.monotonic()
                self._started.set()
                self._deliver()           # the node reports the restart
            elif msg[0] == "result":
                self._result(*msg[1:])
            elif msg[0] == "error":
                reason = f"path intake process failed: {msg[1]}"

    def _stop_child(self, proc: subprocess.Popen, conn: Connection | None) -> None:
        """Tell a child to stop (its clean end: its node and participant destroyed), kill it
        after STOP_TIMEOUT s, reap it."""
        if conn is not None:
            with self._send_lock:
                try:
                    conn.send(("stop",))
                except (OSError, ValueError):
                    pass                  # the child is gone already
        try:
            proc.wait(STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            _kill(proc)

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


def _kill(proc: subprocess.Popen) -> None:
    proc.kill()
    try:
        proc.wait(STOP_TIMEOUT)
    except subprocess.TimeoutExpired:
        pass                              # unkillable (uninterruptible sleep): not reaped


def _past(reason: str | None) -> str:
    """'path intake process ended (exit code -9)' -> 'ended (exit code -9)'."""
    reason = reason or ""
    prefix = "path intake process "
    return reason[len(prefix):] if reason.startswith(prefix) else reason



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

