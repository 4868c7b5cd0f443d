"""The steering actuator in the controller: the lag state, the commands in flight, the dead time.

Reference values: an independent simulation of the actuator (`vmpc_ros.sim.actuators.Actuators`,
the plants' own model, integrated at 0.1 ms with its rate limit out of reach) and
scipy.integrate.solve_ivp (DOP853, rtol 1e-11) of the continuous error model of eq. (11)
driven by that actuator's wheel angle.
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vmpc_ros.core.actuator import CommandHistory
from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.model import ErrorDynamics
from vmpc_ros.core.params import load_controller
from vmpc_ros.sim.actuators import ActuatorParams, Actuators

T = 0.02


def actuator_wheel_angles(commands, tau, dead, times, steer0=0.0, dt=1e-4):
    """Wheel angle of sim.actuators at `times` (s) for commands issued at 0, T, 2T, ..."""
    act = Actuators(ActuatorParams(steer_time_constant=tau, steer_dead_time=dead), 1e3)
    act.reset(steer0)
    delta, t, out, k = steer0, 0.0, [], 0
    for target in sorted(times):
        while t < target - 1e-12:
            while k < len(commands) and k * T <= t + 1e-12:
                act.command(commands[k], k * T)
                k += 1
            h = min(dt, target - t)
            rate, _ = act.inputs(t, delta, 0.0, 0.0)
            delta += rate * h
            t += h
        out.append(delta)
    return np.array(out)


@pytest.mark.parametrize("tau, dead", [(0.05, 0.0), (0.2, 0.04), (0.1, 0.03), (0.3, 0.12)])
def test_wheel_angle_from_the_commands_matches_the_actuator(tau, dead):
    rng = np.random.default_rng(3)
    commands = rng.normal(0.0, 0.05, 40)
    k = 30  # now = k T: commands 0 .. k-1 sent
    hist = CommandHistory(T, tau, 100)
    hist.reset(0.0)
    for u in commands[:k]:
        hist.record(u)
    rel = np.array([-0.05, -0.013, 0.0, 0.5 * dead, dead])
    ref = actuator_wheel_angles(commands[:k], tau, dead, k * T + rel)
    got = np.array([hist.wheel_angle(t, dead) for t in rel])
    # the reference is Euler at 0.1 ms: error O(dt / tau) of the angle's changes
    np.testing.assert_allclose(got, ref, atol=2e-4 * 0.05 / tau + 1e-6)


def test_segments_list_the_commands_in_flight():
    hist = CommandHistory(T, 0.1, 10)
    hist.reset(0.5)
    for u in (1.0, 2.0, 3.0):   # u_{k-3}, u_{k-2}, u_{k-1}
        hist.record(u)
    # dead time 0.05 s = 2.5 T: u_{k-1} acts over [0.03, 0.05), u_{k-2} over [0.01, 0.03),
    # u_{k-3} over [-0.01, 0.01)
    segs = hist.segments(0.0, 0.05, 0.05)
    assert [u for _, u in segs] == [1.0, 2.0, 3.0]
    np.testing.assert_allclose([d for d, _ in segs], [0.01, 0.02, 0.02], atol=1e-12)
    # before the first recorded command: at rest at the reset angle
    assert [u for _, u in hist.segments(-0.04, -0.01, 0.05)] == [0.5, 0.5]
    assert hist.segments(0.0, 0.0, 0.05) == []


def roll_continuous(vehicle, speed, kappa, x0, delta0, sent, tau, dead):
    """[x; delta] at t = dead by solve_ivp of eq. (11) with the wheel angle as input and the
    lag, from [x0; delta0] at t = 0; `sent` were issued at -len(sent) T, ..., -T and each
    acts for T from its issue time + dead."""
    model = ErrorDynamics(dataclasses.replace(vehicle, steer_time_constant=0.0)).at_speed(speed)
    n = len(sent)

    def f(t, z, u):
        return np.append(model.A @ z[:4] + model.B * z[4] + model.w_per_curvature * kappa,
                         (u - z[4]) / tau)

    cuts = sorted({0.0, dead, *[(j - n) * T + dead for j in range(n)
                                if 0.0 < (j - n) * T + dead < dead]})
    z = np.append(x0, delta0)
    for a, b in zip(cuts[:-1], cuts[1:]):
        u = sent[math.floor((0.5 * (a + b) - dead) / T) + n]  # the command acting over [a, b)
        z = solve_ivp(f, (a, b), z, args=(u,), method="DOP853", rtol=1e-11,
                      atol=1e-13).y[:, -1]
    return z


def controller_with_sent_commands(sedan, controller_file, tau, dead, seed):
    """(vehicle, MPC, commands): the sedan with the steering actuator (tau, dead), its MPC and
    12 random commands it has already sent."""
    vehicle = dataclasses.replace(sedan, steer_time_constant=tau, steer_dead_time=dead)
    ctl = PathTrackingController(vehicle, load_controller(controller_file, "mpc"))
    ctl.reset(0.0)
    sent = list(np.random.default_rng(seed).normal(0.0, 0.02, 12))
    for u in sent:
        ctl.history.record(u)
    return vehicle, ctl, sent


@pytest.mark.parametrize("tau, dead", [(0.2, 0.08), (0.1, 0.05), (0.05, 0.02)])
def test_state_is_rolled_over_the_commands_in_flight(sedan, controller_file, tau, dead):
    # step() starts its prediction at t + dead, when the new command starts acting: the roll
    # over the commands already sent against the continuous system
    vehicle, ctl, sent = controller_with_sent_commands(sedan, controller_file, tau, dead, seed=5)
    speed, kappa, x0 = 15.0, 0.004, np.array([0.2, -0.1, 0.02, 0.01])
    ctl._prediction_at(speed)
    delta0 = ctl.history.wheel_angle(0.0, dead)
    # the estimated wheel angle now is the actuator's (from rest at 0 rad 12 periods ago)
    assert delta0 == pytest.approx(actuator_wheel_angles(sent, tau, dead, [12 * T])[0],
                                   abs=2e-4 * 0.02 / tau + 1e-7)
    got = ctl._roll(np.append(x0, delta0), 0.0, dead, kappa)
    expected = roll_continuous(vehicle, speed, kappa, x0, delta0, sent, tau, dead)
    np.testing.assert_allclose(got, expected, rtol=1e-7, atol=1e-9)


def test_lag_model_steady_state_and_sign(sedan_actuated, controller_file):
    # the vehicle file's actuator: a left curve ahead still gives a positive command, and a
    # straight path on the path gives zero (Autoware-style sign tests)
    params = load_controller(controller_file)
    ctl = PathTrackingController(sedan_actuated, params)
    assert ctl.num_states == 5 and ctl.models_actuator
    n = ctl.schedule.num_steps
    r = ctl.step(np.zeros(4), 15.0, np.zeros(n), 0.0)
    assert r.used_solution and abs(r.steer) < 1e-9
    ctl = PathTrackingController(sedan_actuated, params)
    r = ctl.step(np.zeros(4), 15.0, np.full(n, 1 / 100), 0.0)
    assert r.used_solution and r.steer > 0.0


def test_dead_time_is_tracked_in_closed_loop_only_when_modelled(sedan, controller_file):
    # single-track plant, 100 km/h, lag 0.2 s and dead time 0.08 s: the controller that knows
    # the actuator tracks within centimetres, the one that does not diverges (measured:
    # 4.8 m and diverged on the multi-body plant; README "Results")
    from vmpc_ros.sim.closed_loop import run_closed_loop
    from vmpc_ros.sim.plant import SingleTrackPlant
    from vmpc_ros.sim.scenarios import built_in
    road = built_in("highway").path
    params = load_controller(controller_file, "vmpc_nc16")
    plant_act = ActuatorParams(steer_time_constant=0.2, steer_dead_time=0.08)
    results = {}
    for label, vehicle in (("known", dataclasses.replace(sedan, steer_time_constant=0.2,
                                                          steer_dead_time=0.08)),
                           ("unknown", sedan)):
        trace = run_closed_loop(PathTrackingController(vehicle, params),
                                SingleTrackPlant(sedan, plant_act), road, 100 / 3.6,
                                max_time=25.0)
        results[label] = trace
    known, unknown = results["known"], results["unknown"]
    assert known.outcome in ("completed", "timeout")
    assert np.max(np.abs(known.lateral_error)) < 0.05
    assert unknown.outcome == "diverged" or np.max(np.abs(unknown.lateral_error)) > 0.5


@pytest.mark.parametrize("tau, dead, age",
                         [(0.1, 0.04, 0.05), (0.2, 0.0, 0.08), (0.05, 0.03, 0.013)])
def test_measurement_age_is_rolled_over_the_commands_acting_then(sedan, controller_file, tau,
                                                                  dead, age):
    # compensate_delays: from the measurement (age s ago) to now, with the wheel angle the
    # commands gave at the measurement, against solve_ivp over the same commands
    vehicle, ctl, sent = controller_with_sent_commands(sedan, controller_file, tau, dead, seed=9)
    speed, kappa, x0 = 15.0, -0.003, np.array([0.1, 0.05, -0.01, 0.02])
    got, ahead = ctl.compensate_delays(x0, speed, kappa, sent[-1], age)
    assert ahead == age and got.shape == (5,)
    model = ErrorDynamics(dataclasses.replace(vehicle, steer_time_constant=0.0)).at_speed(speed)
    n = len(sent)
    cuts = sorted({-age, 0.0,
                   *[dead - m * T for m in range(1, n + 1) if -age < dead - m * T < 0.0]})
    delta = actuator_wheel_angles(sent, tau, dead, [n * T - age])[0]
    z = np.append(x0, delta)
    for a, b in zip(cuts[:-1], cuts[1:]):
        u = sent[n - (math.floor((dead - 0.5 * (a + b)) / T) + 1)]  # u_{k-m} over [D-mT, D-(m-1)T)
        z = solve_ivp(lambda t, s, u=u: np.append(model.A @ s[:4] + model.B * s[4]
                                                  + model.w_per_curvature * kappa,
                                                  (u - s[4]) / tau),
                      (a, b), z, method="DOP853", rtol=1e-11, atol=1e-13).y[:, -1]
    # the wheel angle at the measurement comes from the Euler reference (0.1 ms): its error
    # carries into the state
    np.testing.assert_allclose(got, z, rtol=1e-4, atol=2e-4 * 0.02 / tau)
