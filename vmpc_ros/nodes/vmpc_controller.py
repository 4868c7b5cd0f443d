"""vmpc_controller: the VMPC path-tracking controller as a ROS 2 node (thin adapter).

Subscribes `odom` (nav_msgs/Odometry: pose in map, twist in base_link), `path` and
`path_profile` (latched; paired by header stamp, see vmpc_ros.ros.interfaces). A timer at the
controller's period (0.02 s, from the controller YAML; or, with trigger = odom, each odometry
message) runs one `PathTrackingController.step`
and publishes the command (`command`, sensor_msgs/JointState: front wheel angle and speed), the
predicted trajectory (`predicted_path`) and `diagnostics` (status, build/solve time,
iterations, e_y, e_phi, slack, stop reason) every `diagnostics_every` ticks.

Speed command: the path profile's speed at the current arc length, capped by the lateral
acceleration bound on the previewed curvature, v <= sqrt(a_lat,max / max|kappa|) over the
controller's horizon, and moved towards that target within the acceleration and deceleration
limits.

Watchdogs (a safe stop = speed ramped to 0 at the deceleration limit, steering held):
- no path, or `odom` older than `odom_timeout`: stop while the condition lasts;
- |e_y| or |e_phi| beyond `max_lateral_error` / `max_heading_error`: stop and ERROR, latched
  until a new path arrives;
- `max_qp_failures` consecutive ticks without a QP solution: stop and ERROR, latched likewise.

Parameters: the structural ones (files, schedule) are read-only; the weights and limits of the
controller can be re-tuned live (the same ranges as config/controller.yaml; a bad value is
rejected with its reason and the old value kept), and so can the speed and watchdog settings.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import JointState, PointCloud2

from vmpc_ros.core.controller import PathTrackingController, StepResult
from vmpc_ros.core.params import (CONTROLLER_FIELDS, RETUNABLE, ConfigError, config_dir,
                                  load_controller, load_vehicle)
from vmpc_ros.core.path import PathError, ReferencePath, tracking_error
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import Param, declare_all, validator

_FIELD = {f.key: f for f in CONTROLLER_FIELDS}
MAX_PATH_CURVATURE = 1.0  # 1/m: a path bending tighter than a 1 m radius is refused

STRUCTURAL = (
    Param("vehicle_file", "", "vehicle YAML (empty: config/vehicle_sedan.yaml)", read_only=True),
    Param("controller_file", "", "controller YAML (empty: config/controller.yaml)", read_only=True),
    Param("schedule", "vmpc", "schedule of the controller YAML (vmpc, vmpc_nc16, mpc, mpc_long)",
          read_only=True),
    Param("trigger", "timer", "timer: a tick every control period (the odometry waits up to a "
          "period); odom: a tick on each odometry message, at most one per half period, with the "
          "timer as a fallback when odometry is missing", read_only=True),
)
LIVE = (
    Param("max_lateral_accel", 3.0, "lateral acceleration bound of the speed command", "m/s^2",
          0.1, 10.0),
    Param("max_accel", 1.5, "acceleration limit of the speed command", "m/s^2", 0.05, 10.0),
    Param("max_decel", 3.0, "deceleration limit of the speed command (and of a safe stop)",
          "m/s^2", 0.05, 10.0),
    Param("odom_timeout", 0.2, "odometry older than this stops the vehicle", "s", 0.02, 5.0),
    Param("max_lateral_error", 2.0, "|e_y| beyond this: latched stop, ERROR", "m", 0.05, 20.0),
    Param("max_heading_error", 0.8, "|e_phi| beyond this: latched stop, ERROR", "rad", 0.05, 3.14),
    Param("max_qp_failures", 10, "consecutive ticks without a QP solution before a latched stop",
          "ticks", 1, 1000),
    Param("delay_compensation", True, "predict the error state over the odometry's age (and "
          "actuation_delay) before each step"),
    Param("actuation_delay", 0.0, "known delay from command to actuator (e.g. CAN + servo dead "
          "time), added to the odometry's age by the delay compensation", "s", 0.0, 0.5),
    Param("diagnostics_every", 5, "publish diagnostics and the predicted path every N ticks",
          "ticks", 1, 1000),
)


def _resolve(name: str, default: str):
    """A config file: absolute or relative to the working directory, else in the package's
    config directory (source tree or share/vmpc_ros/config)."""
    from pathlib import Path
    if not name:
        return config_dir() / default
    p = Path(name)
    return p if p.is_absolute() or p.exists() else config_dir() / p


def _tuning_params(defaults) -> tuple[Param, ...]:
    out = []
    for name, key in RETUNABLE.items():
        f = _FIELD[key]
        out.append(Param(name, float(getattr(defaults, name)), f.description, f.unit,
                         f.low if f.low_inclusive else math.nextafter(f.low, math.inf), f.high))
    return tuple(out)


@dataclass
class _Odom:
    stamp: float         # s (node clock domain)
    received: float      # perf_counter at receipt
    x: float
    y: float
    yaw: float
    v_x: float
    v_y: float
    yaw_rate: float


class VmpcControllerNode(Node):
    def __init__(self):
        super().__init__("vmpc_controller")
        s = declare_all(self, STRUCTURAL)
        if s["trigger"] not in ("timer", "odom"):
            raise ConfigError(f"trigger = {s['trigger']!r} is not timer or odom")
        vehicle = load_vehicle(_resolve(s["vehicle_file"], "vehicle_sedan.yaml"))
        params = load_controller(_resolve(s["controller_file"], "controller.yaml"), s["schedule"])
        self.tuning = _tuning_params(params)
        t = declare_all(self, self.tuning)
        self.controller = PathTrackingController(vehicle, params)
        if t:
            self.controller.retune(**t)  # a params file may override the YAML's weights/limits
        self.settings = declare_all(self, LIVE)
        self.add_on_set_parameters_callback(validator(self.tuning + LIVE, self._apply))
        self.period = params.control_period

        self.pub_cmd = self.create_publisher(JointState, ifc.TOPIC_COMMAND, ifc.QOS_DEFAULT)
        self.pub_pred = self.create_publisher(Path, ifc.TOPIC_PREDICTED_PATH, ifc.QOS_LATEST)
        self.pub_diag = self.create_publisher(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                              ifc.QOS_DEFAULT)
        self.create_subscription(Odometry, ifc.TOPIC_ODOM, self._on_odom, ifc.QOS_DEFAULT)
        self.create_subscription(Path, ifc.TOPIC_PATH, self._on_path, ifc.QOS_LATCHED)
        self.create_subscription(PointCloud2, ifc.TOPIC_PATH_PROFILE, self._on_profile,
                                 ifc.QOS_LATCHED)
        self._odom: _Odom | None = None
        self._path_msg: Path | None = None
        self._profile_msg: PointCloud2 | None = None
        self._path: ReferencePath | None = None
        self._path_stamp = math.nan
        self._speed_profile: np.ndarray | None = None
        self._s_hint: float | None = None
        self._steer = 0.0
        self._speed_cmd: float | None = None
        self._failures = 0
        self._latched: str | None = None
        self._ticks = 0
        self._last: StepResult | None = None
        self._last_err = None
        self._stop_reason = "no path"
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
        self.settings.update({k: v for k, v in changes.items() if k not in RETUNABLE})
        return None

    # -- inputs -----------------------------------------------------------------------------

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_odom(self, msg: Odometry) -> None:
        p, tw = msg.pose.pose, msg.twist.twist
        values = (p.position.x, p.position.y, tw.linear.x, tw.linear.y, tw.angular.z)
        q = p.orientation
        if not all(math.isfinite(v) for v in values + (q.x, q.y, q.z, q.w)) or \
                q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w < 1e-12:
            return  # a corrupt odometry is ignored: the odom timeout stops the vehicle
        self._odom = _Odom(ifc.stamp_to_seconds(msg.header.stamp), time.perf_counter(),
                           p.position.x, p.position.y, ifc.quaternion_to_yaw(q),
                           tw.linear.x, tw.linear.y, tw.angular.z)
        if self.trigger_on_odom and self._now() - self._last_tick >= 0.5 * self.period:
            self._tick()

    def _on_path(self, msg: Path) -> None:
        self._path_msg = msg
        self._try_pair()

    def _on_profile(self, msg: PointCloud2) -> None:
        self._profile_msg = msg
        self._try_pair()

    def _try_pair(self) -> None:
        path, prof = self._path_msg, self._profile_msg
        if path is None or prof is None or path.header.stamp != prof.header.stamp:
            return
        self._path_msg = self._profile_msg = None
        stamp = ifc.stamp_to_seconds(path.header.stamp)
        if self._path is not None and stamp == self._path_stamp:
            return  # the same path again (a periodic republish): keep state and latches
        try:
            x, y = ifc.path_points_from_msg(path)
            fields = ifc.profile_from_msg(prof)
            if len(fields["curvature"]) != len(x):
                raise ifc.MessageError(f"path has {len(x)} poses, its profile "
                                       f"{len(fields['curvature'])} points")
            speed = fields["speed"]
            if not np.all(np.isfinite(speed)) or np.any(speed < 0.0):
                raise ifc.MessageError("path profile speed must be finite and >= 0")
            if path.header.frame_id != ifc.MAP_FRAME:
                raise ifc.MessageError(f"path frame is {path.header.frame_id!r}, not "
                                       f"{ifc.MAP_FRAME!r}")
            top = self.controller.params.max_speed
            if np.any(speed > top):
                raise ifc.MessageError(f"path profile speed up to {float(np.max(speed)):g} m/s "
                                       f"is above the controller's max_speed {top:g} m/s")
            ref = ReferencePath.from_points(x, y, curvature=fields["curvature"], min_points=3,
                                            max_abs_curvature=MAX_PATH_CURVATURE)
        except (PathError, ifc.MessageError, ValueError) as exc:
            self.get_logger().error(f"path refused, keeping the previous one: {exc}")
            self._publish_diag(DiagnosticStatus.ERROR, f"path refused: {exc}", [])
            return
        self._path, self._speed_profile, self._path_stamp = ref, speed, stamp
        self._s_hint = None
        self._latched = None
        self._failures = 0
        self.get_logger().info(f"new path: {len(x)} poses, {ref.length:.1f} m")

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
        now = self._now()
        self._last_tick = now
        odom, path = self._odom, self._path
        cfg = self.settings
        reason = None
        if path is None:
            reason = "no path"
        elif odom is None:
            reason = "no odometry"
        elif now - odom.stamp > cfg["odom_timeout"]:
            reason = f"odometry {now - odom.stamp:.3f} s old (timeout {cfg['odom_timeout']} s)"
        elif odom.stamp > now + cfg["odom_timeout"]:
            reason = f"odometry stamped {odom.stamp - now:.3f} s in the future (another clock?)"
        elif t_start - odom.received > max(cfg["odom_timeout"], 5 * self.period):
            # received long ago by the wall clock, whatever its stamp says
            reason = f"no odometry received for {t_start - odom.received:.3f} s"
        elif self._latched is not None:
            reason = self._latched
        result, err = None, None
        if reason is None:
            try:
                window = max(10.0, 3.0 * abs(odom.v_x) * self.period + 5.0)
                err = tracking_error(path, odom.x, odom.y, odom.yaw, odom.v_x, odom.v_y,
                                     odom.yaw_rate, s_hint=self._s_hint,
                                     window=None if self._s_hint is None else window)
            except ValueError as exc:
                reason = f"tracking error not computable: {exc}"
        if err is not None:
            self._s_hint = err.s
            if abs(err.e_y) > cfg["max_lateral_error"] or abs(err.e_phi) > cfg["max_heading_error"]:
                self._latched = (f"tracking error e_y {err.e_y:.2f} m, e_phi {err.e_phi:.2f} rad "
                                 "beyond the bound")
                reason = self._latched
            elif err.s >= path.length - 0.5:
                reason = "end of path"
            else:
                x0, s_now = err.state_vector(), err.s
                if cfg["delay_compensation"]:
                    # the odometry is (now - stamp) old and the command acts `actuation_delay`
                    # later: predict the error state to the moment the command takes effect
                    delay = min(max(now - odom.stamp, 0.0), 0.2) + cfg["actuation_delay"]
                    x0 = self.controller.predict_error_state(x0, odom.v_x, err.curvature,
                                                             self._steer, delay)
                    s_now = err.s + max(odom.v_x, 0.0) * delay
                kappa = path.curvature_at(self.controller.preview_arc_lengths(s_now, odom.v_x))
                result = self.controller.step(x0, max(odom.v_x, 1e-3), kappa, self._steer)
                if result.used_solution:
                    self._failures = 0
                else:
                    self._failures += 1
                    if self._failures >= cfg["max_qp_failures"]:
                        self._latched = f"{self._failures} consecutive QP failures ({result.status})"
                        reason = self._latched
                self._steer = result.steer
        if self._speed_cmd is None and odom is not None:
            self._speed_cmd = max(odom.v_x, 0.0)  # take over a moving vehicle at its speed
        if self._speed_cmd is None:
            speed = 0.0  # nothing known yet: stand still
        else:
            target = self._speed_target(err.s, kappa) if reason is None else 0.0
            up, down = cfg["max_accel"] * self.period, cfg["max_decel"] * self.period
            self._speed_cmd = min(max(target, self._speed_cmd - down), self._speed_cmd + up)
            speed = self._speed_cmd
        self.pub_cmd.publish(ifc.command_to_msg(ifc.Command(self._steer, speed),
                                                self.get_clock().now().to_msg()))
        t_end = time.perf_counter()
        self.tick_times.append(t_end - t_start)
        self.tick_cpu_times.append(time.thread_time() - cpu_start)
        if odom is not None and result is not None:
            self.odom_latencies.append(t_end - odom.received)
        del self.tick_times[:-5000], self.tick_cpu_times[:-5000], self.odom_latencies[:-5000]
        self._stop_reason = reason or ""
        self._last, self._last_err = result, err
        self._ticks += 1
        if self._ticks % cfg["diagnostics_every"] == 0:
            self._publish_tick_diag(reason, result, err, now - odom.stamp if odom else math.nan)
            if result is not None and result.predicted_outputs.size:
                self._publish_prediction(err.s, max(odom.v_x, 0.0), result)

    def _speed_target(self, s: float, kappa: np.ndarray) -> float:
        path = self._path
        v_profile = float(np.interp(s, path.s, self._speed_profile))
        k_max = float(np.max(np.abs(kappa)))
        v_lat = math.sqrt(self.settings["max_lateral_accel"] / k_max) if k_max > 1e-9 else math.inf
        return min(v_profile, v_lat)

    # -- outputs ----------------------------------------------------------------------------

    def _publish_tick_diag(self, reason, result: StepResult | None, err, odom_age: float) -> None:
        values = [("tick_time_s", f"{self.tick_times[-1]:.6f}"),
                  ("tick_cpu_time_s", f"{self.tick_cpu_times[-1]:.6f}"),
                  ("odom_to_command_s",
                   f"{self.odom_latencies[-1]:.6f}" if self.odom_latencies and result else "nan"),
                  ("speed_command_m_s", f"{self._speed_cmd or 0.0:.3f}"),
                  ("steer_command_rad", f"{self._steer:.5f}"),
                  ("odom_age_s", f"{odom_age:.3f}"),
                  ("stop_reason", reason or "")]
        if result is not None:
            values += [("status", result.status), ("build_time_s", f"{result.build_time:.6f}"),
                       ("solve_time_s", f"{result.solve_time:.6f}"),
                       ("iterations", str(result.iterations)), ("slack", f"{result.slack:.4f}"),
                       ("relinearizations", str(self.controller.rebuilds))]
        if err is not None:
            values += [("e_y_m", f"{err.e_y:.4f}"), ("e_phi_rad", f"{err.e_phi:.4f}"),
                       ("s_m", f"{err.s:.2f}")]
        if self._latched is not None:
            level, message = DiagnosticStatus.ERROR, self._latched
        elif reason is not None:
            level, message = DiagnosticStatus.WARN, f"stopping: {reason}"
        elif result is not None and not result.used_solution:
            level, message = DiagnosticStatus.WARN, f"holding steering: {result.status}"
        else:
            level, message = DiagnosticStatus.OK, "tracking"
        self._publish_diag(level, message, values)

    def _publish_diag(self, level: int, message: str, values) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        st = DiagnosticStatus(level=level, name="vmpc_controller", message=message,
                              hardware_id="vmpc_ros")
        st.values = [KeyValue(key=k, value=v) for k, v in values]
        arr.status = [st]
        self.pub_diag.publish(arr)

    def _publish_prediction(self, s: float, speed: float, result: StepResult) -> None:
        path = self._path
        times = self.controller.schedule.start_times + self.controller.schedule.dts
        s_pred = np.clip(s + speed * times, 0.0, path.length)
        xr, yr = np.interp(s_pred, path.s, path.x), np.interp(s_pred, path.s, path.y)
        hr = np.interp(s_pred, path.s, path.heading)
        e_y = result.predicted_outputs[:, 0]
        msg = Path()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = ifc.MAP_FRAME
        for x, y, h, e, ephi in zip(xr, yr, hr, e_y, result.predicted_outputs[:, 1]):
            ps = PoseStamped()
            ps.header = msg.header
            ps.pose.position.x = float(x - e * math.sin(h))
            ps.pose.position.y = float(y + e * math.cos(h))
            ps.pose.orientation = ifc.yaw_to_quaternion(float(h + ephi))
            msg.poses.append(ps)
        self.pub_pred.publish(msg)


def main(args=None) -> int:
    return run(VmpcControllerNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
