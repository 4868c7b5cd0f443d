"""vmpc_controller: the VMPC path-tracking controller as a ROS 2 node (thin adapter).

Subscribes `odom` (nav_msgs/Odometry: pose in map, twist in base_link; taken serialized and
read by `vmpc_ros.ros.control_cdr`; bytes it cannot read, e.g. big-endian CDR, are deserialized
by rclpy instead and counted, `odom_fallback_decoded`; bytes neither reads are counted,
`odom_undecodable` with `odom_undecodable_reason`, the diagnostics WARN while the latest
odometry is such, and they are ignored like a corrupt odometry: the odometry timeout stops the
vehicle, and in lockstep, where they have no stamp to answer, the /clock watchdog answers the
instant), `path` and
`path_profile` (latched; paired by header stamp, see vmpc_ros.ros.interfaces; taken serialized
and paired, bounded to MAX_PATH_POSES poses and decoded by `vmpc_ros.ros.path_intake` in a
child process, `vmpc_ros.ros.path_process`, so that a big path never reaches this process
(`path_intake_process: false`: in a worker thread of this one), checked in a thread of this
process and installed between two ticks; a pair whose stamps differ for more than 1 s is a WARN
in the diagnostics). A child that ends, or is not up within `path_intake_start_timeout`
(300 s: then killed), is started again by the intake's own thread after
`path_intake_restart_delay` (1 s), doubling up to `path_intake_restart_max_delay` (30 s); until
the new child is up the diagnostics say ERROR with why and when (`path_intake`: "path intake
process ended (exit code -9); restart 1 in 0.8 s"), for 10 s after it is up WARN (`path_intake`:
"path intake process restarted (1 restart), up 2.1 s: ..."), and `path_intake_restarts`
counts the restarts in every report (`paths_processed`: the pairs the intake delivered,
accepted or refused). The path in use is kept throughout: the new child receives the latched
path again, which `CommandLoop.install_path` refuses for its stamp (the loop's state stays).
Each tick runs
one `vmpc_ros.loop.command_loop.CommandLoop.tick` (watchdogs, tracking error, delay
compensation, `PathTrackingController.step`, speed command: see that module) and publishes the
command (`command`, sensor_msgs/JointState: front wheel angle and speed, stamped with the tick's
time; written into its serialized bytes in place, `control_cdr.CommandBytes`) first; what the
reports need is kept with the tick, and a guard condition's callback publishes them after it
(the executor serves a pending odometry before a guard condition, so the reports never delay a
command): every `diagnostics_every` ticks (and whenever the stop reason
changes, so the first tick says why the vehicle stands) the predicted trajectory
(`predicted_path`) and `diagnostics` (status, build/solve time, iterations, e_y, e_phi, slack,
stop reason, what triggered the tick; the command rate `command_rate_hz` and the largest gap
between two commands `command_max_gap_s` over the last 5 s of the node's clock; the objects
that `main` moved to the garbage collector's permanent generation after start-up,
`gc_frozen_objects`, `ros.main.run`'s `freeze_gc`; and the inputs
of the tick: its time `tick_ns` and tick number, the header stamp of the odometry it used
`odom_stamp_ns` and of the path `path_stamp_ns`, integer nanoseconds, and `odom_key` (its x, y,
v_x exactly, for a stamp that came several times), so that `vmpc-rerun` can replay a recorded
drive tick by tick; that needs `diagnostics_every: 1` while recording).

When a tick runs (T = the controller's period, 0.02 s, from the controller YAML):
- `trigger: odom` (the default): on each odometry message, at most one per half period (a
  watchdog tick does not count: the odometry that comes after it is answered at once), so the
  command follows the odometry it answers without waiting; a timer at T on the node clock is
  the watchdog: 1.5 T without an odometry tick, it ticks (the loop's odometry timeout then
  stops the vehicle). The first tick comes with the first odometry or the first timer period of
  the clock (with use_sim_time: the first /clock), whichever is first: until odometry and path
  are valid the command is a stand-still (or a controlled stop of a vehicle already driven) and
  the diagnostics give the reason.
- `trigger: timer`: every T on the node clock (the odometry waits up to a
  period).
- `lockstep: true` (with a simulator in lockstep, use_sim_time): the tick of time t_n runs on
  the odometry stamped t_n, t_n a multiple of T, once `/clock` has reached t_n (an odometry
  that comes first waits for the clock); the tick's time is t_n, the odometry's age 0, the
  command is stamped t_n. Each t_n is answered once: a repeated odometry of t_n re-sends the
  same command. The first answer waits for the path (up to `start_path_timeout` of wall time),
  so that simulated time starts with a controller that has its path. Watchdog: a `/clock` at
  t_n while t_{n-1} went unanswered (the simulator timed out: no odometry) ticks at t_n with
  the last odometry (stale: the loop stops the vehicle), and so does every following `/clock`
  instant until an odometry of a control instant comes again.

Watchdogs (a safe stop = speed ramped to 0 at the deceleration limit, steering held):
- no path, or `odom` older than `odom_timeout`: stop while the condition lasts;
- |e_y| or |e_phi| beyond `max_lateral_error` / `max_heading_error`: stop and ERROR, latched
  until a new path arrives;
- `max_qp_failures` consecutive ticks without a QP solution: stop and ERROR, latched likewise.

Scheduling: once the node is built, its main (`ros.main.run`) runs every thread of the process
(the executor's, which ticks, and the DDS middleware's, which receive the odometry) with
SCHED_FIFO at `thread_priority` (default 50; 0: the normal policy), so that no normal process of
the host preempts a tick (`vmpc_ros.ros.realtime`; the diagnostics' `thread_priority` is the
priority in force, 0 when refused: without CAP_SYS_NICE or an rtprio limit the node warns once
and keeps the normal policy). The path intake's thread (background work) and the threads and
processes started later (the intake's children) keep the normal policy.

Parameters: the structural ones (files, schedule) are read-only; the weights and limits of the
controller can be re-tuned live (the same ranges as config/controller.yaml; a bad value is
rejected with its reason and the old value kept), and so can the speed and watchdog settings.
`use_sim_time` is fixed at start-up: a live change is refused (`ros.parameters.validator`).
A live change is validated in the on-set callback and applied in the post-set callback
(`ros.parameters.handle_changes`).
"""

