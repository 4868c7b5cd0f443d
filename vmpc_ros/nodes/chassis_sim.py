"""chassis_sim: the simulated vehicle of the graph (plant, actuators, lidar pose, IMU, clock).

A vehicle plant (`plant`: `st` = vmpc_ros.sim.plant.SingleTrackPlant, `mb` =
vmpc_ros.sim.multibody.MultiBodyPlant, speed >= 0.5 m/s) with its actuators
(vmpc_ros.sim.actuators) is advanced in fixed steps of `sim_step` seconds of simulated time (the
plant sub-steps internally), starting from (`initial_x`, `initial_y`, `initial_yaw`,
`initial_speed`) at simulated time 0 with the wheels straight.

Command (`command`, sensor_msgs/JointState, the convention of vmpc_ros.ros.interfaces). A
command that `command_from_msg` refuses (missing joints, NaN/inf) or with a negative speed (the
plants do not reverse) is counted, reported in the diagnostics and ignored: the last good
command is held. Until the first command takes effect the vehicle holds 0 rad steering and
`initial_speed`. When a command acts:
- `command_latency` > 0 or lockstep: a stamp-ordered queue. The command stamped t acts from
  the first plant step t_n >= t + command_latency (a latency that is not a whole number of
  steps rounds up to one); the step then advances from t_n with it (the actuators' own dead
  time and lag act from there). Each step applies the newest command that is due and drops the
  older ones; a command stamped before the newest one queued is stale and dropped (counted as
  `commands_late`), never applied later.
- otherwise (free-running, `command_latency` 0): the last valid command received is applied from
  the next plant step (its stamp is not used).
No command is a timeout: the last one is held until the next.

Time, free-running (`lockstep: false`). The step loop is paced by a steady (monotonic) wall
clock, so simulated time advances in exact `sim_step` increments however the wall timer
jitters: each timer callback runs every step that is due (catching up when late) but at most
`max_catchup_steps`; a larger backlog is dropped (the simulation then runs slower than asked,
counted as `dropped_steps`, WARN diagnostic) rather than in bursts.
- `publish_clock: true`: the node is the graph's time source. Simulated time starts at 0 and
  runs at `real_time_factor` x wall time; after every step it publishes rosgraph_msgs/Clock on
  `/clock`; every stamp is the simulated time (the other nodes run with use_sim_time:=true).
- `publish_clock: false`: it runs at wall-clock rate (real_time_factor is not used) and stamps
  with the node clock: stamp = the node clock's time at start-up + simulated time (+ any dropped
  backlog, so that stamps stay with the node clock).
- `start_gate: true`: simulated time starts only once the graph is connected (below); without
  it, at once.

Time, lockstep (`lockstep: true`, needs `publish_clock: true`): one fixed order of events (the
in-process closed loop follows the same), with t_n = n sim_step in integer nanoseconds and
T = `control_period` (a whole number of steps). At each t_n the node publishes `/clock` = t_n,
ground truth, the lidar poses released at t_n (oldest first) and the IMU sample. If t_n is a
multiple of T it then waits for the command stamped exactly t_n (the controller's answer to the
odometry of t_n) before it advances the plant to t_{n+1}; other steps advance at once. The wait is
bounded by `step_timeout` of wall time: a step advanced without its command is counted
(`step_timeouts`, WARN diagnostic) and the last command is held. The outcome depends only on the
inputs, never on the host's load. `real_time_factor` is an upper bound here: a control period starts
no earlier than T / real_time_factor of wall time after the previous one (100 = as fast as the graph
answers).

Start gate (lockstep always; free-running with `start_gate`). DDS may link a subscription
seconds after start, and a message published before that is lost. The simulation therefore
publishes nothing until `/clock`, `imu` and `lidar_pose` have a subscriber, `command` a
publisher and `ground_truth` at least `start_ground_truth_subscribers` subscribers (at most
`start_timeout` of wall time, then it starts anyway and says so). In lockstep it then publishes
t_0 and waits for the command stamped 0 (up to `start_timeout`), re-sending `/clock` 0 and the
t_0 IMU sample (the same message: a filter drops the duplicate) every RESEND_PERIOD, so that a
first exchange lost to a late match is repeated; simulated time starts with the controller's
first answer. While the gate is closed the diagnostics (every second of wall time) say what it
waits for.

Publications (stamps = the simulated time of the state they describe):
- `ground_truth` (nav_msgs/Odometry) every 1 / `ground_truth_rate` s: pose of the centre of
  mass (= `base_link`) in `map`, twist in `base_link` (linear.x = v_x, linear.y = v_y,
  angular.z = yaw rate), covariances zero.
- `lidar_pose` (geometry_msgs/PoseWithCovarianceStamped, frame `map`): vmpc_ros.sim.sensors'
  lidar at `lidar_rate`, stamped at measurement time and published `lidar_latency` s later;
  covariance diag(sigma_xy^2, sigma_xy^2, 0, 0, 0, sigma_yaw^2) (z, roll, pitch not measured,
  0 as amcl does).
- `imu` (sensor_msgs/Imu, frame `base_link`) at `imu_rate`: angular_velocity.z = yaw rate with
  bias and noise, linear_acceleration x, y = body-frame acceleration of the centre of mass plus
  noise, z = +9.81 m/s^2 (specific force on level ground, REP-145); no orientation
  (orientation_covariance[0] = -1).
- `diagnostics` (diagnostic_msgs/DiagnosticArray) every `diagnostics_period` s of simulated
  time and at a plant failure: mode, sim time, measured real-time factor, steps, dropped steps,
  lockstep step timeouts, commands received / invalid (with the last reason) / late, the
  command in use and its stamp, plant state.
- `/clock` (rosgraph_msgs/Clock) with `publish_clock: true`, after every step.
Rates are rounded to a whole number of plant steps (a sensor samples at the first step at or
after each point of its time grid).

Plant failure: an exception from `advance` (the multi-body plant raises below 0.25 m/s or after
a spin makes its wheel model divide by zero) or a non-finite state does not stop the node: the
plant is no longer advanced, an ERROR diagnostic carries the reason, lidar and IMU stop, and
`ground_truth` keeps being published with the last good state (pose and twist frozen, stamps
advancing with the clock, which keeps running). Restart the node to start over.

Invalid start-up parameters (unknown plant, unreadable vehicle file, an initial speed the plant
refuses) end the node with the reason (exit code 1).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu, JointState

from vmpc_ros.conventions import TOPIC_CLOCK, ns_to_seconds, seconds_to_ns, stamp_ns
from vmpc_ros.core.params import ConfigError, ParamSpec, config_file, load_vehicle
from vmpc_ros.errors import VmpcError
from vmpc_ros.ros.interfaces import (
    BASE_FRAME,
    MAP_FRAME,
    QOS_DEFAULT,
    QOS_IMU,
    TOPIC_COMMAND,
    TOPIC_DIAGNOSTICS,
    TOPIC_GROUND_TRUTH,
    TOPIC_IMU,
    TOPIC_LIDAR_POSE,
    Command,
    MessageError,
    command_from_msg,
    ns_to_stamp,
    yaw_to_quaternion,
)
from vmpc_ros.ros.main import run
from vmpc_ros.ros.parameters import declare_all, handle_changes
from vmpc_ros.sim.actuators import ActuatorParams
from vmpc_ros.sim.plant import GRAVITY, PlantState, SingleTrackPlant
from vmpc_ros.sim.sensors import (
    Imu as ImuSensor,
    ImuConfig,
    LidarConfig,
    LidarPoseSensor,
    sensor_generators,
)

DEFAULT_VEHICLE = "vehicle_sedan.yaml"
PLANTS = ("st", "mb")
MIN_TIMER_PERIOD = 0.001  # s of wall time
MAX_LOCKSTEP_TIMER_PERIOD = 0.01  # s of wall time: the resolution of the lockstep timeouts
RESEND_PERIOD = 1.0  # s of wall time between re-sends of t_0 while the start gate waits
GATE_REPORT_PERIOD = 1.0  # s of wall time between diagnostics while the start gate is closed
FUTURE_TOLERANCE_NS = 1_000_000_000  # free-running: a command stamped this far ahead of the
                                     # simulated time is on another clock, refused (lockstep:
                                     # any command stamped ahead of it)

PARAMS = (
    ParamSpec("plant", "st", "vehicle body model: st = CommonRoad single-track, mb = CommonRoad "
              "multi-body (needs a speed >= 0.5 m/s, no standstill)", read_only=True),
    ParamSpec("vehicle_file", DEFAULT_VEHICLE,
              "vehicle parameter file: a path (absolute, or from the working directory if the file "
              "is there), else a name in the package's config directory (vehicle_sedan.yaml = "
              "Table 1, vehicle_chassis.yaml = the Section 5 platform)", read_only=True),
    ParamSpec("mu", 1.0, "tire-road friction coefficient", "1", 0.1, 2.0, read_only=True),
    ParamSpec("steer_time_constant", 0.05, "first-order lag of the steering servo", "s",
              0.001, 2.0, read_only=True),
    ParamSpec("steer_dead_time", 0.0, "dead time before a steering command reaches the servo", "s",
              0.0, 2.0, read_only=True),
    ParamSpec("speed_gain", 1.0, "proportional speed loop: a = speed_gain (v_ref - v)", "1/s",
              0.0, 100.0, read_only=True),
    ParamSpec("max_accel", 3.0, "largest acceleration of the speed loop", "m/s^2", 0.0, 20.0,
              read_only=True),
    ParamSpec("max_decel", 6.0, "largest deceleration of the speed loop", "m/s^2", 0.0, 20.0,
              read_only=True),
    ParamSpec("initial_x", 0.0, "initial x of the centre of mass in map", "m", -1e7, 1e7,
              read_only=True),
    ParamSpec("initial_y", 0.0, "initial y of the centre of mass in map", "m", -1e7, 1e7,
              read_only=True),
    ParamSpec("initial_yaw", 0.0, "initial yaw in map (REP-103, counter-clockwise)", "rad",
              -2 * math.pi, 2 * math.pi, read_only=True),
    ParamSpec("initial_speed", 15.0 / 3.6, "initial speed, and the speed command until the first "
              "command arrives", "m/s", 0.0, 100.0, read_only=True),
    ParamSpec("sim_step", 0.01, "simulated time per plant step (the plant sub-steps internally)",
              "s", 0.001, 0.1, read_only=True),
    ParamSpec("publish_clock", False, "be the time source: publish /clock, stamp with simulated "
              "time starting at 0, run at real_time_factor (the other nodes use_sim_time:=true)",
              read_only=True),
    ParamSpec("real_time_factor", 1.0, "simulated seconds per wall second (publish_clock only); "
              "lockstep: an upper bound (the graph's answer time may make it slower)",
              "1", 0.01, 100.0),
    ParamSpec("lockstep", False, "advance one control_period only when the command stamped at its "
              "start has arrived (needs publish_clock); false: free-running at real_time_factor",
              read_only=True),
    ParamSpec("control_period", 0.02, "lockstep: the controller's period; the simulation waits for "
              "the command stamped at each multiple of it (a whole number of sim_step)", "s",
              0.001, 1.0, read_only=True),
    ParamSpec("command_latency", 0.0, "modelled command transport delay: the command stamped t "
              "acts from the first step at or after t + command_latency (stamp-ordered queue)", "s",
              0.0, 1.0, read_only=True),
    ParamSpec("step_timeout", 10.0, "lockstep: wall time to wait for the command of a control "
              "period; then the step advances with the last command held (counted, WARN)", "s",
              0.01, 600.0, read_only=True),
    ParamSpec("start_gate", False, "free-running: start simulated time only once the graph is "
              "connected (lockstep always does)", read_only=True),
    ParamSpec("start_timeout", 60.0, "wall time the start gate waits for the graph (and, in "
              "lockstep, for the first command) before starting anyway", "s", 0.1, 3600.0,
              read_only=True),
    ParamSpec("start_ground_truth_subscribers", 0, "the start gate also waits until ground_truth "
              "has this many subscribers (recorders that must see the whole run)", "", 0, 100,
              read_only=True),
    ParamSpec("max_catchup_steps", 10, "most plant steps one timer callback runs to catch up; "
              "a larger backlog is dropped", "steps", 1, 10000),
    ParamSpec("ground_truth_rate", 100.0, "ground_truth publication rate", "Hz", 0.1, 1000.0,
              read_only=True),
    ParamSpec("lidar_rate", 10.0, "lidar pose rate", "Hz", 0.1, 1000.0, read_only=True),
    ParamSpec("lidar_sigma_xy", 0.02, "standard deviation of the lidar x and y noise", "m",
              0.0, 10.0, read_only=True),
    ParamSpec("lidar_sigma_yaw", 0.005, "standard deviation of the lidar yaw noise", "rad",
              0.0, 1.0, read_only=True),
    ParamSpec("lidar_latency", 0.05, "delay from lidar measurement to publication", "s",
              0.0, 2.0, read_only=True),
    ParamSpec("imu_rate", 100.0, "IMU rate", "Hz", 0.1, 1000.0, read_only=True),
    ParamSpec("imu_gyro_bias", 0.001, "constant yaw-rate bias", "rad/s", -1.0, 1.0,
              read_only=True),
    ParamSpec("imu_gyro_sigma", 0.005, "standard deviation of the yaw-rate noise", "rad/s",
              0.0, 1.0, read_only=True),
    ParamSpec("imu_accel_sigma", 0.05, "standard deviation of the acceleration noise", "m/s^2",
              0.0, 10.0, read_only=True),
    ParamSpec("seed", 0, "seed of the sensor noise (same seed, same noise sequence)", "",
              0, 2**31 - 1, read_only=True),
    ParamSpec("diagnostics_period", 1.0, "diagnostics period in simulated time", "s", 0.01, 60.0,
              read_only=True),
)


class SetupError(VmpcError, RuntimeError):
    """Start-up parameters the simulation cannot run with; the message says why."""


def _every(rate: float, step: float) -> int:
    """Plant steps per publication at `rate` Hz (at least 1)."""
    return max(1, int(round(1.0 / (rate * step))))


class ChassisSim(Node):
    def __init__(self):
        super().__init__("chassis_sim")
        self._values: dict[str, Any] = declare_all(self, PARAMS)
        v = self._values
        try:
            self._plant = self._make_plant(v)
            state = self._plant.reset(v["initial_x"], v["initial_y"], v["initial_yaw"],
                                      v["initial_speed"])
            lidar_rng, imu_rng = sensor_generators(v["seed"])
            self._lidar = LidarPoseSensor(
                LidarConfig(v["lidar_rate"], v["lidar_sigma_xy"], v["lidar_sigma_yaw"],
                            v["lidar_latency"]), lidar_rng)
            self._imu = ImuSensor(
                ImuConfig(v["imu_rate"], v["imu_gyro_bias"], v["imu_gyro_sigma"],
                          v["imu_accel_sigma"]), imu_rng)
            self._lockstep = bool(v["lockstep"])
            self._step_ns = seconds_to_ns(v["sim_step"])
            self._period_steps = self._lockstep_period_steps(v)
        except (ConfigError, ValueError) as exc:
            self.get_logger().fatal(str(exc))
            raise SetupError(str(exc)) from None

        self._step = v["sim_step"]
        self._publish_clock = v["publish_clock"]
        self._rtf = v["real_time_factor"] if self._publish_clock else 1.0
        if not self._publish_clock and v["real_time_factor"] != 1.0:
            self.get_logger().warning("real_time_factor is ignored without publish_clock: "
                                      "the simulation runs at wall-clock rate")
        self._max_catchup = v["max_catchup_steps"]
        self._gt_every = _every(v["ground_truth_rate"], self._step)
        self._diag_every = max(1, int(round(v["diagnostics_period"] / self._step)))
        self._latency_ns = seconds_to_ns(v["command_latency"])
        self._queued = self._lockstep or self._latency_ns > 0

        # simulation state
        self._state: PlantState = state       # last good plant state
        self._steps = 0                       # steps since start: sim time = steps * sim_step_ns
        self._failure = ""
        self._failure_time = math.nan
        self._command = Command(0.0, v["initial_speed"])
        self._command_stamp_ns: int | None = None  # stamp of the command in use (queued modes)
        self._queue: list[tuple[int, Command]] = []  # (stamp ns, command), increasing stamps
        self._commands_received = 0
        self._commands_invalid = 0
        self._commands_late = 0
        self._last_invalid = ""
        self._dropped = 0
        self._timeouts = 0
        self._invalid_at_report = 0
        self._dropped_at_report = 0
        self._timeouts_at_report = 0

        self._pub_clock = (self.create_publisher(ClockMsg, TOPIC_CLOCK, QOS_DEFAULT)
                           if self._publish_clock else None)
        self._pub_gt = self.create_publisher(Odometry, TOPIC_GROUND_TRUTH, QOS_DEFAULT)
        self._pub_lidar = self.create_publisher(PoseWithCovarianceStamped, TOPIC_LIDAR_POSE,
                                                QOS_DEFAULT)
        self._pub_imu = self.create_publisher(Imu, TOPIC_IMU, QOS_IMU)
        self._pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, QOS_DEFAULT)
        self._sub_cmd = self.create_subscription(JointState, TOPIC_COMMAND, self._on_command,
                                                 QOS_DEFAULT)

        # pacing: wall time at which `_anchor_steps` were done; stamps: sim ns + offset (0 with
        # publish_clock; else the node clock at the same moment as the anchor)
        self._wall = time.monotonic
        self._stamp_offset_ns = 0 if self._publish_clock else self.get_clock().now().nanoseconds
        self._anchor_wall = self._report_wall = self._wall()
        self._anchor_steps = 0
        self._report_steps = 0
        self._measured_rtf = math.nan
        # start gate and lockstep wait
        self._gate_open = not (self._lockstep or v["start_gate"])
        self._gate_since = self._wall()
        self._gate_reported = -math.inf
        self._awaited_ns: int | None = None    # lockstep: the command stamp waited for
        self._wait_since = 0.0
        self._last_resend = 0.0
        self._next_period_wall = 0.0           # lockstep: earliest start of the next period
        self._t0_messages: list[tuple[Any, Any]] = []  # (publisher, message) re-sent at the gate
        if self._gate_open:
            self._start_time()
        self._timer = None
        self._set_timer()
        handle_changes(self, PARAMS, self._check, self._apply)
        mode = ("lockstep" if self._lockstep else
                f"publishing /clock at {self._rtf:g} x real time" if self._publish_clock
                else "wall-clock rate, node-clock stamps")
        self.get_logger().info(
            f"plant {v['plant']} ({self._plant.vehicle.name}), step {self._step:g} s, {mode}"
            + (f" (at most {self._rtf:g} x real time, control period "
               f"{self._period_steps} steps)" if self._lockstep else "")
            + (f", command latency {v['command_latency']:g} s" if self._latency_ns else ""))

    # -- set-up --------------------------------------------------------------------------------

    @staticmethod
    def _make_plant(v: dict[str, Any]):
        if v["plant"] not in PLANTS:
            raise ValueError(f"plant = {v['plant']!r} is not one of {', '.join(PLANTS)}")
        vehicle = load_vehicle(config_file(v["vehicle_file"], DEFAULT_VEHICLE))
        actuators = ActuatorParams(v["steer_time_constant"], v["steer_dead_time"],
                                   v["speed_gain"], v["max_accel"], v["max_decel"])
        if v["plant"] == "st":
            return SingleTrackPlant(vehicle, actuators, mu=v["mu"])
        from vmpc_ros.sim.multibody import MultiBodyPlant  # slower import, only when used
        return MultiBodyPlant(vehicle, actuators, mu=v["mu"])

    @staticmethod
    def _lockstep_period_steps(v: dict[str, Any]) -> int:
        """Plant steps per control period; ValueError naming the parameters if unusable."""
        if v["lockstep"] and not v["publish_clock"]:
            raise ValueError("lockstep = true needs publish_clock = true (the simulation is the "
                             "graph's time source)")
        ratio = v["control_period"] / v["sim_step"]
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(f"control_period = {v['control_period']!r} s is not a whole number "
                             f"of sim_step = {v['sim_step']!r} s")
        return int(round(ratio))

    def _set_timer(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        if self._lockstep:
            # the timer only paces (upper bound) and times out: commands advance the loop. A
            # bound of a period under 2 ms never binds (a round trip through the graph takes
            # longer): then the timer only times out, at its coarsest, and costs no CPU
            bound = self._period_steps * self._step / self._rtf
            period = (MAX_LOCKSTEP_TIMER_PERIOD if bound < 2 * MIN_TIMER_PERIOD
                      else min(MAX_LOCKSTEP_TIMER_PERIOD, max(MIN_TIMER_PERIOD, 0.5 * bound)))
            callback = self._lockstep_poll
        else:
            period = max(MIN_TIMER_PERIOD, self._step / self._rtf)
            callback = self._tick
        # steady clock: the loop must run whatever use_sim_time says (it makes the time)
        self._timer = self.create_timer(period, callback,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _check(self, changes: dict[str, Any]) -> str | None:
        if "real_time_factor" in changes and not self._publish_clock:
            return "real_time_factor applies only with publish_clock: true"
        return None

    def _apply(self, changes: dict[str, Any]) -> None:
        self._values = {**self._values, **changes}
        self._max_catchup = self._values["max_catchup_steps"]
        if "real_time_factor" in changes:
            self._rtf = self._values["real_time_factor"]
            self._anchor_wall, self._anchor_steps = self._wall(), self._steps
            self._report_wall, self._report_steps = self._anchor_wall, self._steps
            self._next_period_wall = self._anchor_wall
            self._set_timer()

    # -- start gate ----------------------------------------------------------------------------

    def _gate_missing(self) -> list[str]:
        """What the start gate still waits for (empty: the graph is connected)."""
        missing = []
        if self._pub_clock is not None and self._pub_clock.get_subscription_count() == 0:
            missing.append("a /clock subscriber")
        if self._pub_imu.get_subscription_count() == 0:
            missing.append("an imu subscriber")
        if self._pub_lidar.get_subscription_count() == 0:
            missing.append("a lidar_pose subscriber")
        if self._sub_cmd.get_publisher_count() == 0:
            missing.append("a command publisher")
        need = self._values["start_ground_truth_subscribers"]
        have = self._pub_gt.get_subscription_count()
        if have < need:
            missing.append(f"{need} ground_truth subscribers (has {have})")
        return missing

    def _poll_gate(self, now: float) -> bool:
        """True once the gate is open (time started)."""
        missing = self._gate_missing()
        if missing and now - self._gate_since < self._values["start_timeout"]:
            if now - self._gate_reported >= GATE_REPORT_PERIOD:
                self._gate_reported = now
                self._publish_diagnostics(f"start gate: waiting for {', '.join(missing)}")
            return False
        if missing:
            self.get_logger().warning(
                f"start gate: still no {', '.join(missing)} after "
                f"{self._values['start_timeout']:g} s; starting anyway")
        self._gate_open = True
        self._start_time()
        return True

    def _start_time(self) -> None:
        """Publish t_0 and start the clock (free-running) or the first wait (lockstep)."""
        now = self._wall()
        self._anchor_wall = self._report_wall = self._next_period_wall = now
        if not self._publish_clock:
            self._stamp_offset_ns = self.get_clock().now().nanoseconds
        self._t0_messages = []
        self._publish_step(initial=True, keep=self._t0_messages)
        if self._lockstep:
            self._start_wait(now)

    # -- command -------------------------------------------------------------------------------

    def _on_command(self, msg: JointState) -> None:
        self._commands_received += 1
        try:
            command = command_from_msg(msg)
            if command.speed < 0.0:
                raise MessageError(f"command speed {command.speed} m/s is negative "
                                   "(the plant does not reverse)")
        except MessageError as exc:
            self._invalid(str(exc))
            return
        if not self._queued:
            self._command = command
            return
        stamp = stamp_ns(msg.header.stamp.sec, msg.header.stamp.nanosec)
        now_ns = self._steps * self._step_ns + self._stamp_offset_ns
        if stamp > now_ns + (0 if self._lockstep else FUTURE_TOLERANCE_NS):
            self._invalid(f"command stamped {(stamp - now_ns) * 1e-9:.3f} s after the "
                          "simulated time (another clock?)")
            return
        newest = self._queue[-1][0] if self._queue else self._command_stamp_ns
        if newest is not None and stamp == newest:
            return  # a re-send of the command already taken
        if (newest is not None and stamp < newest) or (self._lockstep and stamp < now_ns):
            self._commands_late += 1  # stale: a newer one is taken, or (lockstep) its step passed
            return
        self._queue.append((stamp, command))
        if self._lockstep and stamp == self._awaited_ns:
            self._awaited_ns = None
            self._lockstep_poll()

    def _invalid(self, reason: str) -> None:
        self._commands_invalid += 1
        self._last_invalid = reason

    def _take_due_command(self) -> None:
        """Queued modes: the newest command due at the current step is in use from now on."""
        due_before = self._steps * self._step_ns + self._stamp_offset_ns - self._latency_ns
        while self._queue and self._queue[0][0] <= due_before:
            self._command_stamp_ns, self._command = self._queue.pop(0)

    # -- loop ----------------------------------------------------------------------------------

    def _tick(self) -> None:
        now = self._wall()
        if not self._gate_open and not self._poll_gate(now):
            return
        target = int(math.floor((now - self._anchor_wall) * self._rtf / self._step + 1e-9))
        due = self._anchor_steps + target - self._steps
        if due <= 0:
            return
        if due > self._max_catchup:
            dropped = due - self._max_catchup
            self._dropped += dropped
            self._anchor_wall += dropped * self._step / self._rtf
            if not self._publish_clock:
                self._stamp_offset_ns += dropped * self._step_ns
            due = self._max_catchup
        for _ in range(due):
            self._advance()

    def _start_wait(self, now: float) -> None:
        """Lockstep: wait for the command stamped now (a failed plant has no one to wait for)."""
        self._awaited_ns = None if self._failure else self._steps * self._step_ns
        self._wait_since = self._last_resend = now

    def _lockstep_poll(self) -> None:
        """Lockstep: advance one control period once its command is in (or timed out) and the
        real-time bound allows; called by the command callback and by the timer."""
        now = self._wall()
        if not self._gate_open:
            self._poll_gate(now)
            return
        if self._awaited_ns is not None:
            first = self._steps == 0
            limit = self._values["start_timeout" if first else "step_timeout"]
            if now - self._wait_since < limit:
                if first and now - self._last_resend >= RESEND_PERIOD:
                    self._last_resend = now    # a first exchange lost to a late DDS match
                    for pub, msg in self._t0_messages:
                        pub.publish(msg)
                return
            self._timeouts += 1
            self._awaited_ns = None
            if first:
                self.get_logger().warning(
                    f"no command stamped 0 after {limit:g} s: starting with the initial command")
        # a failed plant waits for nobody: at most real time, not a flood of frozen states
        rtf = min(self._rtf, 1.0) if self._failure else self._rtf
        period_wall = self._period_steps * self._step / rtf
        if now < self._next_period_wall:
            return
        self._next_period_wall = max(self._next_period_wall + period_wall, now)
        for _ in range(self._period_steps):
            self._advance()
        self._start_wait(self._wall())

    def _advance(self) -> None:
        if self._queued:
            self._take_due_command()
        self._steps += 1
        sim_time = ns_to_seconds(self._steps * self._step_ns)  # as sensed_loop: exact ns, read once
        if not self._failure:
            c = self._command
            try:
                state = self._plant.advance(c.steer, c.speed, self._step)
                values = (state.x, state.y, state.yaw, state.speed, state.yaw_rate,
                          state.sideslip, state.steer)
                if not all(math.isfinite(x) for x in values):
                    raise FloatingPointError(f"plant state is not finite: {state}")
                self._state = dataclasses.replace(state, time=sim_time)
            except Exception as exc:  # noqa: BLE001 - any plant failure: report, freeze
                self._failure = f"{type(exc).__name__}: {exc}"
                self._failure_time = sim_time
                self.get_logger().error(
                    f"plant failed at t = {sim_time:.3f} s: {self._failure}; the simulation "
                    "is frozen (ground truth keeps its last state)")
                self._publish_diagnostics()
        self._publish_step()

    def _publish_step(self, initial: bool = False, keep: list | None = None) -> None:
        """Publish the state at the current step: /clock, ground truth, released lidar poses,
        the IMU sample (in this order); `keep` collects /clock and IMU (re-sent at the gate)."""
        sim_ns = self._steps * self._step_ns
        if self._pub_clock is not None:
            msg = ClockMsg(clock=ns_to_stamp(sim_ns))
            self._pub_clock.publish(msg)
            if keep is not None:
                keep.append((self._pub_clock, msg))
        stamp = ns_to_stamp(sim_ns + self._stamp_offset_ns)
        if self._steps % self._gt_every == 0:
            self._pub_gt.publish(self._ground_truth(stamp))
        if not self._failure:
            for m in self._lidar.update(self._state):
                self._pub_lidar.publish(self._lidar_msg(m))
            sample = self._imu.update(self._state)
            if sample is not None:
                msg = self._imu_msg(sample, stamp)
                self._pub_imu.publish(msg)
                if keep is not None:
                    keep.append((self._pub_imu, msg))
        if not initial and self._steps % self._diag_every == 0:
            self._publish_diagnostics()

    # -- messages ------------------------------------------------------------------------------

    def _stamp_of(self, t: float) -> Time:
        return ns_to_stamp(seconds_to_ns(t) + self._stamp_offset_ns)

    def _ground_truth(self, stamp: Time) -> Odometry:
        s = self._state
        msg = Odometry()
        msg.header.stamp = stamp
        msg.header.frame_id = MAP_FRAME
        msg.child_frame_id = BASE_FRAME
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(s.x), float(s.y)
        msg.pose.pose.orientation = yaw_to_quaternion(float(s.yaw))
        msg.twist.twist.linear.x, msg.twist.twist.linear.y = float(s.v_x), float(s.v_y)
        msg.twist.twist.angular.z = float(s.yaw_rate)
        return msg

    def _lidar_msg(self, m) -> PoseWithCovarianceStamped:
        msg = PoseWithCovarianceStamped()
        msg.header.stamp = self._stamp_of(m.stamp)
        msg.header.frame_id = MAP_FRAME
        msg.pose.pose.position.x, msg.pose.pose.position.y = m.x, m.y
        msg.pose.pose.orientation = yaw_to_quaternion(m.yaw)
        cov = [0.0] * 36
        cov[0] = cov[7] = m.sigma_xy ** 2
        cov[35] = m.sigma_yaw ** 2
        msg.pose.covariance = cov
        return msg

    def _imu_msg(self, sample, stamp: Time) -> Imu:
        msg = Imu()
        msg.header.stamp = stamp
        msg.header.frame_id = BASE_FRAME
        msg.orientation_covariance = [-1.0] + [0.0] * 8
        msg.angular_velocity.z = sample.yaw_rate
        g = sample.gyro_sigma ** 2
        msg.angular_velocity_covariance = [g, 0.0, 0.0, 0.0, g, 0.0, 0.0, 0.0, g]
        msg.linear_acceleration.x = sample.accel_x
        msg.linear_acceleration.y = sample.accel_y
        msg.linear_acceleration.z = GRAVITY
        a = sample.accel_sigma ** 2
        msg.linear_acceleration_covariance = [a, 0.0, 0.0, 0.0, a, 0.0, 0.0, 0.0, a]
        return msg

    def _publish_diagnostics(self, waiting: str = "") -> None:
        """The simulation's status; `waiting` = what the closed start gate waits for."""
        now = self._wall()
        if self._gate_open and now > self._report_wall and self._steps > self._report_steps:
            self._measured_rtf = ((self._steps - self._report_steps) * self._step
                                  / (now - self._report_wall))
        if self._gate_open:
            self._report_wall, self._report_steps = now, self._steps
        new_invalid = self._commands_invalid - self._invalid_at_report
        new_dropped = self._dropped - self._dropped_at_report
        new_timeouts = self._timeouts - self._timeouts_at_report
        self._invalid_at_report, self._dropped_at_report = self._commands_invalid, self._dropped
        self._timeouts_at_report = self._timeouts
        s, c = self._state, self._command
        status = DiagnosticStatus(name=f"{self.get_name()}: simulation",
                                  hardware_id="chassis_sim")
        if self._failure:
            status.level = DiagnosticStatus.ERROR
            status.message = (f"plant failed at t = {self._failure_time:.3f} s: "
                              f"{self._failure}")
        elif waiting or new_invalid or new_dropped or new_timeouts:
            status.level = DiagnosticStatus.WARN
            parts = [waiting] if waiting else []
            if new_invalid:
                parts.append(f"{new_invalid} invalid command(s) ignored: {self._last_invalid}")
            if new_dropped:
                parts.append(f"{new_dropped} step(s) dropped (cannot keep "
                             f"{self._rtf:g} x real time)")
            if new_timeouts:
                parts.append(f"{new_timeouts} control period(s) advanced without their command "
                             f"(step_timeout {self._values['step_timeout']:g} s)")
            status.message = "; ".join(parts)
        else:
            status.level = DiagnosticStatus.OK
            status.message = "running"
        values = {
            "mode": "lockstep" if self._lockstep else "free-running",
            "sim_time": f"{self._steps * self._step:.3f}",
            "real_time_factor": f"{self._measured_rtf:.3f}",
            "real_time_factor_target": f"{self._rtf:g}",
            "steps": str(self._steps),
            "dropped_steps": str(self._dropped),
            "step_timeouts": str(self._timeouts),
            "commands_received": str(self._commands_received),
            "commands_invalid": str(self._commands_invalid),
            "commands_late": str(self._commands_late),
            "last_invalid_command": self._last_invalid,
            "command_latency": f"{self._latency_ns * 1e-9:g}",
            "command_stamp": ("" if self._command_stamp_ns is None
                              else f"{self._command_stamp_ns * 1e-9:.3f}"),
            "steer_command": f"{c.steer:.6f}",
            "speed_command": f"{c.speed:.4f}",
            "plant": self._values["plant"],
            "plant_failed": "true" if self._failure else "false",
            "x": f"{s.x:.4f}", "y": f"{s.y:.4f}", "yaw": f"{s.yaw:.5f}",
            "speed": f"{s.speed:.4f}", "steer": f"{s.steer:.6f}",
        }
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = ns_to_stamp(self._steps * self._step_ns + self._stamp_offset_ns)
        self._pub_diag.publish(msg)


def main(args=None) -> int:
    return run(ChassisSim, args, (SetupError,), "chassis_sim")


if __name__ == "__main__":
    raise SystemExit(main())
