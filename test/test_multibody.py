"""Multi-body plant (vmpc_ros.sim.multibody): CommonRoad's vehicle_dynamics_mb with the sedan.

Reference values and their sources:
- Table 1 of the paper (config/vehicle_sedan.yaml): m, I_z, l_f, l_r, track, CG height, and the
  cornering stiffness per tire C_f = 58228 N/rad, C_r = 49223 N/rad (eq. 2 uses 2 C per axle).
- The library's vehicle 2 (parameters_vehicle2.yaml): sprung/unsprung mass proportions.
- Steady-state cornering of the linear single-track model (Rajamani, Vehicle Dynamics and
  Control, eq. 3.12): r = v delta / (L + K_v v^2), K_v = l_r m / (2 C_f L) - l_f m / (2 C_r L);
  in steady state the yaw moment balance splits the lateral force m v_x r as l_r / L front,
  l_f / L rear, and axle force = 2 C alpha with alpha_f = delta - (v_y + l_f r) / v_x,
  alpha_r = -(v_y - l_r r) / v_x (slip angles of the same model).
- Actuators (vmpc_ros.sim.actuators): first-order lag step response 1 - exp(-t / tau), rate
  limit max_steer_rate, dead time steer_dead_time.
"""

import math
from functools import lru_cache

import pytest
from vehiclemodels.vehicle_dynamics_mb import vehicle_dynamics_mb

from vmpc_ros.sim.actuators import ActuatorParams
from vmpc_ros.sim.multibody import (
    MIN_SPEED,
    NUM_STATES,
    REFERENCE,
    MultiBodyPlant,
    cornering_stiffness,
    multibody_parameters,
    static_tire_loads,
)
from vmpc_ros.sim.plant import SingleTrackPlant

KMH = 1 / 3.6
STEER = 0.005  # rad: a_y = 0.18 / 0.73 / 1.63 m/s^2 at 10 / 20 / 30 m/s, the tires' linear range
# 5 %: the plant's linear understeer gradient is 1.82e-4 s^2/m instead of Table 1's 6.42e-5 (one
# tire parameter set, module docstring), which alone moves r by up to -3.9 % at 30 m/s; tire
# curvature at these slip angles costs < 1 %; roll camber thrust moves the other way.
CORNERING_REL = 0.05


def linear_yaw_rate(vehicle, speed, delta):
    m, lf, lr = vehicle.mass, vehicle.cg_to_front_axle, vehicle.cg_to_rear_axle
    cf, cr = 2 * vehicle.cornering_stiffness_front, 2 * vehicle.cornering_stiffness_rear
    wheelbase = lf + lr
    k_v = lr * m / (cf * wheelbase) - lf * m / (cr * wheelbase)  # Rajamani eq. 3.12
    return speed * delta / (wheelbase + k_v * speed**2)


@lru_cache(maxsize=None)
def steady_state(plant_class, vehicle, speed, delta=STEER):
    """(state after 5 s, state after 6 s) of a constant-steer, constant-speed run."""
    plant = plant_class(vehicle)
    plant.reset(0.0, 0.0, 0.0, speed, steer=delta)
    first = plant.advance(delta, speed, 5.0)
    return first, plant.advance(delta, speed, 1.0)


def test_parameters_come_from_table1_and_vehicle2(sedan):
    p = multibody_parameters(sedan)
    assert (p.m, p.I_z, p.a, p.b) == (1903.0, 4175.0, 1.232, 1.468)          # Table 1
    assert (p.T_f, p.T_r, p.h_cg) == (1.6, 1.6, 0.46)                        # Table 1
    assert p.m_s + p.m_uf + p.m_ur == pytest.approx(p.m, rel=1e-12)
    # vehicle 2's proportions (88.33 / 5.835 / 5.835 %; its parts sum to its m within 6e-5 kg)
    assert p.m_s / p.m == pytest.approx(REFERENCE.m_s / REFERENCE.m, rel=1e-7)
    assert p.m_uf == p.m_ur == pytest.approx(p.m * REFERENCE.m_uf / REFERENCE.m, rel=1e-7)
    # CG height of the whole car: sprung mass at h_s, unsprung masses at the wheel centres R_w
    assert (p.m_s * p.h_s + (p.m_uf + p.m_ur) * p.R_w) / p.m == pytest.approx(0.46, rel=1e-12)
    assert p.h_s == pytest.approx(0.4753, abs=1e-4)                          # module docstring
    assert (p.steering.max, p.steering.v_max) == (sedan.max_steer_angle, sedan.max_steer_rate)
    # static loads carry the whole weight (g = 9.81 as in vehicle_dynamics_mb)
    front, rear = static_tire_loads(p)
    assert 2 * (front + rear) == pytest.approx(1903.0 * 9.81, rel=1e-12)
    # cornering stiffness: the sum of the axles matches Table 1 exactly, and per tire the
    # residuals are the ones documented in the module docstring (-0.61 %, +0.72 %)
    c_f, c_r = cornering_stiffness(p)
    assert c_f + c_r == pytest.approx(58228.0 + 49223.0, rel=1e-12)
    assert c_f / 58228.0 - 1 == pytest.approx(-0.0061, abs=5e-5)
    assert c_r / 49223.0 - 1 == pytest.approx(+0.0072, abs=5e-5)
    # the reference vehicle is untouched (the plant works on its own copy)
    assert REFERENCE.m == pytest.approx(1093.2952334674046) and REFERENCE.tire.p_ky1 == -21.92


