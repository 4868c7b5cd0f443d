"""Vehicle plant for closed-loop simulation: CommonRoad's multi-body model plus actuators.

The vehicle body is `vehicle_dynamics_mb` of commonroad-vehicle-models 3.0.2 (Althoff and
Würsching, "CommonRoad: Vehicle Models", 2020, Sec. 6, after the DOT/VDANL model): a sprung mass
(yaw, roll, pitch, heave, lateral), front and rear unsprung masses (roll, lateral, heave) joined
to it by lateral compliances, four wheel spins, suspension springs/dampers with camber change,
vertical tire springs (so load transfer comes out of the model), and Pacejka's Magic Formula for
the tire forces with combined slip. 29 states; those read by `PlantState` (verified in
vehicle_dynamics_mb.py and init_mb.py, 0-based):

    x[0], x[1]  position of the sprung mass CG in the global frame      -> x, y
    x[2]        front wheel steering angle                              -> steer
    x[3]        longitudinal velocity v_x of the sprung mass CG (body)  \\ speed = hypot(v_x, v_y)
    x[10]       lateral velocity v_y of the sprung mass CG (body)       / sideslip = atan2(v_y, v_x)
    x[4], x[5]  yaw angle and yaw rate                                  -> yaw, yaw_rate

(the library's own sideslip is atan(x[10] / x[3]) and its position rates are hypot(x[3], x[10])
in the direction yaw + beta, so these are the CG velocity components.) Inputs: steering-angle
velocity and longitudinal acceleration, from the shared `vmpc_ros.sim.actuators` (steering lag,
rate limit and dead time; proportional speed loop); the acceleration becomes engine torque
m R_w a on the rear wheels or brake torque split 66/34 front/rear (vehicle 2's T_se, T_sb).

Frames: the planar equations are REP-103's (x forward, y left, yaw counter-clockwise; positive
steer turns left, tested). Internally the library is written in SAE axes (z down): its "left"
wheels (u_w_lf = v_x + T_f r / 2, ...) are the vehicle's right wheels in REP-103 and its roll
angle is positive right side up. Nothing of that reaches `PlantState`.

Parameters (sedan = config/vehicle_sedan.yaml, the paper's Table 1; ref = the library's vehicle 2,
BMW 320i, parameters_vehicle2.yaml; k_m = m / m_ref = 1903 / 1093.3 = 1.7406):

    parameter               sedan value          source / rule
    m                       1903 kg              Table 1
    m_s, m_uf, m_ur         1680.9, 111.0,       m in ref's proportions (88.33 %, 5.835 %, 5.835 %)
                            111.0 kg
    I_z                     4175 kg m^2          Table 1 (the library's yaw equation is the whole
                                                 vehicle's: unsprung masses have no yaw freedom)
    a, b                    1.232, 1.468 m       Table 1 l_f, l_r (library: from the sprung CG)
    T_f, T_r                1.600, 1.600 m       Table 1 track widths
    h_cg                    0.460 m              Table 1 (not used by the model equations)
    h_s                     0.4753 m             (m h_cg - (m_uf + m_ur) R_w) / m_s: unsprung
                                                 masses at wheel-centre height R_w (ref's own
                                                 h_cg 0.5749 m is 7 mm below what this rule gives
                                                 for ref, 0.5823 m)
    steering max, v_max     0.5236 rad, 0.6 rad/s  vehicle (config), as SingleTrackPlant
    K_sf, K_sr              42563, 34178 N/m     ref x k_m (ride frequency of ref, 1.5 Hz front)
    K_sdf, K_sdr            3109, 2870 N s/m     ref x k_m (damping ratio of ref)
    K_zt                    275528 N/m           ref x k_m (ref's static tire deflection, 18 mm)
    K_ras, K_rad            304932 N/m,          ref x k_m (lateral compliance of the unsprung-
                            17782 N s/m          to-sprung joint, same frequency as ref)
    K_lt                    9.44e-6 m/N          ref / k_m
    K_tsf, K_tsr            -16020, -6332 N m/rad  ref x k_m (T / T_ref)^2
    I_Phi_s                 488.3 kg m^2         ref x k_m (T_f^2 + T_r^2) / (T_f,ref^2 + T_r,ref^2)
    I_y_s                   2987.4 kg m^2        ref x k_m (L / L_ref)^2
    I_uf, I_ur              71.06, 71.06 kg m^2  ref x k_m (T / T_ref)^2
    R_w, I_y_w              0.344 m, 1.7 kg m^2  ref (wheel radius, wheel spin inertia)
    D_f, D_r, E_f, E_r      -0.394, -0.906 rad/m, 0, 0   ref (camber per suspension travel)
    h_raf, h_rar, I_xz_s    0, 0, 0              ref (roll axis at the ground)
    T_sb, T_se              0.66, 0              ref (brake split, rear-wheel drive)
    tire (Magic Formula)    parameters_tire.yaml ref, except p_ky1, p_dy1, p_dx1, p_hy1,
                                                 p_vy1, r_vy1:
    p_ky1                   -11.5115             (2 C_f + 2 C_r) / (2 F_z,f + 2 F_z,r), see below
    p_dy1, p_dx1            mu, 1.1192 mu        peak friction mu, as SingleTrackPlant's mu;
                                                 p_dx1 keeps ref's ratio 1.1739 / 1.0489
    p_hy1, p_vy1, r_vy1     0, 0, 0              ref 0.0026747, 0.037318, -0.027825; see
                                                 "constant lateral offsets"
    longitudinal v_switch   1e9 m/s              no engine power limit (the speed loop has its own)

With k_m scaling the suspension keeps vehicle 2's ride, roll and wheel-hop frequencies and damping
ratios on the heavier sedan (unscaled, the sedan would roll 9.6 deg/g on the BMW's springs; scaled
5.9 deg/g by the suspension alone, about 4.8 deg/g measured at 1.66 m/s^2).

Cornering stiffness: the library's tire has one parameter set for all four tires and simplifies
K_y = p_ky1 F_z (tire_model.py), so dF_y/dalpha at alpha = gamma = 0 is -p_ky1 F_z per tire and
the front/rear ratio is fixed by the static loads. Static tire loads (init_mb.py: sprung mass
split by a, b; unsprung masses on their axles): F_z,f = 5027.4 N, F_z,r = 4306.8 N per tire, a
front share of 53.86 % (the whole car's centre of mass lies 13.8 mm behind the sprung CG that a,
b are measured from), while the yaw equation balances the tire forces about the sprung CG, which
asks the front axle for l_r / L = 54.37 % of the lateral force.
p_ky1 matches the sum of the axle stiffnesses of Table 1 exactly; per tire the plant has
C_f = 57873 N/rad (Table 1 58228, -0.61 %) and C_r = 49578 N/rad (Table 1 49223, +0.72 %).
Consequences: the linear understeer gradient is K_v = 1.82e-4 s^2/m instead of Table 1's
6.42e-5 s^2/m (Rajamani eq. 3.12's K_v); camber thrust from body roll (D_f, D_r with p_hy3,
p_vy3) adds lateral force on both axles, so at 0.005 rad steer and 10/20/30 m/s the measured
steady-state yaw rate is +0.3/+1.0/+1.8 % off the Table 1 linear single-track value and the
effective axle cornering stiffness (axle force / slip angle) +3.8/+3.6/+2.7 % (front) and
+3.0/+2.8/+2.1 % (rear) off Table 1 (test_multibody.py). The tire has no load sensitivity
(F_y(alpha) is proportional to F_z), so lateral load transfer does not reduce axle grip.

Constant lateral offsets: the library applies one (measured, asymmetric) tire to all four
wheels, so offsets that a mirrored left/right pair would cancel act on the whole car. Removed
(set to 0, a left/right symmetric tire; the camber-proportional terms p_hy3, p_vy3, p_dy3, r_vy3
stay):
- p_hy1, p_vy1 (ref 0.0026747, 0.037318), which the library switches with sign(gamma): the force
  jumps by 0.0066 F_z per tire (33 N) as the camber crosses zero. With them, the yaw rate
  chattered at 1e-5..1e-4 rad/s on the straight (gamma zero up to rounding), and in gentle
  cornering the offset acted as a dead band: effective cornering stiffness -25 % at
  a_y = 0.18 m/s^2 (10 m/s, 0.005 rad).
- r_vy1 (ref -0.027825), the lateral force from longitudinal slip at alpha = gamma = 0: at the
  free-rolling slip (below) it pushes every tire the same way (2.8 N front, 1.6 N rear), and the
  car curved at 5.8e-6 1/m on the straight (5 cm off the line after 5 s at 100 km/h).
Without them straight driving is exactly straight (y ~ 1e-17 m after 5 s).

Initial state (`reset`): straight driving at static equilibrium, unlike init_mb (whose sprung
mass heave/pitch are 17 mm and 1.0 mrad off and whose wheels spin at v / R_w, not at the
free-rolling slip of -0.10 % / -0.07 % that these tire coefficients give): tire deflections
F_z / K_zt, sprung heave and pitch with zero suspension deflection, wheel speeds at zero F_x.

Integration: classical Runge-Kutta 4 with a fixed sub-step (1 ms by default), inputs held over a
sub-step (as in SingleTrackPlant), so the actuator path is first order in h (4 s of a 0.5 Hz,
0.01 rad steer at 100 km/h: 0.4 mm lateral difference between 1 ms and 0.2 ms). The stiffest
mode is the wheel spin, eigenvalue -R_w^2 K_x / (I_y_w v_x) with K_x = p_kx1 F_z; RK4 is stable
for h |lambda| < 2.785, i.e. at 1 ms for v_x above 2.8 m/s, in general for h below 0.36 ms per
m/s of v_x (measured with fixed steps: 1 ms stable at 3.0 m/s, chatters at 2.5 m/s; 2 ms stable
at 6, not 5.5 m/s; 4 ms stable at 12, not 11 m/s; at 100 km/h 5 ms is stable and 10 ms chatters;
the chatter is a bounded wheel-speed oscillation or a wrong orbit, wheels 7-11 % too fast at
1 m/s, not a blow-up).
`stable_substep` therefore shortens the step at low speed (with 1.5 x the largest static tire load
for load transfer): the bound is 0.24 ms per m/s of v_x, so `substep` = 1 ms holds down to
4.2 m/s and 15 km/h runs 21 sub-steps of 0.95 ms per 20 ms; the plant runs about 4.7 / 2.4 / 1.2 x
faster than real time at 2 / 1 / 0.5 m/s. Valid from 0.25 m/s up (at 1 m/s the yaw rate is the
kinematic v delta / L within 0.01 % and the wheels roll with their hubs, tested; at 0.2 m/s
within 0.04 %): below 0.1 m/s the library switches to a kinematic model whose wheel states keep
integrating, and at v_x <= 0 the slip ratio divides by zero, so stopping, starting from rest and
reversing are not supported. `reset` needs speed >= MIN_SPEED = 0.5 m/s, `advance` raises
ValueError once v_x < 0.25 m/s.
Cost: the derivative is `vmpc_ros.sim.multibody_rhs.make_rhs(p)`, the library's
`vehicle_dynamics_mb` with its parameters bound once (bit for bit the same results, about 1.3 x
faster); `python -m vmpc_ros.sim.multibody` measures the plant's real-time factor.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

from vehiclemodels.parameters_vehicle2 import parameters_vehicle2
from vehiclemodels.utils.tire_model import formula_longitudinal

from vmpc_ros.core.params import VehicleParams
from vmpc_ros.sim.actuators import ActuatorParams, Actuators
from vmpc_ros.sim.multibody_rhs import make_rhs
from vmpc_ros.sim.plant import PlantState, _plain

GRAVITY = 9.81             # m/s^2, the value vehicle_dynamics_mb uses
NUM_STATES = 29
MIN_SPEED = 0.5            # m/s, lowest start speed (`reset`); `advance` raises below half of it
RK4_STABILITY = 2.785      # |h lambda| bound of classical RK4 on the negative real axis
LOAD_MARGIN = 1.5          # largest / largest static tire load, for the step bound
REFERENCE = _plain(parameters_vehicle2())  # vehicle 2 (BMW 320i), read-only


def static_tire_loads(p: SimpleNamespace) -> tuple[float, float]:
    """Static vertical load of one front and one rear tire, N (as init_mb.py)."""
    wheelbase = p.a + p.b
    front = 0.5 * (p.m_s * GRAVITY * p.b / wheelbase + p.m_uf * GRAVITY)
    rear = 0.5 * (p.m_s * GRAVITY * p.a / wheelbase + p.m_ur * GRAVITY)
    return front, rear


def cornering_stiffness(p: SimpleNamespace) -> tuple[float, float]:
    """Linear-range cornering stiffness of one front and one rear tire at the static loads, N/rad.

    The library's K_y = p_ky1 F_z (tire_model.formula_lateral) is dF_y/dalpha at alpha = gamma = 0.
    """
    front, rear = static_tire_loads(p)
    return -p.tire.p_ky1 * front, -p.tire.p_ky1 * rear


def multibody_parameters(vehicle: VehicleParams, mu: float = 1.0) -> SimpleNamespace:
    """Vehicle 2's multi-body parameters adapted to `vehicle` (table in the module docstring)."""
    if not mu > 0.0:
        raise ValueError(f"mu = {mu!r} must be > 0")
    ref = REFERENCE
    p = _plain(parameters_vehicle2())
    k_m = vehicle.mass / ref.m
    parts = vehicle.mass / (ref.m_s + ref.m_uf + ref.m_ur)  # ref's parts sum to m - 6e-5 kg
    p.m = vehicle.mass
    p.m_s = ref.m_s * parts
    p.m_uf = ref.m_uf * parts
    p.m_ur = ref.m_ur * parts
    p.I_z = vehicle.yaw_inertia
    p.a = vehicle.cg_to_front_axle
    p.b = vehicle.cg_to_rear_axle
    p.T_f = vehicle.track_width_front
    p.T_r = vehicle.track_width_rear
    p.h_cg = vehicle.cg_height
    p.h_s = (vehicle.mass * vehicle.cg_height - (p.m_uf + p.m_ur) * ref.R_w) / p.m_s
    if p.h_s <= ref.R_w:
        raise ValueError(f"{vehicle.name}: cg_height = {vehicle.cg_height} m puts the sprung mass "
                         f"at {p.h_s:.3f} m, not above the wheel centres ({ref.R_w} m)")
    k_front = k_m * (p.T_f / ref.T_f) ** 2
    k_rear = k_m * (p.T_r / ref.T_r) ** 2
    for name in ("K_sf", "K_sdf", "K_sr", "K_sdr", "K_zt", "K_ras", "K_rad"):
        setattr(p, name, getattr(ref, name) * k_m)
    p.K_lt = ref.K_lt / k_m
    p.K_tsf = ref.K_tsf * k_front
    p.K_tsr = ref.K_tsr * k_rear
    p.I_Phi_s = ref.I_Phi_s * k_m * (p.T_f**2 + p.T_r**2) / (ref.T_f**2 + ref.T_r**2)
    p.I_y_s = ref.I_y_s * k_m * ((p.a + p.b) / (ref.a + ref.b)) ** 2
    p.I_uf = ref.I_uf * k_front
    p.I_ur = ref.I_ur * k_rear
    front, rear = static_tire_loads(p)
    p.tire.p_ky1 = -(vehicle.cornering_stiffness_front + vehicle.cornering_stiffness_rear) / (
        front + rear)
    p.tire.p_dy1 = mu
    p.tire.p_dx1 = ref.tire.p_dx1 / ref.tire.p_dy1 * mu
    p.tire.p_hy1 = 0.0
    p.tire.p_vy1 = 0.0
    p.tire.r_vy1 = 0.0
    p.steering.max = vehicle.max_steer_angle
    p.steering.min = -vehicle.max_steer_angle
    p.steering.v_max = vehicle.max_steer_rate
    p.steering.v_min = -vehicle.max_steer_rate
    p.longitudinal.v_switch = 1e9
    return p