from __future__ import annotations

import cProfile
import gc
import math
import os
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState, PointCloud2

from vmpc_ros.conventions import NS, quaternion_of_yaw, stamp_ns, stamp_parts
from vmpc_ros.core.params import RETUNABLE, ConfigError, ParamSpec, retunable_specs
from vmpc_ros.loop.command_loop import (
    QP_SOLVER_PARAM,
    SETTINGS,
    STRUCTURAL_DEFAULTS,
    CommandLoop,
    LoopSettings,
    OdomSample,
    TickResult,
    load_configs,
    odom_key,
    odom_sample,
    prediction_points,
)
from vmpc_ros.ros import control_cdr, interfaces as ifc
from vmpc_ros.ros.cdr import CdrError
from vmpc_ros.ros.main import rcl_message, run
from vmpc_ros.ros.parameters import declare_all, handle_changes
from vmpc_ros.ros.path_intake import PathIntake
from vmpc_ros.ros.path_process import (
    CHILD_START_TIMEOUT,
    RESTART_DELAY,
    RESTART_MAX_DELAY,
    STABLE_RUN,
    START_TIMEOUT,
    PathIntakeProcess,
)
from vmpc_ros.ros.realtime import Scheduling, thread_priority_spec

_D = STRUCTURAL_DEFAULTS
STRUCTURAL = (
    ParamSpec("vehicle_file", _D["vehicle_file"], "vehicle YAML (empty: config/vehicle_sedan.yaml)",
              read_only=True),
    ParamSpec("controller_file", _D["controller_file"],
              "controller YAML (empty: config/controller.yaml)", read_only=True),
    ParamSpec("schedule", _D["schedule"],
              "schedule of the controller YAML (vmpc, vmpc_nc16, mpc, mpc_long)", read_only=True),
    QP_SOLVER_PARAM,
    ParamSpec("trigger", _D["trigger"], "odom: a tick on each odometry message, at most one per "
              "half period, with the timer as a watchdog when odometry is missing; timer: a tick "
              "every control period (the odometry waits up to a period)", read_only=True),
    ParamSpec("lockstep", False, "tick on the odometry stamped at each multiple of the control "
              "period once /clock has reached it, the command stamped with it (a simulator in "
              "lockstep, use_sim_time); trigger is then not used", read_only=True),
    ParamSpec("start_path_timeout", 10.0, "lockstep: the first answer waits this long (wall time) "
              "for the path, then answers without one (a stand-still)", "s", 0.0, 600.0,
              read_only=True),
    ParamSpec("path_intake_process", True, "take the path topics in a child process (its own "
              "DDS participant: a big path never reaches this process); false: in a worker "
              "thread of this process (taking a big path then holds the interpreter lock, "
              "delaying the commands)", read_only=True),
    ParamSpec("path_intake_restart_delay", RESTART_DELAY, "path_intake_process: the wait "
              "before a new child is started after the intake's child ended, doubled after "
              "each further end up to path_intake_restart_max_delay (back to this once a "
              f"child ran {STABLE_RUN:g} s)", "s", 0.1, 3600.0, read_only=True),
    ParamSpec("path_intake_restart_max_delay", RESTART_MAX_DELAY, "path_intake_process: the "
              "longest wait between two starts of the intake's child (not below "
              "path_intake_restart_delay)", "s", 0.1, 3600.0, read_only=True),
    ParamSpec("path_intake_start_timeout", CHILD_START_TIMEOUT, "path_intake_process: a child "
              "not up (its subscriptions) this long after its spawn is killed and counts as "
              "ended (the same restart as a crash); far above a start's time on the machine "
              "(1-3 s on a PC, minutes in a software-emulated VM)", "s", 1.0, 3600.0,
              read_only=True),
    thread_priority_spec("the tick's and the DDS threads that receive the odometry"),
)
LIVE = SETTINGS + (
    ParamSpec("diagnostics_every", 5, "publish diagnostics and the predicted path every N ticks",
              "ticks", 1, 1000),
)
NODE_ONLY = ("diagnostics_every",)
COMMAND_WINDOW = 5.0   # s of the node's clock over which the command rate is reported
# benchmarks only (vmpc-node-bench --profile): a file name in this environment variable makes
# the node profile its executor thread with cProfile from start-up to shutdown and write the
# statistics there (pstats format)
PROFILE_ENV = "VMPC_CONTROLLER_PROFILE"


