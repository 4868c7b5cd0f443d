"""The controller node's per-tick logic without ROS: inputs -> one command (pure, no rclpy).

`CommandLoop` is what `vmpc_controller` runs every tick, and what `vmpc-rerun` runs offline on
a recorded drive, so that both compute the same commands from the same inputs, bit for bit.

Inputs of a tick: the time `now_ns` (integer nanoseconds of the node's clock; the node stamps
the command and its diagnostics with it), the latest odometry (`OdomSample`, its header stamp
in integer nanoseconds), the wall-clock time since that odometry was received, and the path
last accepted by `set_path` (validated: frame `map`, one profile point per pose, finite speeds
in [0, max_speed], at least 3 points, coordinates within +-`core.path.MAX_ABS_COORDINATE`,
|curvature| <= MAX_PATH_CURVATURE).

One tick (in this order):
1. Watchdogs (a safe stop = speed ramped to 0 at the deceleration limit, steering held):
   no path, no odometry, odometry older than `odom_timeout` by its stamp, stamped more than
   `odom_timeout` in the future, received longer ago than max(odom_timeout, 5 periods) by the
   wall clock, odometry whose position lies beyond +-`core.path.MAX_ABS_COORDINATE` (no path
   is there) or whose position or v_x standard deviation (from its covariance) is
   above `max_odom_position_std` / `max_odom_velocity_std` (e.g. a localization that has not
   converged or is lost), an odometry speed faster than the controller's max_speed
   (implausible) or below MIN_ODOM_SPEED (rolling backwards), or a latched stop.
2. The tracking error of eq. (3) (`core.path.tracking_error`), searched within a window of
   max(10 m, 3 v_x T + 5 m) around the previous tick's arc length (the whole path on the first
   tick after a new path). |e_y| > `max_lateral_error` or |e_phi| > `max_heading_error`
   latches a stop (ERROR) until a new path; within 0.5 m of the path's end: stop.
3. Delay compensation (`PathTrackingController.compensate_delays`, with the model `step`
   uses and exact ZOH steps of any length, `vmpc_ros.core.propagation`): for a vehicle without a
   steering actuator model the error state is predicted over the odometry's age (clamped to
   [0, 0.2] s) plus `actuation_delay` by one exact ZOH step with the steering held; for a
   vehicle with one (vehicle `steer_time_constant`, `steer_dead_time`) it is rolled over the
   commands acting since the odometry's stamp, and `step` continues over the dead time
   (vehicle dead time plus `actuation_delay`) with the commands sent but not yet acting. The
   arc length advances by v_x times the time predicted.
4. `PathTrackingController.step` with the curvature previewed from there; `max_qp_failures`
   consecutive ticks without a QP solution latch a stop. A re-linearization the step left
   (the controller's `relinearize = after_command`) is `relinearize()`'s, after the command is
   out.
5. Speed command: the profile speed at s, capped by the lateral acceleration bound on the
   previewed curvature, v <= sqrt(a_lat,max / max|kappa|), and moved towards that target by at
   most max_accel T up or max_decel T down per tick (T = the control period). The first tick
   that has a usable odometry (a position within the map's bound, within the
   standard-deviation limits, a plausible speed) takes over a moving vehicle at its speed
   (until then the command is a stand-still). Every speed
   command lies in [0, min(max_speed, the path's highest profile speed)]: a take-over or a
   command above that is cut to it at once.

What an offline re-run from a bag cannot reproduce: the wall-clock watchdog (step 1, "no
odometry received for ..."; the re-run passes the age 0 unless the recorded diagnostics say the
watchdog fired), live parameter changes (`ros2 param set`) unless they are applied at the same
tick, and anything before the first recorded tick (the QP's warm start and the latches carry
state from tick to tick, so a recording must start with the controller).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from vmpc_ros.conventions import MAP_FRAME, yaw_of_quaternion
from vmpc_ros.core.controller import PathTrackingController, StepResult
from vmpc_ros.core.params import (
    RETUNABLE,
    ControllerParams,
    ParamSpec,
    VehicleParams,
    config_file,
    load_controller,
    load_vehicle,
    node_qp_solver_spec,
)
from vmpc_ros.core.path import (
    MAX_ABS_COORDINATE,
    PathError,
    PathErrorState,
    ReferencePath,
    tracking_error,
)
from vmpc_ros.loop.prepared_path import PathRefused, PreparedPath

MAX_PATH_CURVATURE = 1.0  # 1/m: a path bending tighter than a 1 m radius is refused
# m/s: odometry slower than this says the vehicle rolls backwards (a forward-only controller
# stops it); the margin keeps a standing vehicle's odometry noise from stopping it (the
# localization's estimate at a standstill start reached -0.29 m/s in the graph tests)
MIN_ODOM_SPEED = -1.0
_max, _min = np.maximum.reduce, np.minimum.reduce  # ndarray.max/min without their wrappers


def _setting(default: Any, description: str, unit: str = "", low: float | None = None,
             high: float | None = None) -> Any:
    """A field of LoopSettings with its ParamSpec (named after the field, in SETTINGS)."""
    return dataclasses.field(default=default, metadata={
        "spec": ParamSpec("", default, description, unit, low, high)})


@dataclass(frozen=True)
class LoopSettings:
    """The loop's settings; each is also a live parameter of the node (SETTINGS)."""
    max_lateral_accel: float = _setting(3.0, "lateral acceleration bound of the speed command",
                                        "m/s^2", 0.1, 10.0)
    max_accel: float = _setting(1.5, "acceleration limit of the speed command", "m/s^2", 0.05,
                                10.0)
    max_decel: float = _setting(3.0, "deceleration limit of the speed command (and of a safe "
                                "stop)", "m/s^2", 0.05, 10.0)
    odom_timeout: float = _setting(0.2, "odometry older than this stops the vehicle", "s", 0.02,
                                   5.0)
    max_lateral_error: float = _setting(2.0, "|e_y| beyond this: latched stop, ERROR", "m", 0.05,
                                        20.0)
    max_heading_error: float = _setting(0.8, "|e_phi| beyond this: latched stop, ERROR", "rad",
                                        0.05, 3.14)
    max_qp_failures: int = _setting(10, "consecutive ticks without a QP solution before a "
                                    "latched stop", "ticks", 1, 1000)
    delay_compensation: bool = _setting(True, "predict the error state over the odometry's age "
                                        "(and actuation_delay) before each step")
    actuation_delay: float = _setting(0.0, "known delay from command to actuator (e.g. CAN + "
                                      "servo dead time) beyond the vehicle file's "
                                      "steer_dead_time, compensated by the delay compensation",
                                      "s", 0.0, 0.5)
    max_odom_position_std: float = _setting(0.1, "odometry whose position standard deviation "
                                            "(the larger of x and y, from its covariance) is "
                                            "above this is refused: stop", "m", 0.001, 100.0)
    max_odom_velocity_std: float = _setting(0.2, "odometry whose v_x standard deviation (from "
                                            "its covariance) is above this is refused: stop; a "
                                            "moving vehicle is taken over only with odometry "
                                            "within both limits", "m/s", 0.001, 100.0)

    def replace(self, **changes) -> "LoopSettings":
        """A copy with `changes`; ValueError naming an unknown setting or a bad value."""
        checked = {}
        for name, value in changes.items():
            spec = _SETTING.get(name)
            if spec is None:
                raise ValueError(f"unknown setting {name!r} (known: {', '.join(_SETTING)})")
            checked[name] = spec.check(value)
        return dataclasses.replace(self, **checked)