def free_rolling_slip(p: SimpleNamespace, f_z: float) -> float:
    """Longitudinal slip s (library convention, 1 - R_w omega / u) at which F_x = 0, gamma = 0."""
    low, high = -0.05, 0.05  # F_x(s) falls monotonically through zero in between
    for _ in range(60):
        mid = 0.5 * (low + high)
        if formula_longitudinal(mid, 0.0, f_z, p.tire) > 0.0:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def equilibrium_state(p: SimpleNamespace, x: float, y: float, yaw: float, speed: float,
                      steer: float = 0.0) -> list[float]:
    """29 states of straight driving at `speed` in static equilibrium (roll 0, no yaw rate)."""
    front, rear = static_tire_loads(p)
    z_front, z_rear = front / p.K_zt, rear / p.K_zt   # tire deflections (z is down)
    pitch = (z_rear - z_front) / (p.a + p.b)           # zero suspension deflection front and rear
    z_sprung = z_front + p.a * pitch
    w_front = speed * (1.0 - free_rolling_slip(p, front)) / p.R_w
    w_rear = speed * (1.0 - free_rolling_slip(p, rear)) / p.R_w
    return [x, y, steer, speed, yaw, 0.0,
            0.0, 0.0, pitch, 0.0, 0.0, z_sprung, 0.0,
            0.0, 0.0, 0.0, z_front, 0.0,
            0.0, 0.0, 0.0, z_rear, 0.0,
            w_front, w_front, w_rear, w_rear,
            0.0, 0.0]


