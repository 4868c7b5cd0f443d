"""vmpc_controller: the VMPC path-tracking controller as a ROS 2 node (thin adapter).

Subscribes `odom` (nav_msgs/Odometry: pose in map, twist in base_link), `path` and
`path_profile` (latched; paired by header stamp, see vmpc_ros.ros.interfaces; taken serialized
and paired, bounded to MAX_PATH_POSES poses, decoded and checked in a worker thread by
`vmpc_ros.ros.path_intake`, installed between two ticks; a pair whose stamps differ for more
than 1 s is a WARN in the diagnostics). A timer at the
controller's period (0.02 s, from the controller YAML; or, with trigger = odom, each odometry
message) runs one tick of `vmpc_ros.loop.command_loop.CommandLoop` (watchdogs, tracking error,
delay compensation, `PathTrackingController.step`, speed command: see that module) and
publishes the command (`command`, sensor_msgs/JointState: front wheel angle and speed, stamped
with the tick's time), and every `diagnostics_every` ticks the predicted trajectory
(`predicted_path`) and `diagnostics` (status, build/solve time, iterations, e_y, e_phi, slack,
stop reason; the command rate `command_rate_hz` and the largest gap between two commands
`command_max_gap_s` over the last 5 s of the node's clock; and the inputs of the tick: its
time `tick_ns` and tick number, the header stamp of the odometry it used `odom_stamp_ns` and
of the path `path_stamp_ns`, integer nanoseconds, so that `vmpc-rerun` can replay a recorded
drive tick by tick; that needs `diagnostics_every: 1` while recording).

Watchdogs (a safe stop = speed ramped to 0 at the deceleration limit, steering held):
- no path, or `odom` older than `odom_timeout`: stop while the condition lasts;
- |e_y| or |e_phi| beyond `max_lateral_error` / `max_heading_error`: stop and ERROR, latched
  until a new path arrives;
- `max_qp_failures` consecutive ticks without a QP solution: stop and ERROR, latched likewise.

Parameters: the structural ones (files, schedule) are read-only; the weights and limits of the
controller can be re-tuned live (the same ranges as config/controller.yaml; a bad value is
rejected with its reason and the old value kept), and so can the speed and watchdog settings.
`use_sim_time` is fixed at start-up: a live change is refused (`ros.parameters.validator`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2

from vmpc_ros.loop.command_loop import (NS, SETTINGS, STRUCTURAL_DEFAULTS, CommandLoop,
                                        LoopSettings, OdomSample, TickResult, load_configs,
                                        odom_sample, stamp_ns)
from vmpc_ros.core.params import CONTROLLER_FIELDS, RETUNABLE, ConfigError
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import Param, declare_all, validator
from vmpc_ros.ros.path_intake import PathIntake

_FIELD = {f.key: f for f in CONTROLLER_FIELDS}

_D = STRUCTURAL_DEFAULTS
STRUCTURAL = (
    Param("vehicle_file", _D["vehicle_file"], "vehicle YAML (empty: config/vehicle_sedan.yaml)",
          read_only=True),
    Param("controller_file", _D["controller_file"],
          "controller YAML (empty: config/controller.yaml)", read_only=True),
    Param("schedule", _D["schedule"],
          "schedule of the controller YAML (vmpc, vmpc_nc16, mpc, mpc_long)", read_only=True),
    Param("trigger", _D["trigger"], "timer: a tick every control period (the odometry waits up "
          "to a period); odom: a tick on each odometry message, at most one per half period, "
          "with the timer as a fallback when odometry is missing", read_only=True),
)
LIVE = tuple(Param(s.name, s.default, s.description, s.unit, s.low, s.high) for s in SETTINGS) + (
    Param("diagnostics_every", 5, "publish diagnostics and the predicted path every N ticks",
          "ticks", 1, 1000),
)
NODE_ONLY = ("diagnostics_every",)
COMMAND_WINDOW = 5.0   # s of the node's clock over which the command rate is reported


def tuning_params(defaults) -> tuple[Param, ...]:
    out = []
    for name, key in RETUNABLE.items():
        f = _FIELD[key]
        out.append(Param(name, float(getattr(defaults, name)), f.description, f.unit,
                         f.low if f.low_inclusive else math.nextafter(f.low, math.inf), f.high))
    return tuple(out)


@dataclass
class _Odom:
    sample: OdomSample
    received: float      # perf_counter at receipt
    index: int           # 1-based receipt number among all odometry messages (corrupt included)


def _to_stamp(ns: int) -> Time:
    return Time(sec=ns // NS, nanosec=ns % NS)


class VmpcControllerNode(Node):
    def __init__(self):
        super().__init__("vmpc_controller")
        s = declare_all(self, STRUCTURAL)
        if s["trigger"] not in ("timer", "odom"):
            raise ConfigError(f"trigger = {s['trigger']!r} is not timer or odom")
        vehicle, params = load_configs(s["vehicle_file"], s["controller_file"], s["schedule"])
        self.tuning = tuning_params(params)
        t = declare_all(self, self.tuning)
        self.settings = declare_all(self, LIVE)
        self.loop = CommandLoop(vehicle, params, LoopSettings(
            **{k: v for k, v in self.settings.items() if k not in NODE_ONLY}))
        self.controller = self.loop.controller
        if t:
            self.controller.retune(**t)  # a params file may override the YAML's weights/limits
        self.add_on_set_parameters_callback(validator(self.tuning + LIVE, self._apply, self))
        self.period = params.control_period

        self.pub_cmd = self.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
        self.pub_pred = self.create_publisher(Path, ifc.TOPIC_PREDICTED_PATH, ifc.QOS_LATEST)
        self.pub_diag = self.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                              ifc.QOS_DEFAULT)
        self.create_subscription(Odometry, ifc.TOPIC_ODOM, self._on_odom, ifc.QOS_DEFAULT)
        # the path topics raw: decoded and checked off this thread (vmpc_ros.ros.path_intake)
        self._path_ready = self.create_guard_condition(self._on_path_ready)
        self._intake = PathIntake(self.loop.prepare_path, self._path_ready.trigger)
        self._intake.start()
        self.create_subscription(Path, ifc.TOPIC_PATH, self._intake.offer_path,
                                 ifc.QOS_LATCHED, raw=True)
        self.create_subscription(PointCloud2, ifc.TOPIC_PATH_PROFILE,
                                 self._intake.offer_profile, ifc.QOS_LATCHED, raw=True)
        self._command_times: deque[int] = deque()   # node-clock ns of the recent commands
        self._odom: _Odom | None = None
        self._odom_count = 0
        self._ticks = 0
        self.last_tick: TickResult | None = None
        # timing, reported in the diagnostics: timer callback start -> command published, and
        # receipt of the odometry a command was computed from -> that command published
        self.tick_times: list[float] = []
        self.tick_cpu_times: list[float] = []  # the tick's CPU time (excludes preemption)
        self.odom_latencies: list[float] = []
        self.trigger_on_odom = s["trigger"] == "odom"
        self._last_tick = -math.inf
        self.create_timer(self.period, self._on_timer)
        self.get_logger().info(
            f"{params.name}: {params.schedule.num_steps} steps over {params.schedule.horizon:.2f} s, "
            f"N_c = {params.control_horizon}, period {self.period} s, vehicle {vehicle.name}")

    # -- parameters -------------------------------------------------------------------------

    def _apply(self, changes: dict) -> str | None:
        tuning = {k: v for k, v in changes.items() if k in RETUNABLE}
        if tuning:
            try:
                self.controller.retune(**{k: float(v) for k, v in tuning.items()})
            except ConfigError as exc:
                return str(exc)
        loop = {k: v for k, v in changes.items() if k not in RETUNABLE and k not in NODE_ONLY}
        if loop:
            try:
                self.loop.update_settings(**loop)
            except ValueError as exc:
                return str(exc)
        self.settings.update({k: v for k, v in changes.items() if k not in RETUNABLE})
        return None

    # -- inputs -----------------------------------------------------------------------------

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg: Odometry) -> None:
        self._odom_count += 1
        p, q, tw = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
        sample = odom_sample(stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec),
                             p.x, p.y, q.x, q.y, q.z, q.w, tw.linear.x, tw.linear.y,
                             tw.angular.z)
        if sample is None:
            return  # a corrupt odometry is ignored: the odom timeout stops the vehicle
        self._odom = _Odom(sample, time.perf_counter(), self._odom_count)
        if self.trigger_on_odom and self._now() - self._last_tick >= 0.5 * self.period:
            self._tick()

    def _on_path_ready(self) -> None:
        """A pair prepared by the intake: installed here, between two ticks."""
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

    def destroy_node(self):
        self._intake.stop()
        return super().destroy_node()

    # -- the tick ---------------------------------------------------------------------------

    def _on_timer(self) -> None:
        # trigger = odom: the timer only covers missing odometry (the watchdog still runs)
        now = self._now()
        if now < self._last_tick:
            self._last_tick = -math.inf  # the clock jumped back (sim time restarted)
        if not self.trigger_on_odom or now - self._last_tick >= 1.5 * self.period:
            self._tick()

    def _tick(self) -> None:
        t_start, cpu_start = time.perf_counter(), time.thread_time()
        now_ns = self.get_clock().now().nanoseconds
        self._last_tick = now_ns * 1e-9
        odom = self._odom
        tick = self.loop.tick(now_ns, None if odom is None else odom.sample,
                              0.0 if odom is None else t_start - odom.received)
        self.pub_cmd.publish(ifc.command_to_msg(ifc.Command(tick.steer, tick.speed),
                                                _to_stamp(now_ns)))
        self._note_command(now_ns)
        t_end = time.perf_counter()
        self.tick_times.append(t_end - t_start)
        self.tick_cpu_times.append(time.thread_time() - cpu_start)
        if odom is not None and tick.step is not None:
            self.odom_latencies.append(t_end - odom.received)
        del self.tick_times[:-5000], self.tick_cpu_times[:-5000], self.odom_latencies[:-5000]
        self.last_tick = tick
        self._ticks += 1
        if self._ticks % self.settings["diagnostics_every"] == 0:
            self._publish_tick_diag(tick)
            if tick.step is not None and tick.step.predicted_outputs.size:
                self._publish_prediction(tick)

    def _note_command(self, now_ns: int) -> None:
        """Remember when a command went out (node clock), for the rate in the diagnostics."""
        times = self._command_times
        if times and now_ns < times[-1]:
            times.clear()        # the clock jumped back (sim time restarted)
        times.append(now_ns)
        while now_ns - times[0] > COMMAND_WINDOW * NS:
            times.popleft()

    def _command_rate(self) -> tuple[float, float]:
        """(commands per second, largest gap between two commands in s) over the last
        COMMAND_WINDOW seconds of the node's clock; NaN before two commands."""
        times = self._command_times
        if len(times) < 2:
            return math.nan, math.nan
        t = np.fromiter(times, dtype=np.int64, count=len(times))
        return (len(t) - 1) / ((t[-1] - t[0]) / NS), float(np.max(np.diff(t))) / NS

    # -- outputs ----------------------------------------------------------------------------

    def _publish_tick_diag(self, tick: TickResult) -> None:
        result, err, reason = tick.step, tick.error, tick.stop_reason
        values = [("tick_time_s", f"{self.tick_times[-1]:.6f}"),
                  ("tick_cpu_time_s", f"{self.tick_cpu_times[-1]:.6f}"),
                  ("odom_to_command_s",
                   f"{self.odom_latencies[-1]:.6f}" if self.odom_latencies and result else "nan"),
                  ("speed_command_m_s", f"{self.loop.speed_command or 0.0:.3f}"),
                  ("steer_command_rad", f"{tick.steer:.5f}"),
                  ("odom_age_s", f"{tick.odom_age:.3f}"),
                  ("stop_reason", reason),
                  ("tick", str(self._ticks)),
                  ("tick_ns", str(tick.now_ns)),
                  ("odom_stamp_ns", "" if tick.odom_stamp_ns is None else str(tick.odom_stamp_ns)),
                  ("odom_index", "" if self._odom is None else str(self._odom.index)),
                  ("path_stamp_ns", "" if tick.path_stamp_ns is None else str(tick.path_stamp_ns))]
        rate, gap = self._command_rate()
        values += [("command_rate_hz", f"{rate:.2f}"), ("command_max_gap_s", f"{gap:.4f}")]
        if result is not None:
            values += [("status", result.status), ("build_time_s", f"{result.build_time:.6f}"),
                       ("solve_time_s", f"{result.solve_time:.6f}"),
                       ("iterations", str(result.iterations)), ("slack", f"{result.slack:.4f}"),
                       ("relinearizations", str(self.controller.rebuilds))]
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
        pairing = self._intake.pairing_problem()
        if pairing is not None:
            values.append(("path_pairing", pairing))
            if level != DiagnosticStatus.ERROR:
                level, message = DiagnosticStatus.WARN, f"{message}; {pairing}"
        self._publish_diag(level, message, values, tick.now_ns)

    def _publish_diag(self, level: int, message: str, values, now_ns: int) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = _to_stamp(now_ns)
        st = DiagnosticStatus(level=level, name="vmpc_controller", message=message,
                              hardware_id="vmpc_ros")
        st.values = [KeyValue(key=k, value=v) for k, v in values]
        arr.status = [st]
        self.pub_diag.publish(arr)

    def _publish_prediction(self, tick: TickResult) -> None:
        odom = self._odom.sample
        points = self.loop.prediction_points(tick.error.s, max(odom.v_x, 0.0), tick.step)
        msg = Path()
        msg.header.stamp = _to_stamp(tick.now_ns)
        msg.header.frame_id = ifc.MAP_FRAME
        for x, y, yaw in points:
            ps = PoseStamped()
            ps.header = msg.header
            ps.pose.position.x = float(x)
            ps.pose.position.y = float(y)
            ps.pose.orientation = ifc.yaw_to_quaternion(float(yaw))
            msg.poses.append(ps)
        self.pub_pred.publish(msg)


def main(args=None) -> int:
    return run(VmpcControllerNode, args, name="vmpc_controller")


if __name__ == "__main__":
    raise SystemExit(main())