# the settings as parameter specs (the node declares them as its live parameters)
SETTINGS = tuple(dataclasses.replace(f.metadata["spec"], name=f.name)
                 for f in dataclasses.fields(LoopSettings))
_SETTING = {s.name: s for s in SETTINGS}


@dataclass(frozen=True)
class OdomSample:
    stamp_ns: int      # header stamp, ns of the node's clock
    x: float           # m, map
    y: float
    yaw: float         # rad
    v_x: float         # m/s, base_link
    v_y: float
    yaw_rate: float    # rad/s
    position_std: float = 0.0  # m, the larger of the x and y standard deviations (inf: unknown)
    velocity_std: float = 0.0  # m/s, standard deviation of v_x (inf: unknown)

    @property
    def stamp(self) -> float:
        return self.stamp_ns * 1e-9


def _std(variance: float) -> float:
    """Standard deviation of a covariance entry; inf for a negative or non-finite one."""
    v = float(variance)
    return math.sqrt(v) if math.isfinite(v) and v >= 0.0 else math.inf


def odom_sample(stamp: int, x: float, y: float, qx: float, qy: float, qz: float, qw: float,
                v_x: float, v_y: float, yaw_rate: float, pose_covariance=None,
                twist_covariance=None) -> OdomSample | None:
    """The odometry the loop uses, from the fields of a nav_msgs/Odometry; None for a corrupt
    one (non-finite value, a zero quaternion or one whose squared norm overflows): the node
    ignores it and the odom timeout stops.
    The covariances (36 values each, row-major 6x6 over x, y, z, rot x, rot y, rot z) give the
    standard deviations of x, y and v_x (entries 0 and 7 of the pose, 0 of the twist); without
    them the standard deviations are 0 (always within the limits)."""
    values = (x, y, v_x, v_y, yaw_rate, qx, qy, qz, qw)
    if not all(math.isfinite(v) for v in values):
        return None
    norm2 = qx * qx + qy * qy + qz * qz + qw * qw  # inf for components near 1e154 and above
    if not 1e-12 <= norm2 < math.inf:
        return None
    position_std = 0.0 if pose_covariance is None else \
        max(_std(pose_covariance[0]), _std(pose_covariance[7]))
    velocity_std = 0.0 if twist_covariance is None else _std(twist_covariance[0])
    return OdomSample(int(stamp), x, y, yaw_of_quaternion(qx, qy, qz, qw), v_x, v_y, yaw_rate,
                      position_std, velocity_std)


