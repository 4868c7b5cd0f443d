"""In-process closed loop with sensing: the parts of the simulated ROS graph, in one process.

plant + actuators -> lidar pose and IMU (vmpc_ros.sim.sensors, seeded) -> Localizer
(vmpc_ros.estimation.localizer, the localization_bridge's logic with `odom_trigger: imu`) ->
the controller node's tick (vmpc_ros.loop.command_loop.CommandLoop) -> command latency -> plant,
in the order of the lockstep simulation (chassis_sim + localization_bridge + vmpc_controller with
`trigger: odom`), so that the same seed gives the same trajectory here and in the graph.

Time: plant step h = `sim_step`, control period T (T / h an integer), t_n = n h computed in
integer nanoseconds (n * h_ns, never accumulated); seconds are formed as a ROS stamp is read
(`conventions.ns_to_seconds`: sec + nanosec 1e-9), so the sensors and the filter see the floats
the graph's messages carry.
For n = 0, 1, 2, ...:
1. the plant state at t_n (t_0: the initial state, wheels straight);
2. the sensors are offered state(t_n): the lidar poses released at t_n (oldest first), then the
   IMU sample, if one is due (a pose's yaw through the quaternion round trip of its message,
   `message_yaw`);
3. the Localizer fuses the poses, then the IMU sample, and gives one odometry stamped t_n
   (always; an unusable one is marked by its covariance) after every IMU sample (formed when a
   tick reads it: the output is a pure function of the filter after that sample);
4. if n is a multiple of T / h: `CommandLoop.tick(t_n, latest odometry, received age 0)`
   (the odometry with the covariance's standard deviations, as the node decodes it);
5. the command stamped t_n reaches the actuators at t_n + `command_latency` (a stamp-ordered
   queue: at step m the newest command with stamp + latency <= t_m is applied); then the plant
   advances from t_n to t_{n+1} (the actuators' own dead time and lag act from there).
Before the first command arrives the actuators get steering 0 and the initial speed.

Outcome and metrics (as `closed_loop.run_closed_loop`, from the plant's ground truth, recorded
at every control tick): `completed` at the end of the path (within `end_margin`), `diverged`
when |e_y| exceeds `divergence_limit`, `plant_failure: <reason>` when the plant's integration
fails or its state is not finite, `stopped: <reason>` when the loop latches a stop (its own
tracking-error bound, repeated QP failures), `timeout` after `max_time`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from vmpc_ros.conventions import (
    normalized_quaternion,
    ns_to_seconds,
    quaternion_of_yaw,
    seconds_to_ns,
    yaw_of_quaternion,
)
from vmpc_ros.core.path import ReferencePath, tracking_error
from vmpc_ros.estimation.localizer import Localizer
from vmpc_ros.estimation.pose_imu_filter import ImuInput, PoseInput
from vmpc_ros.loop.command_loop import CommandLoop, OdomSample, odom_sample
from vmpc_ros.sim.closed_loop import Plant, Trace, run_end
from vmpc_ros.sim.sensors import Imu, ImuConfig, LidarConfig, LidarPoseSensor, sensor_generators

PATH_STAMP_NS = 1  # the stamp of the path given to the CommandLoop (any fixed value)


@dataclass(frozen=True)
class Sensing:
    """The simulated chassis around the plant (chassis_sim's parameters of the same names)."""
    sim_step: float = 0.01          # s, plant step h (a divisor of the control period)
    command_latency: float = 0.0    # s, command stamp -> actuators
    lidar: LidarConfig = field(default_factory=LidarConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    seed: int = 0                   # sensor noise (sensor_generators)
    use_pose_covariance: bool = True  # the filter takes the poses' covariance (the bridge's)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.sim_step) and 1e-4 <= self.sim_step <= 0.1):
            raise ValueError(f"sim_step = {self.sim_step!r} s is out of range [0.0001, 0.1]")
        if not (math.isfinite(self.command_latency) and 0.0 <= self.command_latency <= 2.0):
            raise ValueError(f"command_latency = {self.command_latency!r} s is out of range "
                             "[0, 2]")
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed = {self.seed!r} must be an integer >= 0")


def message_yaw(yaw: float) -> float:
    """A lidar yaw as the graph's filter gets it: written as the quaternion of a
    geometry_msgs/Pose (`conventions.quaternion_of_yaw`), read back normalized
    (`conventions.normalized_quaternion`, `conventions.yaw_of_quaternion`): the functions of
    chassis_sim and localization_bridge (the round trip changes the last bit of some yaws and
    wraps them to (-pi, pi])."""
    return yaw_of_quaternion(*normalized_quaternion(*quaternion_of_yaw(yaw)))


def _odometry_sample(odom, stamp_ns: int) -> OdomSample:
    """The controller's OdomSample of a Localizer output, through the same numbers as the
    graph's nav_msgs/Odometry (yaw as the quaternion localization_bridge writes)."""
    return odom_sample(stamp_ns, odom.x, odom.y, *quaternion_of_yaw(odom.yaw),
                       odom.v_x, odom.v_y, odom.yaw_rate, odom.pose_covariance.reshape(36),
                       odom.twist_covariance.reshape(36))


def run_sensed_loop(loop: CommandLoop, localizer: Localizer, plant: Plant, path: ReferencePath,
                    speed_profile: np.ndarray, *, sensing: Sensing = Sensing(),
                    initial_pose: tuple[float, float, float] | None = None,
                    initial_speed: float | None = None, lateral_offset: float = 0.0,
                    max_time: float | None = None, end_margin: float = 2.0,
                    divergence_limit: float = 5.0,
                    progress: Callable[[float], None] | None = None) -> Trace:
    """Run the loop on `path` with the reference speed `speed_profile` (m/s at each path point,
    given to the loop as the path_server's profile). The plant starts at `initial_pose`
    (x, y, yaw; default the path's start, offset `lateral_offset` to the left) at
    `initial_speed` (default the profile's first speed). `loop` and `localizer` are used as
    they are (fresh ones for a fresh run). `progress` is called about once per simulated
    second with the fraction of the path done."""
    period = loop.period
    h_ns = seconds_to_ns(sensing.sim_step)
    period_ns = seconds_to_ns(period)
    if h_ns <= 0 or period_ns % h_ns:
        raise ValueError(f"the control period {period} s is not a whole number of "
                         f"sim_step {sensing.sim_step} s")
    ticks_every = period_ns // h_ns
    latency_ns = seconds_to_ns(sensing.command_latency)
    speed_profile = np.asarray(speed_profile, dtype=float)
    loop.set_path(PATH_STAMP_NS, "map", path.x, path.y, path.curvature, speed_profile)
    if initial_pose is None:
        h0 = float(path.heading[0])
        initial_pose = (float(path.x[0]) - lateral_offset * math.sin(h0),
                        float(path.y[0]) + lateral_offset * math.cos(h0), h0)
    v0 = float(speed_profile[0]) if initial_speed is None else float(initial_speed)
    state = plant.reset(*initial_pose, v0)
    if max_time is None:
        max_time = 3.0 * path.length / max(float(np.min(speed_profile)), 1.0) + 10.0
    lidar_rng, imu_rng = sensor_generators(sensing.seed)
    lidar = LidarPoseSensor(sensing.lidar, lidar_rng)
    imu = Imu(sensing.imu, imu_rng)
    commands: deque[tuple[int, float, float]] = deque()  # (apply at ns, steer, speed)
    steer_applied, speed_applied = 0.0, v0
    odom: OdomSample | None = None
    odom_stamp: tuple[float, int] | None = None
    rows, statuses = [], []
    s_hint, outcome = None, "timeout"
    window = max(10.0, 3.0 * v0 * period + 5.0)
    ticks_per_report = max(1, int(round(1.0 / period)))
    n = 0
    while True:
        t_ns = n * h_ns
        t = ns_to_seconds(t_ns)
        if t >= max_time:
            break
        truth = replace(state, time=t)
        # 2-3: sensors, localization
        for m in lidar.update(truth):
            cov = (np.diag([m.sigma_xy ** 2, m.sigma_xy ** 2, m.sigma_yaw ** 2])
                   if sensing.use_pose_covariance else None)
            localizer.add_pose(PoseInput(m.stamp, m.x, m.y, message_yaw(m.yaw), cov), t)
        sample = imu.update(truth)
        if sample is not None and localizer.add_imu(
                ImuInput(sample.stamp, sample.yaw_rate, sample.accel_x, sample.accel_y),
                t) is not None:
            odom_stamp = (sample.stamp, t_ns)  # its odometry is formed when a tick reads it
        # 4: the controller tick, with the ground truth's metrics
        if n % ticks_every == 0:
            if odom_stamp is not None:  # the odometry of the latest IMU sample (pure: reading
                # it at the tick gives what forming it after that sample gave)
                odom = _odometry_sample(localizer.odometry(odom_stamp[0]), odom_stamp[1])
                odom_stamp = None
            err = tracking_error(path, truth.x, truth.y, truth.yaw, truth.v_x, truth.v_y,
                                 truth.yaw_rate, s_hint=s_hint,
                                 window=None if s_hint is None else window)
            s_hint = err.s
            end = run_end(path, err, end_margin, divergence_limit)
            if end is not None:
                outcome = end
                break
            if progress is not None and len(rows) % ticks_per_report == 0:
                progress(err.s / path.length)
            tick = loop.tick(t_ns, odom, 0.0)
            commands.append((t_ns + latency_ns, tick.steer, tick.speed))
            step = tick.step
            loc_err = (math.nan if odom is None
                       else math.hypot(odom.x - truth.x, odom.y - truth.y))
            rows.append((t, truth.x, truth.y, truth.speed, err.e_y, err.e_phi, truth.sideslip,
                         truth.steer, tick.steer,
                         0.0 if step is None else step.build_time,
                         0.0 if step is None else step.solve_time,
                         0 if step is None else step.iterations, tick.speed, loc_err))
            statuses.append(step.status if step is not None and not tick.stop_reason
                            else f"stop: {tick.stop_reason}")
            if tick.latched is not None:
                outcome = f"stopped: {tick.latched}"
                break
        # 5: commands that have reached the actuators, then the plant step
        while commands and commands[0][0] <= t_ns:
            _, steer_applied, speed_applied = commands.popleft()
        try:
            state = plant.advance(steer_applied, speed_applied, sensing.sim_step)
            if not all(math.isfinite(v) for v in (state.x, state.y, state.yaw, state.speed,
                                                  state.yaw_rate, state.sideslip)):
                raise FloatingPointError(f"plant state is not finite: {state}")
        except (ArithmeticError, ValueError) as exc:
            outcome = f"plant_failure: {type(exc).__name__}: {exc}"
            break
        n += 1
    a = np.array(rows, dtype=float).reshape(-1, 14)
    return Trace(*(a[:, i].copy() for i in range(11)), iterations=a[:, 11].astype(int),
                 statuses=tuple(statuses), completed=outcome == "completed", outcome=outcome,
                 rebuilds=loop.controller.rebuilds, speed_command=a[:, 12].copy(),
                 localization_error=a[:, 13].copy())
