"""The delay compensation's ZOH step of any length (vmpc_ros.core.propagation).

Reference values: scipy.linalg.expm of the generator G = [[A, B, w], [0, 0, 0], [0, 0, 0]] times
the duration (the closed form of the ZOH step, eq. 18: its first n rows are [A_d, B1, W_d]) and
discretize's Van Loan exponential of the same step. Tolerance: 1e-12 of each column's 1-norm.
Both the propagator and scipy's expm agree with a 50-digit mpmath exponential to 2e-16..5e-14
of the column norms (measured at 1 and 13.9 m/s for 1 ms to 1.5 s; mpmath is not a dependency
of the project, so that check is not repeated here); the bound of the module docstring puts the
truncation below 2^-54.
"""

import dataclasses
import math
from fractions import Fraction

import numpy as np
import pytest
from scipy.linalg import expm

from vmpc_ros.core.discretization import discretize
from vmpc_ros.core.model import ErrorDynamics
from vmpc_ros.core.propagation import (
    MAX_RHO,
    TRUNCATION,
    ZohPropagator,
    taylor_terms,
    truncation_order,
)
from vmpc_ros.core.schedule import ZOH, Step

SPEEDS = [1.0, 4.2, 13.9, 33.3, 45.0]  # m/s: walking pace .. the top of the speed range
RTOL = 1e-12


def generator(model):
    n = model.num_states
    G = np.zeros((n + 2, n + 2))
    G[:n, :n], G[:n, n], G[:n, n + 1] = model.A, model.B, model.w_per_curvature
    return G


def assert_columns_close(got, ref):
    scale = np.abs(ref).sum(axis=0)
    err = np.abs(got - ref).sum(axis=0)
    assert np.all(err <= RTOL * scale + 1e-300), (err / np.maximum(scale, 1e-300)).max()


def durations(p):
    """0, the table's grid points and their neighbours, a control period, random ages up to
    0.25 s and the longest compensated delay (1.5 s)."""
    grid = [j * p.h for j in (1, 2, 3, 7)]
    near = [math.nextafter(t, 0.0) for t in grid] + [math.nextafter(t, 1.0) for t in grid]
    rng = np.random.default_rng(3)
    return [0.0, 1e-9, 0.02, 0.1, 1.0, 1.5, *grid, *near, *rng.uniform(0.0, 0.25, 20).tolist()]


@pytest.fixture(params=["lag", "no lag"])
def vehicle(request, sedan):
    # the vehicle file's steering lag gives the five-state model, the Table 1 sedan four states
    return dataclasses.replace(sedan, steer_time_constant=0.05) if request.param == "lag" \
        else sedan


@pytest.mark.parametrize("speed", SPEEDS)
def test_matrix_is_the_exponential_of_the_generator(vehicle, speed):
    model = ErrorDynamics(vehicle).at_speed(speed)
    p = ZohPropagator(model)
    G, n = generator(model), model.num_states
    for d in durations(p):
        ref = expm(G * d)[:n]
        got = p.matrix(d)
        assert got.shape == (n, n + 2)
        if d == 0.0:
            np.testing.assert_array_equal(got, np.eye(n, n + 2))
        else:
            assert_columns_close(got, ref)


@pytest.mark.parametrize("speed", [1.0, 13.9, 45.0])
def test_matrix_and_advance_are_discretize_s_zoh_step(vehicle, speed):
    model = ErrorDynamics(vehicle).at_speed(speed)
    p = ZohPropagator(model)
    rng = np.random.default_rng(11)
    for d in (0.0013, 0.0123, 0.02, 0.2):
        step = discretize(model, Step(d, ZOH))
        assert_columns_close(p.matrix(d), np.column_stack((step.A, step.B1,
                                                           step.W_per_curvature)))
        x = rng.normal(0.0, 0.1, model.num_states)
        u, kappa = 0.03, -0.01
        ref = step.A @ x + step.B1 * u + step.W_per_curvature * kappa
        got = p.advance(x, d, u, kappa)
        scale = np.abs(step.A) @ np.abs(x) + np.abs(step.B1 * u) + np.abs(step.W_per_curvature
                                                                         * kappa)
        assert np.all(np.abs(got - ref) <= RTOL * scale)


def test_the_result_does_not_depend_on_what_was_computed_before(sedan):
    # the node and vmpc-rerun must compute the same bits whatever durations came earlier
    model = ErrorDynamics(sedan).at_speed(13.9)
    a, b = ZohPropagator(model), ZohPropagator(model)
    ds = durations(a)
    first = [a.matrix(d).copy() for d in ds]
    for d in ds[::-1] + [0.0371, 0.5, 0.0004]:
        b.matrix(d)
    for d, m in zip(ds, first):
        np.testing.assert_array_equal(b.matrix(d), m)
        np.testing.assert_array_equal(ZohPropagator(model).matrix(d), m)


@pytest.mark.parametrize("speed", SPEEDS)
def test_step_is_a_power_of_two_within_the_taylor_range(sedan, speed):
    model = ErrorDynamics(sedan).at_speed(speed)
    p = ZohPropagator(model)
    assert math.frexp(p.h)[0] == 0.5                        # h = 2^e
    norm = np.abs(model.A).sum(axis=0).max()
    assert p.rho == pytest.approx(norm * p.h, rel=1e-15)
    assert MAX_RHO / 2 < p.rho <= MAX_RHO                    # the largest such power of two
    assert p.order == truncation_order(p.rho)


@pytest.mark.parametrize("rho", [0.5, 0.3, 0.26, 0.1])
def test_truncation_order_is_the_smallest_meeting_the_bound(rho):
    def bound(k):
        return rho ** k / math.factorial(k + 1) / (1.0 - rho / (k + 2))

    k = truncation_order(rho)
    assert bound(k) <= TRUNCATION < bound(k - 1)
    # the bound holds for the scalar series (exact rational arithmetic): the tail of e^rho past
    # order k, sum_{i > k} rho^i / i!, is at most rho times the bound (the state columns' case)
    r = Fraction(rho)
    tail = sum(r ** i / math.factorial(i) for i in range(k + 1, k + 40))
    assert float(tail) <= rho * bound(k)
    assert truncation_order(0.5) == 14


def test_taylor_terms_are_the_scaled_powers(sedan):
    G = generator(ErrorDynamics(sedan).at_speed(13.9)) * 1e-3
    for order in (1, 2, 3, 5, 14):
        terms = taylor_terms(G, order)
        assert terms.shape == (order + 1,) + G.shape
        for k in range(order + 1):
            ref = np.linalg.matrix_power(G, k) / math.factorial(k)
            np.testing.assert_allclose(terms[k], ref, rtol=1e-13, atol=1e-15 * np.abs(ref).max())


@pytest.mark.parametrize("bad", [-1e-3, math.nan, math.inf])
def test_a_duration_that_is_not_finite_and_non_negative_is_refused(sedan, bad):
    p = ZohPropagator(ErrorDynamics(sedan).at_speed(13.9))
    with pytest.raises(ValueError, match="finite duration >= 0"):
        p.matrix(bad)
    with pytest.raises(ValueError):
        truncation_order(0.0)