def odom_key(odom: OdomSample) -> str:
    """x, y (m) and v_x (m/s) of `odom` exactly (repr round-trips a float): the node's
    diagnostics name with it which of several odometries of one stamp a tick used."""
    return f"{odom.x!r} {odom.y!r} {odom.v_x!r}"


def odom_refusal(odom: OdomSample, settings: "LoopSettings") -> str:
    """Why the loop refuses this odometry by its position (beyond the map's +-MAX_ABS_COORDINATE,
    where no path can be) or its standard deviations ("" if it does not)."""
    if not (abs(odom.x) <= MAX_ABS_COORDINATE and abs(odom.y) <= MAX_ABS_COORDINATE):
        return (f"odometry not usable: position x={odom.x:.6g} m, y={odom.y:.6g} m beyond "
                f"+-{MAX_ABS_COORDINATE:g} m (a path's coordinates are within it)")
    if not odom.position_std <= settings.max_odom_position_std:
        return (f"odometry not usable: position std {odom.position_std:.3g} m "
                f"(max_odom_position_std {settings.max_odom_position_std:g} m)")
    if not odom.velocity_std <= settings.max_odom_velocity_std:
        return (f"odometry not usable: speed std {odom.velocity_std:.3g} m/s "
                f"(max_odom_velocity_std {settings.max_odom_velocity_std:g} m/s)")
    return ""


# the node's read-only parameters that choose the configuration, with their defaults (the
# schedule is the one config/controller.yaml's `schedule:` names: `vmpc-eval --controller
# default`)
STRUCTURAL_DEFAULTS = {"vehicle_file": "", "controller_file": "", "schedule": "vmpc_speed",
                       "trigger": "odom", "qp_solver": ""}
# the node's read-only qp_solver: the controller file's solver.qp_solver, or "" for the file's
QP_SOLVER_PARAM = node_qp_solver_spec(STRUCTURAL_DEFAULTS["qp_solver"])


