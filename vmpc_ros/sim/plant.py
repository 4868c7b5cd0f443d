"""Vehicle plant for closed-loop simulation: CommonRoad's single-track model plus actuators.

The vehicle body is `vehicle_dynamics_st` of commonroad-vehicle-models (Althoff and Würsching,
"CommonRoad: Vehicle Models", 2020): a nonlinear single-track model with the sideslip angle and
yaw rate as states, nonlinear kinematics, load transfer from longitudinal acceleration, and a
kinematic model below 0.1 m/s. Its states are [x, y, delta, v, psi, psi_dot, beta] (v is the
speed of the centre of mass, beta the sideslip angle: v_x = v cos beta, v_y = v sin beta).

Parameterization from a `VehicleParams` (Table 1 for the sedan): mass, yaw inertia, l_f, l_r and
CG height are taken directly. The library's tire model uses one normalized cornering stiffness
C_S for both axles, with axle force mu C_S F_z alpha; we set mu C_S = (2 C_f + 2 C_r) / (m g),
the mean normalized stiffness of the two axles (for Table 1: 11.47 /rad front and 11.56 /rad rear,
so the equivalent axle stiffnesses match the controller's model within 0.4 %). Friction mu = 1.
Everything else (steering and longitudinal limits' structure) comes from the library's vehicle 2
(BMW 320i); its steering limits are replaced by the vehicle's.

Actuators between controller and body: `vmpc_ros.sim.actuators` (steering lag, rate limit and
dead time; a proportional speed loop).

Integration: classical Runge-Kutta 4 with a fixed sub-step (2 ms by default).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
from vehiclemodels.vehicle_dynamics_st import vehicle_dynamics_st

from vmpc_ros.core.params import VehicleParams
from vmpc_ros.sim.actuators import ActuatorParams, Actuators

GRAVITY = 9.81  # m/s^2, the value vehicle_dynamics_st uses


@dataclass(frozen=True)
class PlantState:
    time: float
    x: float          # m, centre of mass in `map`
    y: float
    yaw: float        # rad
    speed: float      # m/s, |velocity| of the centre of mass
    yaw_rate: float   # rad/s
    sideslip: float   # rad, beta
    steer: float      # rad, actual front wheel angle

    @property
    def v_x(self) -> float:
        return self.speed * math.cos(self.sideslip)

    @property
    def v_y(self) -> float:
        return self.speed * math.sin(self.sideslip)


def _plain(node):
    """OmegaConf config -> nested SimpleNamespace (attribute access costs ~50x less)."""
    if hasattr(node, "items"):
        return SimpleNamespace(**{k: _plain(v) for k, v in node.items()})
    return node


def commonroad_parameters(vehicle: VehicleParams, mu: float = 1.0) -> SimpleNamespace:
    p = _plain(parameters_vehicle2())
    p.m = vehicle.mass
    p.I_z = vehicle.yaw_inertia
    p.a = vehicle.cg_to_front_axle
    p.b = vehicle.cg_to_rear_axle
    p.h_s = vehicle.cg_height
    c_s = 2.0 * (vehicle.cornering_stiffness_front + vehicle.cornering_stiffness_rear) / (
        vehicle.mass * GRAVITY * mu)
    p.tire.p_dy1 = mu
    p.tire.p_ky1 = -c_s * mu  # the model uses C_S = -p_ky1 / p_dy1
    p.steering.max = vehicle.max_steer_angle
    p.steering.min = -vehicle.max_steer_angle
    p.steering.v_max = vehicle.max_steer_rate
    p.steering.v_min = -vehicle.max_steer_rate
    p.longitudinal.v_switch = 1e9  # no engine power limit: the speed loop has its own limits
    return p


class SingleTrackPlant:
    def __init__(self, vehicle: VehicleParams, actuators: ActuatorParams = ActuatorParams(),
                 mu: float = 1.0, substep: float = 0.002):
        self.vehicle = vehicle
        self.actuators = Actuators(actuators, vehicle.max_steer_rate)
        self.params = commonroad_parameters(vehicle, mu)
        self.substep = substep
        self._x = np.zeros(7)
        self._time = 0.0

    def reset(self, x: float, y: float, yaw: float, speed: float, steer: float = 0.0) -> PlantState:
        self._x = np.array([x, y, steer, speed, yaw, 0.0, 0.0])
        self._time = 0.0
        self.actuators.reset(steer)
        return self.state

    @property
    def state(self) -> PlantState:
        x = self._x
        return PlantState(self._time, x[0], x[1], x[4], x[3], x[5], x[6], x[2])

    def advance(self, steer_command: float, speed_command: float, duration: float) -> PlantState:
        """Apply the commands for `duration` seconds (a whole number of sub-steps)."""
        self.actuators.command(steer_command, self._time)
        n = max(1, int(round(duration / self.substep)))
        h = duration / n
        p = self.params
        for _ in range(n):
            x = self._x
            u = self.actuators.inputs(self._time, x[2], x[3], speed_command)
            k1 = np.array(vehicle_dynamics_st(x, u, p))
            k2 = np.array(vehicle_dynamics_st(x + 0.5 * h * k1, u, p))
            k3 = np.array(vehicle_dynamics_st(x + 0.5 * h * k2, u, p))
            k4 = np.array(vehicle_dynamics_st(x + h * k3, u, p))
            self._x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            self._time += h
        return self.state