@pytest.mark.parametrize("speed", [15 * KMH, 100 * KMH])
def test_reset_is_a_static_equilibrium(sedan, speed):
    plant = MultiBodyPlant(sedan)
    st = plant.reset(1.0, 2.0, 0.3, speed)
    assert (st.x, st.y, st.yaw, st.speed, st.yaw_rate, st.sideslip, st.steer) == (
        1.0, 2.0, 0.3, speed, 0.0, 0.0, 0.0)
    assert len(plant._x) == NUM_STATES
    f = vehicle_dynamics_mb(list(plant._x), [0.0, 0.0], plant.params)
    assert f[0] == pytest.approx(speed * math.cos(0.3), rel=1e-12)
    assert f[1] == pytest.approx(speed * math.sin(0.3), rel=1e-12)
    # every other rate is zero up to rounding: heave, pitch, roll, wheel spin, compliances
    assert max(abs(v) for v in f[2:]) < 1e-9


@pytest.mark.parametrize("speed", [15 * KMH, 100 * KMH])
def test_straight_driving_stays_on_the_line_at_constant_speed(sedan, speed):
    plant = MultiBodyPlant(sedan)
    plant.reset(0.0, 0.0, 0.0, speed)
    for _ in range(250):
        st = plant.advance(0.0, speed, 0.02)
    assert st.time == pytest.approx(5.0, abs=1e-9)
    # the model is left/right symmetric (module docstring: constant lateral tire offsets removed),
    # so nothing pushes sideways: only rounding. With the library's r_vy1 the car was 5 cm off
    # after 5 s at 100 km/h; with p_hy1/p_vy1 the yaw rate chattered at 1e-5 rad/s.
    assert abs(st.y) < 1e-6 and abs(st.yaw) < 1e-9 and abs(st.yaw_rate) < 1e-9
    # no drag or rolling resistance in vehicle_dynamics_mb and the wheels start at their
    # free-rolling slip: the speed loop has nothing to correct, speed and distance are exact up
    # to rounding (1e-6 m/s would be a 1e-6 m/s^2 net force, 2 mN on the car)
    assert st.speed == pytest.approx(speed, abs=1e-6)
    assert st.x == pytest.approx(5.0 * speed, abs=1e-5)


@pytest.mark.parametrize("speed", [10.0, 20.0, 30.0])
def test_steady_state_cornering_matches_linear_single_track(sedan, speed):
    before, st = steady_state(MultiBodyPlant, sedan, speed)
    assert st.yaw_rate == pytest.approx(before.yaw_rate, rel=1e-3)  # settled
    assert st.speed == pytest.approx(speed, rel=2e-3)                # speed loop, cornering drag
    assert st.yaw_rate == pytest.approx(linear_yaw_rate(sedan, speed, STEER), rel=CORNERING_REL)


@pytest.mark.parametrize("speed", [10.0, 20.0, 30.0])
def test_steady_state_cornering_agrees_with_single_track_plant(sedan, speed):
    _, mb = steady_state(MultiBodyPlant, sedan, speed)
    _, st = steady_state(SingleTrackPlant, sedan, speed)
    assert mb.yaw_rate == pytest.approx(st.yaw_rate, rel=CORNERING_REL)
    # sideslip at the CG: the same sign and size (l_r / R minus the rear slip angle, a
    # difference of two terms, so compared to the rear slip angle l_r r / v - beta)
    rear_slip_st = sedan.cg_to_rear_axle * st.yaw_rate / st.v_x - st.sideslip
    assert mb.sideslip == pytest.approx(st.sideslip, abs=CORNERING_REL * rear_slip_st)


