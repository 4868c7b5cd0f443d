"""The tracking QP of eqs. (23)-(25), set up once in its solver and updated every tick.

Decision vector z = [dU; eps]: the Nc steering increments and the relaxation factor (slack).
With the prediction Y = Y_free + Theta dU of eq. (22) (Y_free = Psi [x0; u_prev] + Gamma kappa)
and the output reference Y_ref (eta_ref of eq. 23), the cost

    J = sum_i ||eta_i - eta_ref,i||_Q^2 + sum_i R du_i^2 + rho eps^2

is, in the form 1/2 z'Pz + q'z + const (OSQP's and DAQP's), with Y_dev = Y_free - Y_ref,

    P = 2 blockdiag(Theta' Q Theta + R I, rho),   q = 2 [Theta' Q Y_dev; 0],
    const = Y_dev' Q Y_dev.

Constraints (eq. 24), rows of l <= A z <= u:

    increments   -rate dt_i          <= du_i                       <= rate dt_i
                 (the solver sees v_i = du_i / (rate dt_i) in [-1, 1]: the increments are
                 scaled to their bounds, which OSQP's convergence needs)
    steering     -u_max - u_prev     <= du_0 + ... + du_i           <= u_max - u_prev
                 (u_max relaxed to |u_prev| - (reach of the rate bounds up to move i) when
                 u_prev lies beyond it, e.g. after a speed-dependent bound tightened, so
                 that the rows stay feasible)
    outputs      (Theta_o dU)/b_o - eps <= 1 - Y_free,o / b_o     (one row per output)
                 (Theta_o dU)/b_o + eps >= -1 - Y_free,o / b_o    (one row per output)
    slack        0 <= eps <= eps_max

The output rows are scaled by their bounds b_o (e_y, e_phi), so the relaxation factor is a
fraction of the bound and one factor serves both outputs: the outputs stay within b (1 + eps).
(The paper's printed A_qp omits the slack column, which would leave eps without any effect; here
it softens the output constraints as Section 3.4 describes.) If the outputs cannot be brought
within b (1 + eps_max) the QP is infeasible and the controller falls back. The increment bound
is a rate limit times the step length dt_i of each move.

The solver is an engine of vmpc_ros/core/qp_engines.py (`QpSettings.engine`, the controller's
`qp_solver`): OSQP on a sparsity pattern fixed at set-up (taken from the structure of Theta), or
DAQP on the dense matrices (the rows then ordered [increments, slack, steering, outputs]: the
single-variable bounds first). P and A depend on the speed only (through Theta):
`set_prediction` passes their new values (one refactorization) when the controller
re-linearizes; every tick `solve` passes only the vectors (`q`, `l`, `u`) for the new state,
curvature and previous command. OSQP warm-starts from the previous solution shifted by one move,
DAQP from its previous working set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vmpc_ros.core.qp_engines import bounds_first, make_engine
from vmpc_ros.core.status import StepStatus

INFINITY = 1e30  # OSQP_INFTY (DAQP's infinity too)
_sum = np.add.reduce  # ndarray.sum without its Python wrapper


@dataclass(frozen=True)
class QpWeights:
    lateral_error: float
    heading_error: float
    steer_increment: float
    slack: float
    # per prediction point: a factor on Q (1 everywhere = the paper's sum over points; the
    # step length / control period = the cost integrated over time)
    point_factors: np.ndarray | None = None


@dataclass(frozen=True)
class QpLimits:
    steer_angle: float
    increment: np.ndarray  # (Nc,) bound of each |du_i| (rate x step length)
    lateral_error: float
    heading_error: float
    slack_max: float


@dataclass(frozen=True)
class QpSolution:
    status: StepStatus
    accepted: bool
    increments: np.ndarray  # (Nc,) du; NaN-free only when accepted
    slack: float            # eps: the predicted outputs stay within b (1 + slack)
    objective: float        # J of eq. (23), including the constant term
    iterations: int


@dataclass(frozen=True)
class QpSettings:
    eps_abs: float = 1e-5
    eps_rel: float = 1e-5
    max_iter: int = 200
    polish: bool = False
    check_termination: int = 5  # iterations between OSQP's convergence checks
    engine: str = "osqp"        # the solver (vmpc_ros.core.qp_engines.QP_SOLVERS)


class TrackingQp:
    """One solver instance (OSQP or DAQP, `QpSettings.engine`) for one (Np, Nc) layout;
    `solve` is called once per tick."""

    def __init__(self, theta_pattern: np.ndarray, weights: QpWeights, limits: QpLimits,
                 settings: QpSettings = QpSettings()):
        n_out, nc = theta_pattern.shape
        self.nc = nc
        self.n_out = n_out
        self.weights = weights
        self.limits = limits
        nz = nc + 1
        m = 2 * nc + 2 * n_out + 1
        if bounds_first(settings.engine):
            # [increments | slack | steering | outputs up | outputs lo]: the rows that bound one
            # variable each first, in the variables' order (DAQP's simple bounds)
            r_inc, r_slack, r_steer = 0, nc, nc + 1
        else:
            # [increments | steering | outputs up | outputs lo | slack]
            r_inc, r_steer, r_slack = 0, nc, m - 1
        r_up = r_steer + nc
        r_lo = r_up + n_out
        self._rows = slice(r_up, r_lo), slice(r_lo, r_lo + n_out)
        self._r_slack = r_slack
        A = np.zeros((m, nz))
        A[r_inc:r_inc + nc, :nc] = np.eye(nc)
        A[r_steer:r_up, :nc] = np.tril(np.ones((nc, nc)))
        A[r_up:r_lo, nc] = -1.0
        A[r_lo:r_lo + n_out, nc] = 1.0
        A[r_slack, nc] = 1.0
        pattern = A != 0.0
        pattern[r_up:r_lo, :nc] = theta_pattern
        pattern[r_lo:r_lo + n_out, :nc] = theta_pattern
        self._A = A
        p_pattern = np.zeros((nz, nz), dtype=bool)
        p_pattern[:nc, :nc] = np.triu(np.ones((nc, nc), dtype=bool))
        p_pattern[nc, nc] = True
        self._P = np.zeros((nz, nz))
        self._m = m
        self._r_steer = slice(r_steer, r_up)
        self._l = np.full(m, -INFINITY)
        self._u = np.full(m, INFINITY)
        self._q = np.zeros(nz)
        self.set_weights(weights)
        self.set_limits(limits)
        self._engine = make_engine(
            settings.engine, p_pattern, pattern, self._q, self._l, self._u,
            eps_abs=settings.eps_abs, eps_rel=settings.eps_rel, max_iter=settings.max_iter,
            polish=settings.polish, check_termination=settings.check_termination)
        # views of the vectors that change every tick
        self._q_moves = self._q[:nc]
        self._u_up, self._l_lo = self._u[self._rows[0]], self._l[self._rows[1]]
        self._l_steer, self._u_steer = self._l[self._r_steer], self._u[self._r_steer]
        self._v_prev = np.zeros(nz)   # last solution (scaled increments, slack)
        self._ws = np.zeros(nz)       # warm-start buffer
        self._yf_n = np.zeros(n_out)  # Y_free / b

    # -- tuning (between ticks) ---------------------------------------------------------------

    def set_weights(self, weights: QpWeights) -> None:
        self.weights = weights
        self._q_out = np.tile([weights.lateral_error, weights.heading_error], self.n_out // 2)
        if weights.point_factors is not None:
            self._q_out = self._q_out * np.repeat(weights.point_factors, 2)
        self._P[self.nc, self.nc] = 2.0 * weights.slack

    def set_limits(self, limits: QpLimits) -> None:
        if limits.increment.shape != (self.nc,):
            raise ValueError(
                f"increment bounds need shape ({self.nc},), got {limits.increment.shape}")
        self.limits = limits
        nc = self.nc
        # the solver works in scaled increments du = D v, D = diag(increment bounds), |v| <= 1
        self._scale = limits.increment.copy()
        self._reach = np.cumsum(self._scale)
        self._shift_ratio = self._scale[1:] / self._scale[:-1]  # v_{i+1} -> v_i of the next tick
        self._l[:nc] = -1.0
        self._u[:nc] = 1.0
        self._A[self._r_steer, :nc] = np.tril(np.ones((nc, nc))) * self._scale
        self._l[self._r_slack] = 0.0
        self._u[self._r_slack] = limits.slack_max
        self._inv_bound = 1.0 / np.tile([limits.lateral_error, limits.heading_error],
                                        self.n_out // 2)

    # -- per tick -------------------------------------------------------------------------------

    def set_prediction(self, theta: np.ndarray) -> None:
        """New Theta (a new speed): refresh P and A in the solver (a refactorization)."""
        nc = self.nc
        theta = theta * self._scale                        # Theta D: response to v
        self._theta_q2 = 2.0 * theta.T * self._q_out       # 2 D Theta' Q
        P = self._P
        P[:nc, :nc] = self._theta_q2 @ theta
        P[:nc, :nc].flat[:: nc + 1] += 2.0 * self.weights.steer_increment * self._scale**2
        theta_n = theta * self._inv_bound[:, None]
        up, lo = self._rows
        A = self._A
        A[up, :nc] = theta_n
        A[lo, :nc] = theta_n
        self._engine.set_matrices(P, A)

    def solve(self, y_free: np.ndarray, u_prev: float,
              y_ref: np.ndarray | None = None) -> QpSolution:
        """Solve for the current free response (Theta from the last `set_prediction`); the cost
        tracks `y_ref` (eta_ref of eq. 23, zero when None), the bounds apply to the outputs."""
        nc = self.nc
        y_dev = y_free if y_ref is None else y_free - y_ref
        np.matmul(self._theta_q2, y_dev, out=self._q_moves)   # 2 D Theta' Q Y_dev
        const = float(y_dev @ (self._q_out * y_dev))
        yf_n = np.multiply(y_free, self._inv_bound, out=self._yf_n)
        np.subtract(1.0, yf_n, out=self._u_up)
        np.subtract(-1.0, yf_n, out=self._l_lo)
        steer_angle = self.limits.steer_angle
        if abs(u_prev) > steer_angle:
            steer_angle = np.maximum(steer_angle, abs(u_prev) - self._reach)
        self._l_steer[:] = -steer_angle - u_prev
        self._u_steer[:] = steer_angle - u_prev
        ws = self._ws
        if self._engine.uses_warm_start:
            # warm start: the previous (scaled) solution shifted by one move
            prev = self._v_prev
            np.multiply(prev[1:nc], self._shift_ratio, out=ws[: nc - 1])
            ws[nc - 1] = 0.0
            ws[nc] = prev[nc]
        status, iterations, obj_val, v = self._engine.solve(self._q, self._l, self._u, ws)
        if status is StepStatus.SOLVER_ERROR:
            # the engine refused the vectors (e.g. l > u): nothing was solved
            return QpSolution(status=status, accepted=False, increments=np.full(nc, np.nan),
                              slack=math.nan, objective=math.nan, iterations=0)
        finite = math.isfinite(float(_sum(v)))
        # after a failed tick OSQP's last iterate is still the best warm start: a hard tick
        # (e.g. a large initial offset) that ran out of iterations converges in the next ones
        self._v_prev = v if finite else np.zeros(nc + 1)
        if not (finite and status.solution_used):
            return QpSolution(status=status, accepted=False, increments=np.full(nc, np.nan),
                              slack=math.nan, objective=math.nan, iterations=iterations)
        return QpSolution(status=status, accepted=True, increments=v[:nc] * self._scale,
                          slack=float(v[nc]), objective=obj_val + const, iterations=iterations)

