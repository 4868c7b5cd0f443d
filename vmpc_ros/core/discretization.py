"""Exact ZOH and FOH discretization of the error model, unified form of eq. (18).

Over one step of length T the input is held (ZOH, eq. 14) or ramps linearly (FOH, eq. 15 with the
erratum u(t) = u(kT) + u'(kT)(t - kT)), and the disturbance W is constant:

    x(k+1) = A_d x(k) + B1 u(k) + B2 u(k+1) + W_d                                   (18)

with, for u(t) = u_k (1 - t/T) + u_{k+1} t/T (eq. 13 integrated),

    A_d = e^{AT},  F1 = int_0^T e^{A tau} d tau B,  F2 = int_0^T e^{A tau} (T - tau) d tau B,
    ZOH: B1 = F1,          B2 = 0
    FOH: B1 = F1 - F2/T,   B2 = F2/T          (so B1 + B2 = F1, the ZOH input matrix)
    W_d = int_0^T e^{A tau} d tau w.

All of them come from one matrix exponential (Van Loan): with the generator

    G = [[A, B, w, 0],        z = [x, a, c, b]:  x' = A x + B a + w c,
         [0, 0, 0, 1],                           a' = b (a = u_k + b t), c' = 0, b' = 0,
         [0, 0, 0, 0],
         [0, 0, 0, 0]]

e^{GT} holds A_d, F1 (column a), W_d (column c) and F2 (column b). The same block computation
serves the model with the steering lag (n = 5 states, `vmpc_ros.core.model`): one
(n + 3) x (n + 3) exponential.

`discretize_series` keeps the paper's truncated series of eqs. (16)-(17) for comparison only
(it diverges where ||A T|| is large: at 1 m/s with T = 0.1 s, order 8 is off by 4e3):
A_d = sum_k (AT)^k/k!, F1 = sum_k A^k B T^{k+1}/(k+1)!, B2(FOH) = sum_k A^k B T^{k+1}/(k+2)!,
B1(FOH) = sum_k A^k B T^{k+1}/(k! (k+2)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from vmpc_ros.core.model import ErrorModel
from vmpc_ros.core.schedule import FOH, ZOH, Step


@dataclass(frozen=True)
class DiscreteStep:
    """One step of eq. (18); `W_per_curvature` times the step's curvature gives W_d."""

    dt: float
    hold: str
    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    W_per_curvature: np.ndarray


def discretize(model: ErrorModel, step: Step) -> DiscreteStep:
    """Exact discretization of one step through a single (n+3)x(n+3) matrix exponential."""
    T = step.dt
    n = model.num_states
    G = np.zeros((n + 3, n + 3))
    G[:n, :n] = model.A
    G[:n, n] = model.B
    G[:n, n + 1] = model.w_per_curvature
    G[n, n + 2] = 1.0
    E = expm(G * T)
    Ad = E[:n, :n]
    F1 = E[:n, n]
    Wd = E[:n, n + 1]
    if step.hold == ZOH:
        B1, B2 = F1, np.zeros(n)
    else:
        B2 = E[:n, n + 2] / T
        B1 = F1 - B2
    return DiscreteStep(T, step.hold, Ad, B1, B2, Wd)


def discretize_series(model: ErrorModel, step: Step, order: int) -> DiscreteStep:
    """The paper's truncated series, eqs. (16) (ZOH) and (17) (FOH), up to (AT)^order."""
    if order < 1:
        raise ValueError(f"series order must be >= 1, got {order}")
    T, A, B, w = step.dt, model.A, model.B, model.w_per_curvature
    n = model.num_states
    Ad = np.eye(n)
    F1 = np.zeros(n)
    Wd = np.zeros(n)
    B1f = np.zeros(n)
    B2f = np.zeros(n)
    Ak = np.eye(n)  # A^k
    for k in range(order + 1):
        if k >= 1:
            Ad = Ad + Ak * T**k / math.factorial(k)
        if k <= order - 1:  # eq. (16): terms up to A^{order-1} B T^order / order!
            F1 = F1 + Ak @ B * T ** (k + 1) / math.factorial(k + 1)
            Wd = Wd + Ak @ w * T ** (k + 1) / math.factorial(k + 1)
        # eq. (17): terms up to A^order B T^{order+1}
        B1f = B1f + Ak @ B * T ** (k + 1) / (math.factorial(k) * (k + 2))
        B2f = B2f + Ak @ B * T ** (k + 1) / (math.factorial(k + 1) * (k + 2))
        Ak = Ak @ A
    if step.hold == ZOH:
        return DiscreteStep(T, ZOH, Ad, F1, np.zeros(n), Wd)
    return DiscreteStep(T, FOH, Ad, B1f, B2f, Wd)