@pytest.mark.parametrize("speed", [10.0, 20.0, 30.0])
def test_effective_axle_cornering_stiffness_matches_table1(sedan, speed):
    # the yaw rate alone cannot see the tire stiffness (both plants are near neutral steer);
    # the slip angles can: 2 C alpha = axle force (paper eq. 2, per tire C from Table 1)
    _, st = steady_state(MultiBodyPlant, sedan, speed)
    m, lf, lr = sedan.mass, sedan.cg_to_front_axle, sedan.cg_to_rear_axle
    lateral_force = m * st.v_x * st.yaw_rate
    alpha_f = STEER - (st.v_y + lf * st.yaw_rate) / st.v_x
    alpha_r = -(st.v_y - lr * st.yaw_rate) / st.v_x
    c_f = lateral_force * lr / (lf + lr) / (2 * alpha_f)
    c_r = lateral_force * lf / (lf + lr) / (2 * alpha_r)
    # 5 %: static residuals -0.61 % / +0.72 % plus roll camber thrust (+2..+4 % measured, module
    # docstring); the library's own tire (p_ky1 = -21.92) would be 90 % stiffer
    assert c_f == pytest.approx(58228.0, rel=0.05)
    assert c_r == pytest.approx(49223.0, rel=0.05)


@pytest.mark.parametrize("speed", [15 * KMH, 100 * KMH])
def test_positive_steer_turns_left(sedan, speed):
    # REP-103: x forward, y left, yaw counter-clockwise; positive front wheel angle turns left
    for sign in (1.0, -1.0):
        plant = MultiBodyPlant(sedan)
        plant.reset(0.0, 0.0, 0.0, speed)
        st = plant.advance(sign * 0.01, speed, 1.0)
        assert sign * st.steer > 0.0099
        assert sign * st.yaw_rate > 0.5 * linear_yaw_rate(sedan, speed, 0.01)
        assert sign * st.y > 0.0 and sign * st.yaw > 0.0


def test_steering_step_reaches_63_percent_after_the_time_constant(sedan):
    tau = ActuatorParams().steer_time_constant  # 0.05 s
    step = 0.02  # rad: initial rate step / tau = 0.4 rad/s, below the 0.6 rad/s limit
    assert step / tau < sedan.max_steer_rate
    plant = MultiBodyPlant(sedan)
    plant.reset(0.0, 0.0, 0.0, 10.0)
    st = plant.advance(step, 10.0, tau)
    # 1 - exp(-1) = 0.632; the actuator's rate is held over each 1 ms sub-step (explicit Euler of
    # the lag): 1 - (1 - h / tau)^(tau / h) = 0.636 at h = 1 ms, so 1 %
    assert st.steer == pytest.approx(step * (1 - math.exp(-1)), rel=0.01)


def test_steering_respects_the_rate_limit(sedan):
    rate = sedan.max_steer_rate  # 0.6 rad/s
    plant = MultiBodyPlant(sedan)
    plant.reset(0.0, 0.0, 0.0, 15 * KMH)
    angles = [0.0]
    for _ in range(30):
        angles.append(plant.advance(0.3, 15 * KMH, 0.02).steer)
    rates = [(b - a) / 0.02 for a, b in zip(angles, angles[1:])]
    assert max(rates) <= rate * (1 + 1e-9)
    # the lag asks (0.3 - delta) / tau > 0.6 rad/s until delta = 0.27 rad: limited for 0.45 s
    assert angles[10] == pytest.approx(rate * 0.2, rel=1e-9)
    assert min(rates[:22]) == pytest.approx(rate, rel=1e-9)


def test_dead_time_delays_the_steering_command(sedan):
    actuators = ActuatorParams(steer_dead_time=0.1)
    delayed, reference = MultiBodyPlant(sedan, actuators), MultiBodyPlant(sedan, actuators)
    delayed.reset(0.0, 0.0, 0.0, 20.0)
    reference.reset(0.0, 0.0, 0.0, 20.0)
    for i in range(12):
        command = 0.02 if i >= 5 else 0.0  # issued from t = 0.1 s on
        st = delayed.advance(command, 20.0, 0.02)
        ref = reference.advance(0.0, 20.0, 0.02)
        if st.time <= 0.2 + 1e-9:          # before t + dead time: no effect at all
            assert st == ref
    assert st.time == pytest.approx(0.24)
    # from 0.2 s the lag: 0.02 (1 - exp(-0.04 / 0.05)) = 0.0110 rad; Euler at 1 ms adds 1 %
    assert st.steer == pytest.approx(0.02 * (1 - math.exp(-0.04 / 0.05)), rel=0.02)