def load_configs(vehicle_file: str, controller_file: str, schedule: str,
                 qp_solver: str = "") -> tuple[VehicleParams, ControllerParams]:
    """The vehicle and controller parameters the node's structural parameters name (ConfigError
    naming the file, key and value); a non-empty `qp_solver` replaces the file's."""
    params = load_controller(config_file(controller_file, "controller.yaml"), schedule)
    if qp_solver != "":
        params = dataclasses.replace(params, qp_solver=QP_SOLVER_PARAM.check(qp_solver))
    return load_vehicle(config_file(vehicle_file, "vehicle_sedan.yaml")), params


def loop_from_parameters(values: Mapping[str, Any]) -> "CommandLoop":
    """A CommandLoop configured as the node is by these parameter values (structural, the
    controller's re-tunable weights and limits, the loop's settings; any other name, e.g.
    use_sim_time or diagnostics_every, is not the loop's and is ignored). ValueError (or
    ConfigError) naming a bad value."""
    structural = {k: values.get(k, v) for k, v in STRUCTURAL_DEFAULTS.items()}
    vehicle, params = load_configs(structural["vehicle_file"], structural["controller_file"],
                                   structural["schedule"], structural["qp_solver"])
    settings = LoopSettings().replace(**{k: values[k] for k in _SETTING if k in values})
    loop = CommandLoop(vehicle, params, settings)
    tuning = {k: float(values[k]) for k in RETUNABLE if k in values}
    if tuning:
        loop.controller.retune(**tuning)
    return loop


@dataclass(frozen=True)
class TickResult:
    now_ns: int
    steer: float                    # rad, the command
    speed: float                    # m/s, the command
    stop_reason: str                # "" while tracking
    latched: str | None             # a latched stop (ERROR) or None
    step: StepResult | None         # None when the controller did not run
    error: PathErrorState | None     # tracking error at the odometry (before delay compensation)
    odom_stamp_ns: int | None       # the odometry this tick used
    odom_age: float                 # s, now - odometry stamp (NaN without odometry)
    path_stamp_ns: int | None       # the path this tick used
    speed_command_set: bool         # False until the first odometry (speed 0, nothing known)


