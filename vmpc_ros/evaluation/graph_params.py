"""The in-process sensed loop set up from the ROS graph's parameter files (pure, no rclpy).

`graph_setup(chassis_sim_file, localization_bridge_file, vmpc_controller_file)` reads the three
nodes' params files (`/**:`, `<node>:` or `/<node>:` sections with `ros__parameters`, merged in
file order, then `overrides`) and gives what `vmpc_ros.sim.sensed_loop.run_sensed_loop` needs
to run the same vehicle, sensors, localization and controller tick as the lockstep graph:
- chassis_sim: plant (`st` / `mb`), vehicle_file, mu, the actuator parameters, the initial state,
  sim_step, command_latency, the lidar and IMU parameters and the seed (a key a file leaves out
  takes the node's default, CHASSIS_SIM_DEFAULTS);
- localization_bridge: the filter and gating parameters (`Localizer`), use_pose_covariance
  (defaults LOCALIZATION_DEFAULTS);
- vmpc_controller: `loop_from_parameters` (structural, tuning and loop settings).
`run_like_graph(setup, path, speed_profile)` then runs one drive; the path and its profile are
the path_server's (`nodes.path_server.load_road` gives them from its parameters).
Unknown keys are ignored (other parameters of the nodes, e.g. use_sim_time or the rates of
publications); a bad value raises ValueError naming the file, key and value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from vmpc_ros.core.params import config_file, load_vehicle
from vmpc_ros.core.path import ReferencePath
from vmpc_ros.estimation.localizer import Localizer, filter_config, gating_config
from vmpc_ros.loop.command_loop import CommandLoop, loop_from_parameters
from vmpc_ros.loop.params_file import read_ros_parameters
from vmpc_ros.sim.actuators import ActuatorParams
from vmpc_ros.sim.closed_loop import Trace
from vmpc_ros.sim.sensed_loop import Sensing, run_sensed_loop
from vmpc_ros.sim.sensors import ImuConfig, LidarConfig

# the nodes' own defaults (test_sensed_loop.py checks them against the nodes' PARAMS)
CHASSIS_SIM_DEFAULTS: dict[str, Any] = {
    "plant": "st", "vehicle_file": "vehicle_sedan.yaml", "mu": 1.0,
    "steer_time_constant": 0.05, "steer_dead_time": 0.0, "speed_gain": 1.0, "max_accel": 3.0,
    "max_decel": 6.0, "initial_x": 0.0, "initial_y": 0.0, "initial_yaw": 0.0,
    "initial_speed": 15.0 / 3.6, "sim_step": 0.01, "command_latency": 0.0,
    "lidar_rate": 10.0, "lidar_sigma_xy": 0.02, "lidar_sigma_yaw": 0.005, "lidar_latency": 0.05,
    "imu_rate": 100.0, "imu_gyro_bias": 0.001, "imu_gyro_sigma": 0.005, "imu_accel_sigma": 0.05,
    "seed": 0,
}
LOCALIZATION_DEFAULTS: dict[str, Any] = {
    "history_window": 1.0, "pose_gate_chi2": 16.27, "reinit_after_rejections": 5,
    "use_pose_covariance": True, "pose_position_std": 0.05, "pose_yaw_std": 0.01,
    "gyro_noise_density": 0.001, "gyro_bias_random_walk": 1e-4, "accel_noise_density": 0.01,
    "yaw_acceleration_density": 0.5, "initial_velocity_std": 15.0, "initial_yaw_rate_std": 1.0,
    "initial_gyro_bias_std": 0.02, "pose_warn_after": 0.5, "pose_lost_after": 2.0,
    "imu_timeout": 0.2, "min_imu_rate": 50.0, "max_velocity_std": 0.5,
}


@dataclass(frozen=True)
class GraphSetup:
    chassis_sim: Mapping[str, Any]          # merged values (defaults, file, overrides)
    localization_bridge: Mapping[str, Any]
    vmpc_controller: Mapping[str, Any]
    sensing: Sensing
    actuators: ActuatorParams

    def make_plant(self):
        vehicle = load_vehicle(config_file(str(self.chassis_sim["vehicle_file"]),
                                           "vehicle_sedan.yaml"))
        mu = float(self.chassis_sim["mu"])
        if self.chassis_sim["plant"] == "mb":
            from vmpc_ros.sim.multibody import MultiBodyPlant
            return MultiBodyPlant(vehicle, self.actuators, mu=mu)
        from vmpc_ros.sim.plant import SingleTrackPlant
        return SingleTrackPlant(vehicle, self.actuators, mu=mu)

    def make_localizer(self) -> Localizer:
        v = self.localization_bridge
        return Localizer(filter_config(v), gating_config(v))

    def make_loop(self) -> CommandLoop:
        return loop_from_parameters(self.vmpc_controller)


def _number(values: Mapping[str, Any], key: str, where: str) -> float:
    v = values[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: {key} = {v!r} is not a finite number")
    return float(v)


def graph_setup(chassis_sim_file: str | Path, localization_bridge_file: str | Path,
                vmpc_controller_file: str | Path,
                overrides: Mapping[str, Mapping[str, Any]] | None = None) -> GraphSetup:
    """The three nodes' parameters (module docstring); `overrides` maps a node name
    (chassis_sim, localization_bridge, vmpc_controller) to values set on top of its file,
    as `-p name:=value` does."""
    overrides = overrides or {}
    cs = {**CHASSIS_SIM_DEFAULTS, **read_ros_parameters(chassis_sim_file, "chassis_sim"),
          **overrides.get("chassis_sim", {})}
    lb = {**LOCALIZATION_DEFAULTS,
          **read_ros_parameters(localization_bridge_file, "localization_bridge"),
          **overrides.get("localization_bridge", {})}
    vc = {**read_ros_parameters(vmpc_controller_file, "vmpc_controller"),
          **overrides.get("vmpc_controller", {})}
    where = str(chassis_sim_file)
    try:
        if cs["plant"] not in ("st", "mb"):
            raise ValueError(f"plant = {cs['plant']!r} is not st or mb")
        n = {k: _number(cs, k, where) for k in CHASSIS_SIM_DEFAULTS
             if k not in ("plant", "vehicle_file")}
        sensing = Sensing(
            sim_step=n["sim_step"], command_latency=n["command_latency"],
            lidar=LidarConfig(n["lidar_rate"], n["lidar_sigma_xy"], n["lidar_sigma_yaw"],
                              n["lidar_latency"]),
            imu=ImuConfig(n["imu_rate"], n["imu_gyro_bias"], n["imu_gyro_sigma"],
                          n["imu_accel_sigma"]),
            seed=int(n["seed"]), use_pose_covariance=bool(lb["use_pose_covariance"]))
        actuators = ActuatorParams(n["steer_time_constant"], n["steer_dead_time"],
                                   n["speed_gain"], n["max_accel"], n["max_decel"])
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    try:
        filter_config(lb)
    except ValueError as exc:
        raise ValueError(f"{localization_bridge_file}: {exc}") from None
    return GraphSetup(cs, lb, vc, sensing, actuators)


def run_like_graph(setup: GraphSetup, path: ReferencePath, speed_profile: np.ndarray, *,
                   max_time: float | None = None,
                   progress: Callable[[float], None] | None = None) -> Trace:
    """One drive of the in-process loop with the graph's parameters: the plant starts at
    chassis_sim's initial state, the controller gets `path` and `speed_profile` (m/s per
    point) as from path_server. Fresh plant, localizer and loop each call."""
    cs = setup.chassis_sim
    return run_sensed_loop(
        setup.make_loop(), setup.make_localizer(), setup.make_plant(), path, speed_profile,
        sensing=setup.sensing,
        initial_pose=(float(cs["initial_x"]), float(cs["initial_y"]), float(cs["initial_yaw"])),
        initial_speed=float(cs["initial_speed"]), max_time=max_time, progress=progress)
