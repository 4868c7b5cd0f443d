"""Exact ZOH/FOH discretization (eq. 18) against numerical integration of eq. (11).

Reference values: scipy.integrate.solve_ivp (DOP853, rtol 1e-12, atol 1e-14) of the continuous
system x' = A x + B u(t) + w kappa with u(t) constant (ZOH) or linear from u_k to u_k+1 (FOH).
"""

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from vmpc_ros.core.discretization import discretize, discretize_series
from vmpc_ros.core.model import ErrorDynamics
from vmpc_ros.core.schedule import FOH, ZOH, Step

SPEEDS = [1.0, 4.2, 13.9, 33.3, 40.0]  # m/s: walking pace .. 120 km/h .. top of the range


def integrate(model, step, x0, u0, u1, kappa):
    T = step.dt

    def f(t, x):
        u = u0 if step.hold == ZOH else u0 + (u1 - u0) * t / T
        return model.A @ x + model.B * u + model.w_per_curvature * kappa

    sol = solve_ivp(f, (0.0, T), x0, method="DOP853", rtol=1e-12, atol=1e-14)
    return sol.y[:, -1]


@pytest.mark.parametrize("speed", SPEEDS)
@pytest.mark.parametrize("step", [Step(0.02, ZOH), Step(0.1, ZOH), Step(0.02, FOH), Step(0.1, FOH)])
def test_exact_discretization_matches_integration(sedan, speed, step):
    model = ErrorDynamics(sedan).at_speed(speed)
    d = discretize(model, step)
    rng = np.random.default_rng(7)
    for _ in range(5):
        x0 = rng.normal(0.0, [0.3, 0.5, 0.05, 0.2])
        u0, u1 = rng.normal(0.0, 0.05, 2)
        kappa = rng.normal(0.0, 0.02)
        x_ref = integrate(model, step, x0, u0, u1, kappa)
        x_d = d.A @ x0 + d.B1 * u0 + d.B2 * u1 + d.W_per_curvature * kappa
        scale = np.max(np.abs(x_ref)) + 1e-12
        assert np.max(np.abs(x_d - x_ref)) <= 1e-9 * scale


