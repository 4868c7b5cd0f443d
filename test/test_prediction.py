"""Prediction of eq. (22) against step-by-step simulation of the same discrete models (eq. 18).

Reference: a plain loop x(j+1) = A_j x(j) + B1_j u(j) + B2_j u(j+1) + W_j kappa_j with
u(j) = u_prev + du_0 + ... + du_min(j, Nc-1), for random states, increments and curvatures, on
every schedule of config/controller.yaml and on an irregular one.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vmpc_ros.core.discretization import discretize
from vmpc_ros.core.model import ErrorDynamics
from vmpc_ros.core.params import load_controller
from vmpc_ros.core.prediction import Predictor
from vmpc_ros.core.schedule import FOH, ZOH, Schedule, Step

IRREGULAR = Schedule((Step(0.02, FOH), Step(0.02, ZOH), Step(0.05, FOH), Step(0.05, ZOH),
                      Step(0.2, FOH), Step(0.01, ZOH), Step(0.3, FOH)))


def schedules(controller_file):
    return [(name, load_controller(controller_file, name).schedule)
            for name in ("vmpc", "mpc", "mpc_long")] + [("irregular", IRREGULAR)]


def simulate(steps, x0, u_prev, du, kappa):
    nc = len(du)
    u = u_prev + np.cumsum(du)
    u_at = lambda j: u[min(j, nc - 1)]  # noqa: E731 - u(j) is held after the control horizon
    x = np.array(x0, dtype=float)
    out = []
    for j, d in enumerate(steps):
        x = d.A @ x + d.B1 * u_at(j) + d.B2 * u_at(j + 1) + d.W_per_curvature * kappa[j]
        out.append(x[[0, 2]])
    return np.concatenate(out)


@pytest.mark.parametrize("speed", [1.0, 8.0, 27.8])
@pytest.mark.parametrize("nc", [1, 3, 10])
def test_prediction_matches_step_by_step(sedan, controller_file, speed, nc):
    model = ErrorDynamics(sedan).at_speed(speed)
    rng = np.random.default_rng(int(speed * 10) + nc)
    for name, schedule in schedules(controller_file):
        nc_ = min(nc, schedule.num_steps)
        pred = Predictor(schedule, nc_)
        distinct = [discretize(model, st) for st in schedule.distinct]
        pm = pred.matrices(distinct)
        steps = [distinct[i] for i in schedule.distinct_index]
        for _ in range(3):
            x0 = rng.normal(0, [0.5, 0.3, 0.1, 0.1])
            u_prev = rng.normal(0, 0.1)
            du = rng.normal(0, 0.01, nc_)
            kappa = rng.normal(0, 0.02, schedule.num_steps)
            ref = simulate(steps, x0, u_prev, du, kappa)
            got = pm.outputs(x0, u_prev, du, kappa)
            assert got.shape == ref.shape
            np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(ref)),
                                       err_msg=f"schedule {name}")


def test_vmpc_prediction_matches_continuous_system(sedan, controller_file):
    # End to end: the VMPC prediction equals integrating eq. (11) with the input the schedule
    # implies (held over ZOH steps, linear over FOH steps) and piecewise-constant curvature.
    schedule = load_controller(controller_file, "vmpc").schedule
    speed = 13.9
    model = ErrorDynamics(sedan).at_speed(speed)
    pred = Predictor(schedule, 10)
    pm = pred.matrices([discretize(model, st) for st in schedule.distinct])
    rng = np.random.default_rng(3)
    x0 = rng.normal(0, [0.3, 0.2, 0.05, 0.05])
    u_prev, du = 0.01, rng.normal(0, 0.005, 10)
    kappa = rng.normal(0, 0.01, schedule.num_steps)
    u = u_prev + np.cumsum(du)
    x = x0.copy()
    ref = []
    for j, st in enumerate(schedule.steps):
        u0, u1 = u[min(j, 9)], u[min(j + 1, 9)]

        def f(t, s, u0=u0, u1=u1, st=st, k=kappa[j]):
            uu = u0 if st.hold == ZOH else u0 + (u1 - u0) * t / st.dt
            return model.A @ s + model.B * uu + model.w_per_curvature * k

        x = solve_ivp(f, (0, st.dt), x, method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
        ref.append(x[[0, 2]])
    np.testing.assert_allclose(pm.outputs(x0, u_prev, du, kappa), np.concatenate(ref),
                               rtol=1e-8, atol=1e-11)


def test_schedules_of_the_paper(controller_file):
    vmpc = load_controller(controller_file, "vmpc").schedule
    assert vmpc.num_steps == 25 and vmpc.horizon == pytest.approx(1.54, abs=1e-12)  # Table 2
    assert [s.hold for s in vmpc.steps] == [ZOH] * 12 + [FOH] * 13
    mpc = load_controller(controller_file, "mpc").schedule
    assert mpc.num_steps == 25 and mpc.horizon == pytest.approx(0.5, abs=1e-12)
    long = load_controller(controller_file, "mpc_long").schedule
    assert long.num_steps == 77 and long.horizon == pytest.approx(vmpc.horizon, abs=1e-12)