@dataclass
class _Odom:
    sample: OdomSample | None  # None: unusable (lockstep still answers it)
    received: float      # perf_counter at receipt
    index: int           # 1-based receipt number among all odometry messages (corrupt included)
    grid_ns: int = -1    # lockstep: the control instant t_n it is stamped with
    answered: bool = False  # a command computed from it went out (its latency is measured)


@dataclass
class _Report:
    """What a tick's diagnostics and predicted path need, kept when the command is out."""
    tick: TickResult
    trigger: str
    odom: _Odom | None
    number: int              # the tick's number (1-based)
    tick_time: float         # s, wall time of the tick up to the command published
    tick_cpu_time: float     # s, its CPU time
    loop_cpu_time: float     # s, the CPU time of its CommandLoop.tick (the rest: stamping and
                             # publishing the command)
    odom_latency: float      # s, odometry receipt -> the first command computed from it
                             # published (NaN: none, or a later tick on the same odometry)
    speed_command: float | None
    rebuilds: int
    monotonic: float         # time.monotonic() at the tick (the path pairing check's time)
    path: Any                # the ReferencePath the tick used
    schedule: Any            # the controller's schedule of the tick
    rate: tuple[float, float]  # (command rate Hz, largest gap s) at the tick
    odom_fallback_decoded: int  # odometry messages control_cdr could not read, rclpy could
    odom_undecodable: int    # ... neither could
    odom_bad_reason: str     # why the last undecodable one could not be read
    odom_bad_last: bool      # the latest odometry message was undecodable


# lockstep: an odometry stamp this close to a multiple of the period is that instant (a stamp
# that went through float seconds may be 1 ns off)
GRID_TOLERANCE_NS = 1000
# a pose or twist variance this large means "no estimate" (localization_bridge marks the blocks
# it has no estimate for with UNESTIMATED_VARIANCE = 1e6): such an odometry is none for the loop
NO_ESTIMATE_VARIANCE = 1e5


def no_estimate(pose_covariance, twist_covariance) -> bool:
    """True if the covariances (an Odometry's, 36 values each) say the position or the speed
    has no estimate."""
    pc, tc = pose_covariance, twist_covariance
    return (not pc[0] < NO_ESTIMATE_VARIANCE or not pc[7] < NO_ESTIMATE_VARIANCE
            or not tc[0] < NO_ESTIMATE_VARIANCE)


def command_bytes() -> control_cdr.CommandBytes | None:
    """The command written in place as bytes (`control_cdr.CommandBytes`), if rclpy reads them
    as the command they were set to (checked on one); None: publish messages."""
    try:
        out = control_cdr.CommandBytes(serialize_message(
            ifc.command_to_msg(ifc.Command(0.0, 0.0), ifc.ns_to_stamp(0))))
        probe = deserialize_message(out.set(12, 345, -0.125, 3.5), JointState)
    except (CdrError, RuntimeError):  # (rclpy raises RuntimeError for bytes it cannot read)
        return None
    expected = ifc.command_to_msg(ifc.Command(-0.125, 3.5), ifc.ns_to_stamp(12 * NS + 345))
    return out if probe == expected else None