@pytest.mark.parametrize("speed", SPEEDS)
def test_foh_input_matrices_sum_to_zoh(sedan, speed):
    # B1 = int_0^T e^{A(T-t)} (1 - t/T) dt B and B2 = int_0^T e^{A(T-t)} (t/T) dt B sum to
    # int_0^T e^{A(T-t)} dt B, the ZOH input matrix of the same step (corrected eqs. 16-17).
    model = ErrorDynamics(sedan).at_speed(speed)
    zoh, foh = discretize(model, Step(0.1, ZOH)), discretize(model, Step(0.1, FOH))
    np.testing.assert_allclose(foh.B1 + foh.B2, zoh.B1, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(foh.A, zoh.A, rtol=0, atol=0)
    assert np.all(zoh.B2 == 0.0)


@pytest.mark.parametrize("hold", [ZOH, FOH])
@pytest.mark.parametrize("dt", [0.02, 0.1])
def test_series_converges_to_exact(sedan, hold, dt):
    # Eqs. (16)-(17) are truncated Taylor series of the same integrals: the error must shrink
    # with the order and vanish (to rounding) at high order. At 13.9 m/s, ||A dt|| <= 0.6.
    model = ErrorDynamics(sedan).at_speed(13.9)
    exact = discretize(model, Step(dt, hold))
    errors = []
    for order in (1, 2, 4, 8, 16):
        s = discretize_series(model, Step(dt, hold), order)
        err = max(np.max(np.abs(getattr(s, k) - getattr(exact, k))) /
                  (np.max(np.abs(getattr(exact, k))) + 1e-300)
                  for k in ("A", "B1", "B2", "W_per_curvature") if np.any(getattr(exact, k)))
        errors.append(err)
    assert all(b < a for a, b in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-12
    assert errors[0] > 1e-6  # first order is visibly truncated (the comparison is meaningful)


def test_model_matrices_match_rajamani(sedan):
    # Rajamani, Vehicle Dynamics and Control, eq. 2.45, with 2 C per axle, at 20 m/s; the
    # numbers below are computed by hand from Table 1.
    m, iz, lf, lr = 1903.0, 4175.0, 1.232, 1.468
    cf, cr = 2 * 58228.0, 2 * 49223.0
    v = 20.0
    model = ErrorDynamics(sedan).at_speed(v)
    assert model.A[1, 1] == pytest.approx(-(cf + cr) / (m * v), rel=1e-12)
    assert model.A[1, 2] == pytest.approx((cf + cr) / m, rel=1e-12)
    assert model.A[1, 3] == pytest.approx((-lf * cf + lr * cr) / (m * v), rel=1e-12)
    assert model.A[3, 1] == pytest.approx((-lf * cf + lr * cr) / (iz * v), rel=1e-12)  # erratum
    assert model.A[3, 2] == pytest.approx((lf * cf - lr * cr) / iz, rel=1e-12)
    assert model.A[3, 3] == pytest.approx(-(lf**2 * cf + lr**2 * cr) / (iz * v), rel=1e-12)
    assert model.B[1] == pytest.approx(cf / m) and model.B[3] == pytest.approx(lf * cf / iz)
    # W per unit curvature = [0, (-lf cf + lr cr)/(m v) - v, 0, -(lf^2 cf + lr^2 cr)/(iz v)] * v
    assert model.w_per_curvature[1] == pytest.approx((-lf * cf + lr * cr) / m - v * v, rel=1e-12)
    assert model.w_per_curvature[3] == pytest.approx(-(lf**2 * cf + lr**2 * cr) / iz, rel=1e-12)


def test_steady_state_cornering_gives_zero_error_rates(sedan):
    # On a circle of curvature kappa at speed v, the steady-state steer of the linear bicycle
    # (Rajamani eq. 3.12: delta = L kappa + K_v a_y, with e_phi_ss = -l_r kappa + ... ) holds
    # e_y, e_y' and e_phi' constant: solve A x + B delta + w kappa = 0 with e_y = 0 and check
    # delta against Rajamani's formula delta_ss = L kappa + K_v v^2 kappa.
    v, kappa = 15.0, 0.01
    model = ErrorDynamics(sedan).at_speed(v)
    # unknowns: e_phi, delta (e_y = 0, rates 0): rows 1 and 3 of A x + B delta + w kappa = 0
    M = np.array([[model.A[1, 2], model.B[1]], [model.A[3, 2], model.B[3]]])
    rhs = -model.w_per_curvature[[1, 3]] * kappa
    e_phi, delta = np.linalg.solve(M, rhs)
    m, lf, lr = 1903.0, 1.232, 1.468
    cf, cr = 2 * 58228.0, 2 * 49223.0
    L = lf + lr
    kv = lr * m / (cf * L) - lf * m / (cr * L)  # understeer gradient (rad s^2/m)
    assert delta == pytest.approx(L * kappa + kv * v**2 * kappa, rel=1e-9)
    # steady-state heading error (Rajamani eq. 3.13): -l_r kappa + l_f m v^2 kappa / (cr L)
    assert e_phi == pytest.approx(-lr * kappa + lf * m * v**2 * kappa / (cr * L), rel=1e-9)


@pytest.mark.parametrize("speed", SPEEDS)
def test_steady_state_heading_error_solves_the_model(sedan, speed):
    # the closed form of ErrorDynamics against the model: A x + B delta + W = 0 at e_y = 0
    dyn = ErrorDynamics(sedan)
    model = dyn.at_speed(speed)
    M = np.array([[model.A[1, 2], model.B[1]], [model.A[3, 2], model.B[3]]])
    e_phi, _ = np.linalg.solve(M, -model.w_per_curvature[[1, 3]])
    assert dyn.steady_state_heading_error(speed) == pytest.approx(e_phi, rel=1e-12)


@pytest.mark.parametrize("tau", [0.05, 0.27])
@pytest.mark.parametrize("speed", [1.0, 13.9, 33.3])
@pytest.mark.parametrize("step", [Step(0.02, ZOH), Step(0.1, FOH)])
def test_lag_model_discretization_matches_integration(sedan, tau, speed, step):
    # the five-state model (wheel angle behind a first-order lag, the command as input): the
    # same Van Loan block exponential against solve_ivp of [x; delta]' = A5 [x; delta] + B5 u + w
    vehicle = dataclasses.replace(sedan, steer_time_constant=tau)
    model = ErrorDynamics(vehicle).at_speed(speed)
    assert model.num_states == 5
    four = ErrorDynamics(sedan).at_speed(speed)
    np.testing.assert_array_equal(model.A[:4, :4], four.A)
    np.testing.assert_array_equal(model.A[:4, 4], four.B)   # the wheel angle drives eq. (11)
    assert model.A[4, 4] == -1.0 / tau and model.B[4] == 1.0 / tau and not np.any(model.B[:4])
    d = discretize(model, step)
    rng = np.random.default_rng(11)
    for _ in range(3):
        x0 = np.append(rng.normal(0.0, [0.3, 0.5, 0.05, 0.2]), rng.normal(0.0, 0.05))
        u0, u1 = rng.normal(0.0, 0.05, 2)
        kappa = rng.normal(0.0, 0.02)
        x_ref = integrate(model, step, x0, u0, u1, kappa)
        x_d = d.A @ x0 + d.B1 * u0 + d.B2 * u1 + d.W_per_curvature * kappa
        assert np.max(np.abs(x_d - x_ref)) <= 1e-9 * (np.max(np.abs(x_ref)) + 1e-12)
    # the wheel angle row is the lag's own exact discretization: e^{-T/tau} (closed form)
    assert d.A[4, 4] == pytest.approx(np.exp(-step.dt / tau), rel=1e-12)