def stable_substep(p: SimpleNamespace, v_x: float) -> float:
    """Largest RK4 step (s) that keeps the wheel-spin mode stable at longitudinal speed v_x.

    Wheel spin: I_y_w omega' = -R_w F_x, F_x = K_x (R_w omega / v_x - 1) near free rolling, so
    lambda = -R_w^2 K_x / (I_y_w v_x) with K_x = p_kx1 F_z (tire_model.formula_longitudinal).
    """
    k_x = p.tire.p_kx1 * LOAD_MARGIN * max(static_tire_loads(p))
    return RK4_STABILITY * p.I_y_w * abs(v_x) / (p.R_w**2 * k_x)


class MultiBodyPlant:
    """Multi-body vehicle with actuators; the interface of `SingleTrackPlant`."""

    def __init__(self, vehicle: VehicleParams, actuators: ActuatorParams = ActuatorParams(),
                 mu: float = 1.0, substep: float = 0.001):
        if not substep > 0.0:
            raise ValueError(f"substep = {substep!r} s must be > 0")
        self.vehicle = vehicle
        self.actuators = Actuators(actuators, vehicle.max_steer_rate)
        self.params = multibody_parameters(vehicle, mu)
        self._rhs = make_rhs(self.params)
        self.substep = substep
        self._x = equilibrium_state(self.params, 0.0, 0.0, 0.0, MIN_SPEED)
        self._time = 0.0

    def reset(self, x: float, y: float, yaw: float, speed: float, steer: float = 0.0) -> PlantState:
        if not speed >= MIN_SPEED:
            raise ValueError(f"speed = {speed!r} m/s is below the multi-body plant's "
                             f"{MIN_SPEED} m/s (no standstill or reversing)")
        self._x = equilibrium_state(self.params, x, y, yaw, speed, steer)
        self._time = 0.0
        self.actuators.reset(steer)
        return self.state

    @property
    def state(self) -> PlantState:
        x = self._x
        return PlantState(self._time, x[0], x[1], x[4], math.hypot(x[3], x[10]), x[5],
                          math.atan2(x[10], x[3]), x[2])

    def advance(self, steer_command: float, speed_command: float, duration: float) -> PlantState:
        """Apply the commands for `duration` seconds, in equal RK4 sub-steps <= `substep`."""
        x = self._x
        if not x[3] >= 0.5 * MIN_SPEED:
            raise ValueError(f"longitudinal speed {x[3]:.3f} m/s is below the multi-body plant's "
                             f"{0.5 * MIN_SPEED} m/s (no standstill or reversing)")
        self.actuators.command(steer_command, self._time)
        p = self.params
        step = min(self.substep, stable_substep(p, x[3]))
        n = max(1, math.ceil(duration / step - 1e-9))
        h = duration / n
        half, sixth = 0.5 * h, h / 6.0
        f = self._rhs
        inputs = self.actuators.inputs
        t = self._time
        for _ in range(n):
            u = inputs(t, x[2], math.hypot(x[3], x[10]), speed_command)
            k1 = f(x, u)
            k2 = f([a + half * b for a, b in zip(x, k1)], u)
            k3 = f([a + half * b for a, b in zip(x, k2)], u)
            k4 = f([a + h * b for a, b in zip(x, k3)], u)
            x = [a + sixth * (b + 2.0 * (c + d) + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)]
            t += h
        self._x = x
        self._time = t
        return self.state


