"""Exact ZOH propagation of the error model over any duration (the delay compensation's step).

Over a duration d with the input u and the path curvature kappa held, the ZOH step of eq. (18)
(`vmpc_ros.core.discretization`, B2 = 0) is the action of one matrix exponential:

    [x(d); u; kappa] = e^{G d} [x(0); u; kappa],   G = [[A, B, w], [0, 0, 0], [0, 0, 0]]

(w = `w_per_curvature`), whose first n rows are M(d) = [A_d, B1, W_d]. The delay compensation
needs it for a new d every tick (the odometry's age changes from tick to tick), so it is not
recomputed with a Pade approximant each time. Instead, per model, a step h = 2^e (a power of
two, so that j h is exact) is chosen with rho = ||A||_1 h <= 1/2, and with d = j h + delta
(j = floor(d / h), 0 <= delta < h):

    e^{G d} = e^{G j h} e^{G delta},   e^{G delta} = sum_{k=0}^{K} (G delta)^k / k! + R_K,

    M(d) = sum_{k=0}^{K} delta^k C_{j,k},   C_{j,k} = [e^{G j h}]_{rows 1..n} G^k / k!.

e^{G j h} comes from scipy.linalg.expm once per model and j (kept while the model is), so a
duration costs one polynomial in delta with matrix coefficients (a (K+1)-vector times a
(K+1) x n(n+2) matrix).

Truncation bound (G is block upper triangular: G^k = [[A^k, A^{k-1} b], [0, 0]] for k >= 1,
b = [B, w]):

    ||R_K, state columns||_1  <= rho^{K+1} / (K+1)! / (1 - rho / (K+2)),
    ||R_K, column of b_i||_1  <= ||b_i||_1 delta rho^K / (K+1)! / (1 - rho / (K+2)),

and K is the smallest order that makes rho^K / (K+1)! / (1 - rho/(K+2)) <= 2^-54 (K = 14 at
rho = 1/2): the truncation is below double rounding relative to the state columns and to each
input column's own scale (||b_i|| delta), and M(d) agrees with expm(G d)[:n] to rounding (the
tests compare it with scipy.linalg.expm at 1e-12 relative to each column's norm).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from vmpc_ros.core.model import ErrorModel

MAX_RHO = 0.5               # ||A||_1 h: the Taylor polynomial's range
TRUNCATION = 2.0 ** -54      # the truncation bound K is chosen for (relative, see above)
MAX_ORDER = 30
_MAX_TABLES = 256           # e^{G j h} kept per model (then the cache starts over)
_MAX_MATRICES = 32          # M(d) kept per model, by duration (repeated durations: a period)
_FACTORIALS = np.array([float(math.factorial(k)) for k in range(MAX_ORDER + 1)])


class ZohPropagator:
    """x(d) = A_d x + B1 u + W_d kappa of one model for any duration d >= 0 (module docstring).
    The result depends on (model, d) only, not on what was computed before."""

    def __init__(self, model: ErrorModel):
        n = model.num_states
        self.model = model
        self.num_states = n
        G = np.zeros((n + 2, n + 2))
        G[:n, :n] = model.A
        G[:n, n] = model.B
        G[:n, n + 1] = model.w_per_curvature
        self._G = G
        norm = float(np.abs(model.A).sum(axis=0).max())  # ||A||_1 > 0 (A has the 1s of eq. 11)
        self.h = 2.0 ** math.floor(math.log2(MAX_RHO / norm))
        self.rho = norm * self.h
        self.order = truncation_order(self.rho)
        self._powers = taylor_terms(G, self.order)
        self._k = np.arange(self.order + 1, dtype=float)
        self._tables: dict[int, np.ndarray] = {}   # j -> C_j as (K+1, n (n+2))
        self._matrices: dict[float, np.ndarray] = {}
        self._z = np.empty(n + 2)

    def _table(self, j: int) -> np.ndarray:
        c = self._tables.get(j)
        if c is None:
            n = self.num_states
            top = np.eye(n, n + 2) if j == 0 else expm(self._G * (j * self.h))[:n]
            if len(self._tables) >= _MAX_TABLES:
                self._tables.clear()
            c = self._tables[j] = (top @ self._powers).reshape(self.order + 1, -1)
        return c

    def matrix(self, duration: float) -> np.ndarray:
        """M(d) = [A_d, B1, W_d] ((n, n+2)) of the ZOH step of length `duration` (s, finite,
        >= 0; ValueError otherwise). Read-only: it may be shared by later calls."""
        m = self._matrices.get(duration)
        if m is not None:
            return m
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"a ZOH step needs a finite duration >= 0, got {duration!r} s")
        j = int(duration / self.h)   # exact: h is a power of two
        delta = duration - j * self.h
        m = (delta ** self._k @ self._table(j)).reshape(self.num_states, self.num_states + 2)
        m.flags.writeable = False
        if len(self._matrices) >= _MAX_MATRICES:
            self._matrices.clear()
        self._matrices[duration] = m
        return m

    def advance(self, x: np.ndarray, duration: float, command: float,
                curvature: float) -> np.ndarray:
        """x after `duration` s with the input held at `command` and the curvature at
        `curvature` (a new array)."""
        z, n = self._z, self.num_states
        z[:n] = x
        z[n] = command
        z[n + 1] = curvature
        return self.matrix(duration) @ z


def taylor_terms(G: np.ndarray, order: int) -> np.ndarray:
    """G^k / k! for k = 0..order, stacked ((order+1, m, m)); the powers by doubling (G^{i+p} =
    G^i G^p for all i <= p at once, a few stacked products instead of one per power)."""
    m = G.shape[0]
    powers = np.empty((order + 1, m, m))
    powers[0] = np.eye(m)
    powers[1] = G
    p = 1  # powers[0..p] are done
    while p < order:
        q = min(2 * p, order)
        np.matmul(powers[1:q - p + 1], powers[p], out=powers[p + 1:q + 1])
        p = q
    powers /= _FACTORIALS[: order + 1, None, None]
    return powers


def truncation_order(rho: float) -> int:
    """The smallest K with rho^K / (K+1)! / (1 - rho/(K+2)) <= TRUNCATION (module docstring)."""
    if not 0.0 < rho <= 2.0 * MAX_RHO:
        raise ValueError(f"rho = {rho!r} is out of (0, {2.0 * MAX_RHO:g}]")
    for k in range(1, MAX_ORDER + 1):
        if rho ** k / math.factorial(k + 1) / (1.0 - rho / (k + 2)) <= TRUNCATION:
            return k
    raise ValueError(f"no Taylor order up to {MAX_ORDER} reaches the bound at rho = {rho!r}")