def test_low_speed_is_the_kinematic_limit(sedan):
    # 1 m/s: with a fixed 1 ms step the wheel-spin mode is unstable (RK4 needs h < 0.36 ms per m/s,
    # module docstring) and settles on a wrong orbit, wheels 7-11 % too fast; the plant shortens
    # its step (stable_substep). K_v v^2 / L < 1e-4 here: eq. 3.12 is r = v delta / L.
    delta, speed = 0.02, 1.0
    plant = MultiBodyPlant(sedan)
    plant.reset(0.0, 0.0, 0.0, speed, steer=delta)
    st = plant.advance(delta, speed, 2.0)
    assert st.yaw_rate == pytest.approx(linear_yaw_rate(sedan, speed, delta), rel=0.005)
    assert st.speed == pytest.approx(speed, rel=1e-3)
    # wheels roll with their hub: R_w omega = v_x -+ r T / 2 (library's left wheels are REP-103's
    # right ones) up to the free-rolling slip (0.1 %) and the steer angle (cos 0.02 = 0.9998)
    p = plant.params
    half_track = 0.5 * sedan.track_width_front * st.yaw_rate
    hubs = [st.v_x + half_track, st.v_x - half_track] * 2
    for omega, hub in zip(plant._x[23:27], hubs):
        assert p.R_w * omega == pytest.approx(hub, rel=2e-3)


def test_standstill_is_rejected(sedan):
    plant = MultiBodyPlant(sedan)
    with pytest.raises(ValueError, match="below the multi-body plant's 0.5 m/s"):
        plant.reset(0.0, 0.0, 0.0, 0.4)
    braking = MultiBodyPlant(sedan, ActuatorParams(speed_gain=5.0))
    braking.reset(0.0, 0.0, 0.0, MIN_SPEED + 0.1)
    with pytest.raises(ValueError, match="below the multi-body plant's 0.25 m/s"):
        for _ in range(50):  # v = 0.6 exp(-5 t) m/s passes 0.25 m/s after 0.18 s
            braking.advance(0.0, 0.0, 0.02)
    assert braking.state.speed < 0.5 * MIN_SPEED
    assert braking.state.time == pytest.approx(0.18, abs=0.03)


def test_fast_right_hand_side_is_the_librarys_to_the_last_bit(sedan):
    """multibody_rhs.make_rhs(p) computes vehicle_dynamics_mb(x, u, p) with the same operations
    in the same order: on random states around straight and cornering driving (0.3..45 m/s,
    perturbed suspension, wheel and joint states, steering and acceleration inputs) every
    derivative is equal, and the negative-wheel-speed clamp mutates x as the library does."""
    import random

    from vmpc_ros.sim.multibody import equilibrium_state
    from vmpc_ros.sim.multibody_rhs import make_rhs

    p = multibody_parameters(sedan)
    rhs = make_rhs(p)
    rng = random.Random(1)
    for _ in range(500):
        x = equilibrium_state(p, rng.uniform(-100, 100), rng.uniform(-100, 100),
                              rng.uniform(-3, 3), rng.uniform(0.3, 45), rng.uniform(-0.5, 0.5))
        x = [v + rng.gauss(0, 0.02) * (1 + abs(v)) for v in x]
        u = (rng.uniform(-1, 1), rng.uniform(-8, 8))
        assert rhs(list(x), u) == vehicle_dynamics_mb(list(x), u, p)
    x = equilibrium_state(p, 0.0, 0.0, 0.0, 20.0)
    x[24] = -1.0  # a negative wheel speed: clamped to 0 in x, its derivative 0
    xa, xb = list(x), list(x)
    assert rhs(xa, (0.0, 0.0)) == vehicle_dynamics_mb(xb, (0.0, 0.0), p) and xa == xb
    assert xa[24] == 0.0
    slow = equilibrium_state(p, 0.0, 0.0, 0.0, 0.05)  # the library's kinematic branch
    assert rhs(list(slow), (0.1, 0.2)) == vehicle_dynamics_mb(list(slow), (0.1, 0.2), p)