def benchmark(duration: float = 10.0, speed: float = 100 / 3.6, steer_amplitude: float = 0.005,
              period: float = 0.02) -> dict:
    """Real-time factor of `advance` for the sedan at `speed` with a slow sinusoidal steer."""
    import time

    from vmpc_ros.core.params import config_dir, load_vehicle

    plant = MultiBodyPlant(load_vehicle(config_dir() / "vehicle_sedan.yaml"))
    plant.reset(0.0, 0.0, 0.0, speed)
    ticks = int(round(duration / period))
    start = time.perf_counter()
    for i in range(ticks):
        plant.advance(steer_amplitude * math.sin(2 * math.pi * 0.2 * i * period), speed, period)
    wall = time.perf_counter() - start
    n = math.ceil(period / min(plant.substep, stable_substep(plant.params, speed)) - 1e-9)
    return {"simulated_s": ticks * period, "wall_s": wall,
            "real_time_factor": ticks * period / wall, "speed_m_s": speed,
            "substep_s": period / n}


if __name__ == "__main__":
    import json

    for v in (15 / 3.6, 100 / 3.6):
        result = benchmark(speed=v)
        print(f"v = {v:6.2f} m/s: {result['simulated_s']:.1f} s simulated in "
              f"{result['wall_s']:.2f} s, {result['real_time_factor']:.1f} x real time")
        print(json.dumps(result))