class CommandLoop:
    def __init__(self, vehicle: VehicleParams, params: ControllerParams,
                 settings: LoopSettings = LoopSettings()):
        self.controller = PathTrackingController(vehicle, params)
        self.settings = settings
        self.period = params.control_period
        self.path: ReferencePath | None = None
        self.path_stamp_ns: int | None = None
        self._speed_profile: np.ndarray | None = None
        self._top_speed: float | None = None   # m/s, the path's highest profile speed
        self._s_hint: float | None = None
        self.steer = 0.0
        self.speed_command: float | None = None
        self.failures = 0
        self.latched: str | None = None

    def update_settings(self, **changes) -> None:
        self.settings = self.settings.replace(**changes)

    # -- path -------------------------------------------------------------------------------

    def set_path(self, stamp: int, frame_id: str, x, y, curvature, speed) -> bool:
        """Take a new path (pose points, profile curvature and speed per point). Returns False
        for the path already in use (same stamp: a periodic republish keeps the state and the
        latches); raises PathRefused naming the problem (the previous path is kept)."""
        if self.path is not None and stamp == self.path_stamp_ns:
            return False
        return self.install_path(self.prepare_path(stamp, frame_id, x, y, curvature, speed))

    def prepare_path(self, stamp: int, frame_id: str, x, y, curvature, speed) -> PreparedPath:
        """The checks and the geometry of `set_path`, without touching the loop's state (safe
        to run in another thread than `tick`); PathRefused naming the problem."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        speed, curvature = np.asarray(speed, float), np.asarray(curvature, float)
        if len(curvature) != len(x):
            raise PathRefused(f"path has {len(x)} poses, its profile {len(curvature)} points")
        if len(speed) != len(x):
            raise PathRefused(f"path has {len(x)} poses, its profile {len(speed)} speeds")
        if not np.all(np.isfinite(speed)) or np.any(speed < 0.0):
            raise PathRefused("path profile speed must be finite and >= 0")
        if frame_id != MAP_FRAME:
            raise PathRefused(f"path frame is {frame_id!r}, not {MAP_FRAME!r}")
        top = self.controller.params.max_speed
        if np.any(speed > top):
            raise PathRefused(f"path profile speed up to {float(np.max(speed)):g} m/s "
                              f"is above the controller's max_speed {top:g} m/s")
        try:
            ref = ReferencePath.from_points(x, y, curvature=curvature, min_points=3,
                                            max_abs_curvature=MAX_PATH_CURVATURE)
        except (PathError, ValueError) as exc:
            raise PathRefused(str(exc)) from None
        return PreparedPath(int(stamp), ref, speed)

    def install_path(self, prepared: PreparedPath) -> bool:
        """Use a prepared path from the next tick on (False: its stamp is the current path's,
        nothing changes); releases the latches."""
        if self.path is not None and prepared.stamp_ns == self.path_stamp_ns:
            return False
        self.path, self._speed_profile = prepared.path, prepared.speed
        self.path_stamp_ns = prepared.stamp_ns
        self._top_speed = float(np.max(prepared.speed))
        self._s_hint = None
        self.latched = None
        self.failures = 0
        return True

    # -- the tick ---------------------------------------------------------------------------

    def tick(self, now_ns: int, odom: OdomSample | None,
             odom_received_age: float = 0.0) -> TickResult:
        """One control tick at `now_ns` with the latest odometry, received
        `odom_received_age` seconds ago by the wall clock (module docstring)."""
        now = now_ns * 1e-9
        path, cfg = self.path, self.settings
        reason = None
        if odom is not None:
            stamp = odom.stamp_ns * 1e-9   # OdomSample.stamp
        if path is None:
            reason = "no path"
        elif odom is None:
            reason = "no odometry"
        elif now - stamp > cfg.odom_timeout:
            reason = f"odometry {now - stamp:.3f} s old (timeout {cfg.odom_timeout} s)"
        elif stamp > now + cfg.odom_timeout:
            reason = f"odometry stamped {stamp - now:.3f} s in the future (another clock?)"
        elif odom_received_age > max(cfg.odom_timeout, 5 * self.period):
            # received long ago by the wall clock, whatever its stamp says
            reason = f"no odometry received for {odom_received_age:.3f} s"
        elif refusal := odom_refusal(odom, cfg):
            reason = refusal
        elif (speed_problem := self._odom_speed_problem(odom)) is not None:
            reason = speed_problem
        elif self.latched is not None:
            reason = self.latched
        result, err, kappa = None, None, None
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
            if abs(err.e_y) > cfg.max_lateral_error or abs(err.e_phi) > cfg.max_heading_error:
                self.latched = (f"tracking error e_y {err.e_y:.2f} m, e_phi {err.e_phi:.2f} rad "
                                "beyond the bound")
                reason = self.latched
            elif err.s >= path.length - 0.5:
                reason = "end of path"
            else:
                result, kappa = self._step(now, odom, err)
                if result.used_solution:
                    self.failures = 0
                else:
                    self.failures += 1
                    if self.failures >= cfg.max_qp_failures:
                        self.latched = f"{self.failures} consecutive QP failures ({result.status})"
                        reason = self.latched
                self.steer = result.steer
        top = self._speed_cap()
        if (self.speed_command is None and odom is not None and not odom_refusal(odom, cfg)
                and self._odom_speed_problem(odom) is None):
            # take over a moving vehicle at its speed, within the vehicle's and the path's top
            self.speed_command = min(max(odom.v_x, 0.0), top)
        if self.speed_command is None:
            speed = 0.0  # nothing known yet: stand still
        else:
            target = self._speed_target(err.s, kappa) if reason is None else 0.0
            up, down = cfg.max_accel * self.period, cfg.max_decel * self.period
            self.speed_command = min(max(target, self.speed_command - down),
                                     self.speed_command + up, top)
            speed = self.speed_command
        return TickResult(now_ns=now_ns, steer=self.steer, speed=speed, stop_reason=reason or "",
                          latched=self.latched, step=result, error=err,
                          odom_stamp_ns=None if odom is None else odom.stamp_ns,
                          odom_age=math.nan if odom is None else now - stamp,
                          path_stamp_ns=self.path_stamp_ns,
                          speed_command_set=self.speed_command is not None)

    def relinearize(self) -> bool:
        """The controller's re-linearization left by this tick
        (`PathTrackingController.relinearize`): run it once the tick's command is out; True
        when it built. A caller that does not is served the same commands: the next tick
        builds first."""
        return self.controller.relinearize()

    def _step(self, now: float, odom: OdomSample, err: PathErrorState):
        cfg, controller = self.settings, self.controller
        # the odometry is (now - stamp) old and the command acts `actuation_delay` (plus the
        # vehicle's dead time) later: predict the error state to that moment
        age, extra = 0.0, 0.0
        if cfg.delay_compensation:
            age, extra = min(max(now - odom.stamp, 0.0), 0.2), cfg.actuation_delay
        x0, ahead = controller.compensate_delays(err.state_vector(), odom.v_x, err.curvature,
                                                 self.steer, age, extra)
        s_now = err.s + max(odom.v_x, 0.0) * ahead
        kappa = self.path.curvature_at(controller.preview_arc_lengths(s_now, odom.v_x))
        return controller.step(x0, max(odom.v_x, 1e-3), kappa, self.steer), kappa

    def _odom_speed_problem(self, odom: OdomSample) -> str | None:
        """Why the odometry's speed is not usable, or None: faster than the vehicle's
        max_speed (implausible: a glitch or a unit error, refused like a NaN), or backwards."""
        top = self.controller.params.max_speed
        if not abs(odom.v_x) <= top:
            return (f"odometry speed {odom.v_x:g} m/s is implausible (beyond max_speed "
                    f"{top:g} m/s)")
        if odom.v_x < MIN_ODOM_SPEED:
            return f"odometry speed {odom.v_x:.2f} m/s: the vehicle rolls backwards"
        return None

    def _speed_cap(self) -> float:
        """The largest speed command: the controller's max_speed and the path's top speed."""
        top = self.controller.params.max_speed
        return top if self._top_speed is None else min(top, self._top_speed)

    def _speed_target(self, s: float, kappa: np.ndarray) -> float:
        path = self.path
        v_profile = float(np.interp(s, path.s, self._speed_profile))
        k_max = float(max(_max(kappa), -_min(kappa)))  # max |kappa|, without a temporary
        v_lat = math.sqrt(self.settings.max_lateral_accel / k_max) if k_max > 1e-9 else math.inf
        return min(v_profile, v_lat)

    def prediction_points(self, s: float, speed: float, result: StepResult) -> np.ndarray:
        """`prediction_points` on the loop's path and the controller's current schedule."""
        return prediction_points(self.path, self.controller.schedule, s, speed, result)


def prediction_points(path: ReferencePath, schedule, s: float, speed: float,
                      result: StepResult) -> np.ndarray:
    """(N, 3) map poses [x, y, yaw] of the predicted trajectory of `result`, a step on `path`
    with `schedule` (the reference points the vehicle reaches at `speed` by the end of each
    step, offset by the predicted e_y and e_phi)."""
    times = schedule.start_times + schedule.dts
    s_pred = np.clip(s + speed * times, 0.0, path.length)
    xr, yr = np.interp(s_pred, path.s, path.x), np.interp(s_pred, path.s, path.y)
    hr = np.interp(s_pred, path.s, path.heading)
    e_y, e_phi = result.predicted_outputs[:, 0], result.predicted_outputs[:, 1]
    return np.column_stack((xr - e_y * np.sin(hr), yr + e_y * np.cos(hr), hr + e_phi))
