"""DRAFT"""
from __future__ import annotations

import math
from types import SimpleNamespace

from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
from vehiclemodels.utils.tire_model import formula_longitudinal
from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

from vmpc_ros.core.params import VehicleParams
from vmpc_ros.sim.actuators import ActuatorParams, Actuators
from vmpc_ros.sim.plant import PlantState, _plain

GRAVITY = 9.81
REFERENCE = _plain(parameters_vehicle2())


def static_tire_loads(p):
    L = p.a + p.b
    f = 0.5 * (p.m_s * GRAVITY * p.b / L + p.m_uf * GRAVITY)
    r = 0.5 * (p.m_s * GRAVITY * p.a / L + p.m_ur * GRAVITY)
    return f, r


def multibody_parameters(vehicle: VehicleParams, mu: float = 1.0, scale_suspension=True):
    ref = REFERENCE
    p = _plain(parameters_vehicle2())
    k = vehicle.mass / ref.m
    p.m = vehicle.mass
    p.m_s = ref.m_s * k
    p.m_uf = ref.m_uf * k
    p.m_ur = ref.m_ur * k
    p.I_z = vehicle.yaw_inertia
    p.a = vehicle.cg_to_front_axle
    p.b = vehicle.cg_to_rear_axle
    p.T_f = vehicle.track_width_front
    p.T_r = vehicle.track_width_rear
    p.h_cg = vehicle.cg_height
    p.h_s = (vehicle.mass * vehicle.cg_height - (p.m_uf + p.m_ur) * ref.R_w) / p.m_s
    if scale_suspension:
        kf = k * (p.T_f / ref.T_f) ** 2
        kr = k * (p.T_r / ref.T_r) ** 2
        kl = k * ((p.a + p.b) / (ref.a + ref.b)) ** 2
        for name in ("K_sf", "K_sdf", "K_sr", "K_sdr", "K_ras", "K_rad", "K_zt"):
            setattr(p, name, getattr(ref, name) * k)
        p.K_lt = ref.K_lt / k
        p.K_tsf = ref.K_tsf * kf
        p.K_tsr = ref.K_tsr * kr
        p.I_Phi_s = ref.I_Phi_s * 0.5 * (kf + kr)
        p.I_y_s = ref.I_y_s * kl
        p.I_uf = ref.I_uf * kf
        p.I_ur = ref.I_ur * kr
    fzf, fzr = static_tire_loads(p)
    c_sum = vehicle.cornering_stiffness_front + vehicle.cornering_stiffness_rear
    p.tire.p_ky1 = -c_sum / (fzf + fzr)
    p.tire.p_dx1 = ref.tire.p_dx1 * mu / ref.tire.p_dy1
    p.tire.p_dy1 = mu
    p.steering.max = vehicle.max_steer_angle
    p.steering.min = -vehicle.max_steer_angle
    p.steering.v_max = vehicle.max_steer_rate
    p.steering.v_min = -vehicle.max_steer_rate
    p.longitudinal.v_switch = 1e9
    return p


def free_rolling_slip(p, f_z):
    lo, hi = -0.05, 0.05
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if formula_longitudinal(mid, 0.0, f_z, p.tire) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def equilibrium_state(p, x, y, yaw, speed, steer):
    fzf, fzr = static_tire_loads(p)
    zf = fzf / p.K_zt
    zr = fzr / p.K_zt
    L = p.a + p.b
    pitch = (zr - zf) / L
    zs = zf + p.a * pitch
    wf = speed * (1.0 - free_rolling_slip(p, fzf)) / p.R_w
    wr = speed * (1.0 - free_rolling_slip(p, fzr)) / p.R_w
    return [x, y, steer, speed, yaw, 0.0,
            0.0, 0.0, pitch, 0.0, 0.0, zs, 0.0,
            0.0, 0.0, 0.0, zf, 0.0,
            0.0, 0.0, 0.0, zr, 0.0,
            wf, wf, wr, wr, 0.0, 0.0]


class MultiBodyPlant:
    def __init__(self, vehicle, actuators=ActuatorParams(), mu=1.0, substep=0.001, **kw):
        self.vehicle = vehicle
        self.actuators = Actuators(actuators, vehicle.max_steer_rate)
        self.params = multibody_parameters(vehicle, mu, **kw)
        self.substep = substep
        self._x = [0.0] * 29
        self._time = 0.0

    def reset(self, x, y, yaw, speed, steer=0.0):
        self._x = equilibrium_state(self.params, x, y, yaw, speed, steer)
        self._time = 0.0
        self.actuators.reset(steer)
        return self.state

    @property
    def state(self):
        x = self._x
        return PlantState(self._time, x[0], x[1], x[4], math.hypot(x[3], x[10]), x[5],
                          math.atan2(x[10], x[3]), x[2])

    def advance(self, steer_command, speed_command, duration):
        self.actuators.command(steer_command, self._time)
        fz = max(static_tire_loads(self.params)) * 1.5
        hmax = 2.785 * self.params.I_y_w * max(abs(self._x[3]), 0.1) / (self.params.R_w**2 * self.params.tire.p_kx1 * fz)
        hh = min(self.substep, hmax)
        n = max(1, int(math.ceil(duration / hh - 1e-9)))
        h = duration / n
        h2 = 0.5 * h
        h6 = h / 6.0
        p = self.params
        f = vehicle_dynamics_mb
        t = self._time
        x = self._x
        for _ in range(n):
            u = self.actuators.inputs(t, x[2], math.hypot(x[3], x[10]), speed_command)
            k1 = f(x, u, p)
            k2 = f([a + h2 * b for a, b in zip(x, k1)], u, p)
            k3 = f([a + h2 * b for a, b in zip(x, k2)], u, p)
            k4 = f([a + h * b for a, b in zip(x, k3)], u, p)
            x = [a + h6 * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
            t += h
        self._x = x
        self._time = t
        return self.state