class VmpcControllerNode(Node):
    # background work that keeps the normal policy under thread_priority (ros.main.run): the
    # path intake's thread (it prepares a new path, up to 25 ms of CPU for a big one, and starts
    # the intake's children)
    background_threads = ("path_intake",)

    def __init__(self):
        super().__init__("vmpc_controller")
        s = declare_all(self, STRUCTURAL)
        if s["trigger"] not in ("timer", "odom"):
            raise ConfigError(f"trigger = {s['trigger']!r} is not timer or odom")
        if s["path_intake_restart_max_delay"] < s["path_intake_restart_delay"]:
            raise ConfigError(
                f"path_intake_restart_max_delay = {s['path_intake_restart_max_delay']:g} s is "
                f"below path_intake_restart_delay = {s['path_intake_restart_delay']:g} s")
        vehicle, params = load_configs(s["vehicle_file"], s["controller_file"], s["schedule"],
                                       s["qp_solver"])
        self.tuning = retunable_specs(params)
        t = declare_all(self, self.tuning)
        self.settings = declare_all(self, LIVE)
        self.loop = CommandLoop(vehicle, params, LoopSettings(
            **{k: v for k, v in self.settings.items() if k not in NODE_ONLY}))
        self.controller = self.loop.controller
        if t:
            self.controller.retune(**t)  # a params file may override the YAML's weights/limits
        # a live change: each value checked against its spec (the same ranges as
        # controller.yaml and the loop's settings), then applied between two ticks
        handle_changes(self, self.tuning + LIVE, None, self._apply)
        self.period = params.control_period

        self.pub_cmd = self.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
        # the command, built once: each tick sets its stamp and two numbers in place, in the
        # serialized bytes (published as they are), or else in the message (publish
        # serializes it at once, so the next tick may change it)
        self._cmd_bytes = command_bytes()
        self._cmd_msg = ifc.command_to_msg(ifc.Command(0.0, 0.0), ifc.ns_to_stamp(0))
        self.pub_pred = self.create_publisher(Path, ifc.TOPIC_PREDICTED_PATH, ifc.QOS_LATEST)
        self.pub_diag = self.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                              ifc.QOS_DEFAULT)
        self.lockstep = bool(s["lockstep"])
        self._start_path_timeout = float(s["start_path_timeout"])
        self._period_ns = int(round(self.period * NS))
        self._clock_ns = -1                  # lockstep: the newest /clock received
        self._grid_odom: _Odom | None = None  # lockstep: odometry of t_n waiting for its tick
        self._answered_ns = -1               # lockstep: the newest t_n answered
        self._answer: bytes | JointState | None = None  # the command once t_n is answered
        self._odom_missing = False           # lockstep: the /clock watchdog answers
        self._wait_reported = -math.inf      # lockstep: the last "waiting for the path" (s)
        self._started = time.monotonic()
        self._last_reason: str | None = None
        if self.lockstep:
            # before odom: an odometry and a /clock ready together give the tick in _on_odom
            self.create_subscription(ClockMsg, ifc.TOPIC_CLOCK, self._on_clock, ifc.QOS_DEFAULT)
        # raw: decoded by control_cdr (rclpy's conversion to Python objects costs more)
        self.create_subscription(Odometry, ifc.TOPIC_ODOM, self._on_odom, ifc.QOS_DEFAULT,
                                 raw=True)
        # the path topics raw: decoded and checked off this thread (vmpc_ros.ros.path_intake)
        self._path_ready = self.create_guard_condition(self._on_path_ready)
        # a tick's diagnostics and predicted path, published after its command
        self._reports: deque[_Report] = deque()
        self._reports_ready = self.create_guard_condition(self.publish_reports)
        self._diag_values: dict[str, KeyValue] = {}  # one KeyValue per key, its value set
        self._pred_msg = Path()  # the predicted path, its poses kept from tick to tick
        self._pred_msg.header.frame_id = ifc.MAP_FRAME
        self._intake_logged = (0, False)  # (restarts, down) the log has told of
        # the thread_priority in force: ros.main.run sets it once the node is built (threads
        # and processes started later, the intake's children, keep the normal policy)
        self.scheduling = Scheduling(0, 0)
        if s["path_intake_process"]:
            # in a child process (vmpc_ros.ros.path_process), under the names resolved here
            self._intake = PathIntakeProcess(
                self.loop.prepare_path, self._path_ready.trigger,
                self.resolve_topic_name(ifc.TOPIC_PATH),
                self.resolve_topic_name(ifc.TOPIC_PATH_PROFILE),
                f"{self.get_name()}_path_intake", self.get_namespace(),
                self.context.get_domain_id(),
                restart_delay=s["path_intake_restart_delay"],
                restart_max_delay=s["path_intake_restart_max_delay"],
                start_timeout=s["path_intake_start_timeout"])
            self._intake.start()
            # the path subscriptions exist before the first tick, as the thread intake's do
            # (a fresh interpreter importing rclpy: about 1 s, several on a busy host); the
            # wait ends early if the child ends (killed at path_intake_start_timeout if that
            # is shorter)
            if not self._intake.wait_started(START_TIMEOUT):
                if self._intake.failure is not None:
                    self._log_intake()    # the child ended: said once (not again at its
                                          # notification, _on_path_ready)
                else:
                    self.get_logger().error(
                        f"path intake process not up after {START_TIMEOUT:g} s: paths are "
                        "taken once it is (a child not up within path_intake_start_timeout "
                        f"= {s['path_intake_start_timeout']:g} s is replaced)")
        else:
            self._intake = PathIntake(self.loop.prepare_path, self._path_ready.trigger)
            self._intake.start()
            self.create_subscription(Path, ifc.TOPIC_PATH, self._intake.offer_path,
                                     ifc.QOS_LATCHED, raw=True)
            self.create_subscription(PointCloud2, ifc.TOPIC_PATH_PROFILE,
                                     self._intake.offer_profile, ifc.QOS_LATCHED, raw=True)
        self._command_times: deque[int] = deque()   # node-clock ns of the recent commands
        # (end time ns, gap ns) of the gaps between them, gaps decreasing: the first is the
        # largest gap within the window (a sliding-window maximum)
        self._gaps: deque[tuple[int, int]] = deque()
        self._odom: _Odom | None = None
        self._odom_count = 0
        # odometry bytes control_cdr cannot read: decoded by rclpy instead, or by neither
        self.odom_fallback_decoded = 0
        self.odom_undecodable = 0
        self._odom_bad_reason = ""   # why the last undecodable one could not be read
        self._odom_bad_last = False  # the latest odometry message was undecodable
        self._ticks = 0
        self.last_tick: TickResult | None = None
        # timing, reported in the diagnostics: timer callback start -> command published, and
        # receipt of an odometry -> the first command computed from it published (a watchdog
        # tick on an odometry already answered has none: it answers the missing odometry)
        self.tick_times: list[float] = []
        self.tick_cpu_times: list[float] = []  # the tick's CPU time (excludes preemption)
        self.odom_latencies: list[float] = []
        self.trigger_on_odom = s["trigger"] == "odom"
        self._last_tick = -math.inf       # node-clock time of the last tick (s)
        self._last_odom_tick = -math.inf  # ... of the last tick on an odometry
                                          # message
        if self.lockstep:
            self._start_timer = self.create_timer(0.1, self._on_start_wait,
                                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.create_timer(self.period, self._on_timer)
        self._profile_file = os.environ.get(PROFILE_ENV, "")
        self._profiler = cProfile.Profile() if self._profile_file else None
        if self._profiler is not None:
            self._profiler.enable()  # this thread: the one that spins the executor
        self.get_logger().info(
            f"{params.name}: {params.schedule.num_steps} steps over "
            f"{params.schedule.horizon:.2f} s, N_c = {params.control_horizon}, "
            f"period {self.period} s, vehicle {vehicle.name}")

    # -- parameters -------------------------------------------------------------------------

    def _apply(self, changes: dict) -> None:
        """Apply validated changes (post-set: their specs, the ones retune and update_settings
        check, accepted them)."""
        tuning = {k: float(v) for k, v in changes.items() if k in RETUNABLE}
        if tuning:
            self.controller.retune(**tuning)
        loop = {k: v for k, v in changes.items() if k not in RETUNABLE and k not in NODE_ONLY}
        if loop:
            self.loop.update_settings(**loop)
        self.settings.update({k: v for k, v in changes.items() if k not in RETUNABLE})

    # -- inputs -----------------------------------------------------------------------------

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _read_odometry(self, data: bytes) -> tuple[int, tuple[float, ...]] | None:
        """(stamp ns, values) of a serialized odometry: control_cdr's read, or rclpy's
        deserialization of bytes it cannot read (counted); None, counted with the reason, for
        bytes neither reads."""
        try:
            return control_cdr.odometry(data)
        except CdrError as exc:
            reason = str(exc)
        try:
            decoded = control_cdr.odometry_of_message(deserialize_message(data, Odometry))
        except (RuntimeError, ValueError, TypeError) as exc:
            self.odom_undecodable += 1
            self._odom_bad_reason = f"{reason}; rclpy: {rcl_message(exc)}"
            self._odom_bad_last = True
            return None
        self.odom_fallback_decoded += 1
        return decoded

    def _on_odom(self, data: bytes) -> None:
        """A serialized nav_msgs/Odometry (bytes that cannot be read are counted and ignored
        like a corrupt odometry: `_read_odometry`)."""
        self._odom_count += 1
        decoded = self._read_odometry(data)
        if decoded is None:
            return
        self._odom_bad_last = False
        stamp, v = decoded
        c = control_cdr
        pose_cov, twist_cov = v[c.POSE_COVARIANCE], v[c.TWIST_COVARIANCE]
        sample = odom_sample(stamp, v[c.X], v[c.Y], v[c.QX], v[c.QY], v[c.QZ], v[c.QW],
                             v[c.VX], v[c.VY], v[c.WZ], pose_cov, twist_cov)
        unestimated = no_estimate(pose_cov, twist_cov)
        if self.lockstep:
            n = round(stamp / self._period_ns)
            if abs(stamp - n * self._period_ns) > GRID_TOLERANCE_NS:
                if sample is not None and not unestimated:
                    self._odom = _Odom(sample, time.perf_counter(), self._odom_count)
                return  # between control instants: kept as the latest odometry only
            t = n * self._period_ns
            self._odom_missing = False  # odometry of a control instant: the watchdog stops
            if t <= self._answered_ns:
                if t == self._answered_ns and self._answer is not None:
                    self.pub_cmd.publish(self._answer)  # a repeated odometry: the same answer
                return
            # always answered: an unusable odometry (corrupt, no estimate) is none for the loop
            usable = sample is not None and not unestimated
            grid = _Odom(sample if usable else None, time.perf_counter(), self._odom_count, t)
            # one record for both: a watchdog tick on the latest odometry then knows whether
            # its command (and latency) has gone out already
            self._odom = grid if usable else None
            self._grid_odom = grid
            self._lockstep_tick()
            return
        if sample is None or unestimated:
            return  # a corrupt odometry is ignored: the odom timeout stops the vehicle
        self._odom = _Odom(sample, time.perf_counter(), self._odom_count)
        if self.trigger_on_odom:
            now_ns = self.get_clock().now().nanoseconds
            # at most one odometry tick per half period; a watchdog tick (on an odometry that
            # came late) does not hold back the one that answers the odometry now arrived
            if now_ns * 1e-9 - self._last_odom_tick >= 0.5 * self.period:
                self._tick(now_ns)
                self._last_odom_tick = self._last_tick

    def _on_path_ready(self) -> None:
        """A pair prepared by the intake: installed here, between two ticks."""
        self._log_intake()
        result = self._intake.take()
        if result is None:
            return
        if result.prepared is None:
            self.get_logger().error(f"path refused, keeping the previous one: {result.reason}",
                                    throttle_duration_sec=1.0)
            self._publish_diag(DiagnosticStatus.ERROR, f"path refused: {result.reason}", [],
                               self.get_clock().now().nanoseconds)
        elif self.loop.install_path(result.prepared):
            self.get_logger().info(f"new path: {result.poses} poses, "
                                   f"{self.loop.path.length:.1f} m")

    def _log_intake(self) -> None:
        """Log once each end of the intake's child and each restarted child up."""
        failure, restarts = self._intake.failure, self._intake.restarts
        state = (restarts, failure is not None)
        if state == self._intake_logged or (failure is None and restarts == 0):
            return
        self._intake_logged = state
        if failure is not None:
            kept = "the current one stays in use" if self.loop.path is not None else \
                "no path yet"
            self.get_logger().error(f"{failure}: no new path can arrive until then; {kept}")
        else:
            self.get_logger().info(f"path intake process up again (restart {restarts}): new "
                                   "paths are taken again")

    def destroy_node(self):
        if self._profiler is not None:
            self._profiler.disable()
            self._profiler.dump_stats(self._profile_file)
            self._profiler = None
        self._intake.stop()
        return super().destroy_node()

    # -- the tick ---------------------------------------------------------------------------

    def _on_clock(self, msg: ClockMsg) -> None:
        t = stamp_ns(msg.clock.sec, msg.clock.nanosec)
        if t < self._clock_ns:
            # the clock went back (the simulator restarted): start over
            self._clock_ns, self._answered_ns, self._grid_odom = -1, -1, None
        self._clock_ns = max(self._clock_ns, t)
        self._lockstep_tick()
        if self._answered_ns < 0 or t % self._period_ns or t <= self._answered_ns:
            return
        if t - self._period_ns > self._answered_ns:
            # t_{n-1} went unanswered: the simulator timed out waiting (no odometry)
            self._odom_missing = True
        if self._odom_missing:
            odom = self._odom
            self._tick(t, "watchdog",
                       0.0 if odom is None else time.perf_counter() - odom.received)

    def _lockstep_tick(self) -> None:
        """Lockstep: answer the odometry of t_n once the clock is there (and, for the first
        answer, the path or its timeout)."""
        o = self._grid_odom
        if o is None or o.grid_ns > self._clock_ns:
            return
        if (self._answered_ns < 0 and self.loop.path is None
                and time.monotonic() - self._started < self._start_path_timeout):
            return  # _on_start_wait retries
        self._grid_odom = None
        self._tick(o.grid_ns, "lockstep", 0.0, o)

    def _on_start_wait(self) -> None:
        if self._answered_ns >= 0:
            self._start_timer.cancel()
            return
        self._lockstep_tick()
        if self._answered_ns < 0 and self._grid_odom is not None and self.loop.path is None:
            waited = time.monotonic() - self._started
            if waited - self._wait_reported >= 1.0:  # once a second
                self._wait_reported = waited
                self._publish_diag(DiagnosticStatus.WARN,
                                   f"waiting for the path before the first answer "
                                   f"({waited:.0f} s of {self._start_path_timeout:g} s)", [],
                                   self._grid_odom.grid_ns)

    def _on_timer(self) -> None:
        # trigger = odom: the timer only covers missing odometry (the watchdog still runs)
        now = self._now()
        if now < self._last_tick:
            # the clock jumped back (sim time restarted)
            self._last_tick = self._last_odom_tick = -math.inf
        if not self.trigger_on_odom:
            self._tick(trigger="timer")
        elif now - self._last_odom_tick >= 1.5 * self.period:
            self._tick(trigger="watchdog")  # every period while odometry is missing

    def _tick(self, now_ns: int | None = None, trigger: str = "odom",
              received_age: float | None = None, odom: _Odom | None = None) -> None:
        """One tick at `now_ns` (default: the node clock) with `odom` (default: the latest),
        received `received_age` s ago (default: measured)."""
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        if now_ns is None:
            now_ns = self.get_clock().now().nanoseconds
        self._last_tick = now_ns * 1e-9
        odom = self._odom if odom is None else odom
        if odom is not None and odom.sample is None:
            odom = None
        if received_age is None:
            received_age = 0.0 if odom is None else t_start - odom.received
        tick = self.loop.tick(now_ns, None if odom is None else odom.sample, received_age)
        loop_cpu = time.thread_time() - cpu_start
        sec, nanosec = stamp_parts(now_ns)
        if self._cmd_bytes is not None:
            msg = self._cmd_bytes.set(sec, nanosec, float(tick.steer), float(tick.speed))
        else:
            msg = self._cmd_msg
            stamp = msg.header.stamp
            stamp.sec, stamp.nanosec = sec, nanosec
            msg.position[0], msg.velocity[1] = float(tick.steer), float(tick.speed)
        self.pub_cmd.publish(msg)
        if self.lockstep:
            self._answered_ns, self._answer = now_ns, msg
        self._note_command(now_ns)
        t_end = time.perf_counter()
        tick_time, cpu_time = t_end - t_start, time.thread_time() - cpu_start
        latency = None
        if odom is not None and tick.step is not None and not odom.answered:
            latency = t_end - odom.received  # the first command computed from this odometry
            odom.answered = True
        self.tick_times.append(tick_time)
        self.tick_cpu_times.append(cpu_time)
        if latency is not None:
            self.odom_latencies.append(latency)
        if len(self.tick_times) > 10000:
            del self.tick_times[:-5000], self.tick_cpu_times[:-5000], self.odom_latencies[:-5000]
        self.last_tick = tick
        self._ticks += 1
        if (self._ticks % self.settings["diagnostics_every"] == 0
                or tick.stop_reason != self._last_reason):
            self._last_reason = tick.stop_reason
            loop = self.loop
            self._reports.append(_Report(
                tick, trigger, odom, self._ticks, tick_time, cpu_time, loop_cpu,
                math.nan if latency is None else latency, loop.speed_command,
                self.controller.rebuilds, time.monotonic(), loop.path, self.controller.schedule,
                self._command_rate(), self.odom_fallback_decoded, self.odom_undecodable,
                self._odom_bad_reason, self._odom_bad_last))
            self._reports_ready.trigger()
        self.loop.relinearize()  # the build this tick left, off the command's path

    def publish_reports(self) -> None:
        """Publish the diagnostics and predicted paths of the ticks since the last call (the
        guard condition's callback, after the commands)."""
        while self._reports:
            r = self._reports.popleft()
            self._publish_tick_diag(r)
            if r.tick.step is not None and r.tick.step.predicted_outputs.size:
                self._publish_prediction(r)

    def _note_command(self, now_ns: int) -> None:
        """Remember when a command went out (node clock), for the rate in the diagnostics."""
        times, gaps = self._command_times, self._gaps
        if times and now_ns < times[-1]:
            times.clear()        # the clock jumped back (sim time restarted)
            gaps.clear()
        if times:
            gap = now_ns - times[-1]
            while gaps and gaps[-1][1] <= gap:
                gaps.pop()
            gaps.append((now_ns, gap))
        times.append(now_ns)
        while now_ns - times[0] > COMMAND_WINDOW * NS:
            times.popleft()
        while gaps and gaps[0][0] <= times[0]:
            gaps.popleft()   # the gap ending at the oldest command began before the window

    def _command_rate(self) -> tuple[float, float]:
        """(commands per second, largest gap between two commands in s) over the last
        COMMAND_WINDOW seconds of the node's clock; NaN before two commands."""
        times = self._command_times
        if len(times) < 2:
            return math.nan, math.nan
        return (len(times) - 1) / ((times[-1] - times[0]) / NS), float(self._gaps[0][1]) / NS

    # -- outputs ----------------------------------------------------------------------------

    def _publish_tick_diag(self, r: _Report) -> None:
        tick, odom = r.tick, r.odom
        result, err, reason = tick.step, tick.error, tick.stop_reason
        values = [("tick_time_s", f"{r.tick_time:.6f}"),
                  ("tick_cpu_time_s", f"{r.tick_cpu_time:.6f}"),
                  ("loop_cpu_time_s", f"{r.loop_cpu_time:.6f}"),
                  ("odom_to_command_s",
                   f"{r.odom_latency:.6f}" if result and not math.isnan(r.odom_latency)
                   else "nan"),
                  ("speed_command_m_s", f"{r.speed_command or 0.0:.3f}"),
                  ("steer_command_rad", f"{tick.steer:.5f}"),
                  ("odom_age_s", f"{tick.odom_age:.3f}"),
                  ("stop_reason", reason),
                  ("tick", str(r.number)),
                  ("tick_ns", str(tick.now_ns)),
                  ("odom_stamp_ns", "" if tick.odom_stamp_ns is None else str(tick.odom_stamp_ns)),
                  ("odom_index", "" if odom is None else str(odom.index)),
                  ("odom_key",
                   "" if odom is None or odom.sample is None else odom_key(odom.sample)),
                  ("trigger", r.trigger),
                  ("path_stamp_ns", "" if tick.path_stamp_ns is None else str(tick.path_stamp_ns))]
        rate, gap = r.rate
        values += [("command_rate_hz", f"{rate:.2f}"), ("command_max_gap_s", f"{gap:.4f}"),
                   ("odom_fallback_decoded", str(r.odom_fallback_decoded)),
                   ("gc_frozen_objects", str(gc.get_freeze_count())),
                   ("thread_priority", str(self.scheduling.priority)),
                   ("odom_undecodable", str(r.odom_undecodable))]
        if r.odom_undecodable:
            values.append(("odom_undecodable_reason", r.odom_bad_reason))
        if result is not None:
            values += [("status", result.status), ("build_time_s", f"{result.build_time:.6f}"),
                       ("solve_time_s", f"{result.solve_time:.6f}"),
                       ("iterations", str(result.iterations)), ("slack", f"{result.slack:.4f}"),
                       ("relinearizations", str(r.rebuilds))]
        if err is not None:
            values += [("e_y_m", f"{err.e_y:.4f}"), ("e_phi_rad", f"{err.e_phi:.4f}"),
                       ("s_m", f"{err.s:.2f}")]
        if tick.latched is not None:
            level, message = DiagnosticStatus.ERROR, tick.latched
        elif reason:
            level, message = DiagnosticStatus.WARN, f"stopping: {reason}"
        elif result is not None and not result.used_solution:
            level, message = DiagnosticStatus.WARN, f"holding steering: {result.status}"
        else:
            level, message = DiagnosticStatus.OK, "tracking"
        if r.odom_bad_last and level != DiagnosticStatus.ERROR:
            level = DiagnosticStatus.WARN
            message = (f"{message}; the latest odometry is undecodable "
                       f"({r.odom_undecodable} so far): {r.odom_bad_reason}")
        intake = self._intake
        values += [("path_intake_restarts", str(intake.restarts)),
                   ("paths_processed", str(intake.processed))]
        failure = intake.failure
        restarted = None if failure is not None else intake.restarted(r.monotonic)
        if failure is not None:
            values.append(("path_intake", failure))
            level, message = DiagnosticStatus.ERROR, f"{message}; {failure}"
        elif restarted is not None:
            values.append(("path_intake", restarted))
            if level != DiagnosticStatus.ERROR:
                level = DiagnosticStatus.WARN
            message = f"{message}; {restarted}"
        pairing = self._intake.pairing_problem(r.monotonic)
        if pairing is not None:
            values.append(("path_pairing", pairing))
            if level != DiagnosticStatus.ERROR:
                level, message = DiagnosticStatus.WARN, f"{message}; {pairing}"
        self._publish_diag(level, message, values, tick.now_ns)

    def _publish_diag(self, level: int, message: str, values, now_ns: int) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = ifc.ns_to_stamp(now_ns)
        st = DiagnosticStatus(level=level, name="vmpc_controller", message=message,
                              hardware_id="vmpc_ros")
        cache = self._diag_values
        kvs = []
        for k, v in values:
            kv = cache.get(k)
            if kv is None:
                kv = cache[k] = KeyValue(key=k)
            kv.value = v
            kvs.append(kv)
        st.values = kvs
        arr.status = [st]
        self.pub_diag.publish(arr)  # serialized here: the KeyValues may change afterwards

    def _publish_prediction(self, r: _Report) -> None:
        tick = r.tick
        points = prediction_points(r.path, r.schedule, tick.error.s,
                                   max(r.odom.sample.v_x, 0.0), tick.step)
        msg = self._pred_msg
        msg.header.stamp = ifc.ns_to_stamp(tick.now_ns)
        poses = msg.poses
        if len(poses) != len(points):
            poses = [PoseStamped() for _ in range(len(points))]
            msg.poses = poses
        header = msg.header
        for ps, (x, y, yaw) in zip(poses, points.tolist()):
            ps.header = header
            position, q = ps.pose.position, ps.pose.orientation
            position.x, position.y = x, y
            _, _, q.z, q.w = quaternion_of_yaw(yaw)
        self.pub_pred.publish(msg)  # serialized here: the poses may change afterwards


def main(args=None) -> int:
    return run(VmpcControllerNode, args, name="vmpc_controller", freeze_gc=True)


if __name__ == "__main__":
    raise SystemExit(main())
