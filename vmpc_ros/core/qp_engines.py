"""The QP solvers of the tracking QP behind one small interface (pure, no rclpy).

`TrackingQp` (vmpc_ros/core/qp.py) states its problem of eqs. (23)-(25) once, densely, in
OSQP's form

    min 1/2 z'Pz + q'z   subject to   l <= A z <= u,

with the constraint rows [increments (nc) | steering (nc) | outputs up, lo | slack (1)], the
increment rows and the slack row being bounds on single variables (an identity column each).
An engine (`QpEngine`) takes the matrices when they change (`set_matrices`, a new speed) and
solves for new vectors every tick (`solve`), returning the step's status
(`vmpc_ros.core.status.StepStatus`), its iterations, the objective 1/2 z'Pz + q'z and z:

- `OsqpQpEngine` (qp_solver `osqp`): OSQP's ADMM on the CSC pattern fixed at set-up, driven
  through its compiled solver (`vmpc_ros.core.osqp_engine.OsqpEngine`), warm-started from the
  caller's guess (the previous solution shifted by one move).
- `DaqpQpEngine` (qp_solver `daqp`): DAQP's dual active-set method on the dense problem
  (`daqp.Model`: one factorization per `set_matrices`, a vector update and a solve per tick);
  `TrackingQp` then puts the increment and slack rows first (`bounds_first`): they are DAQP's
  simple bounds (the first entries of its bound vectors), the others its general rows. It
  warm-starts from its own working set of the previous solve (the active constraints), so the
  caller's guess is not used. An exact
  active-set solution: it agrees with OSQP's within OSQP's tolerance (test/test_qp_engines.py).

Statuses: OSQP's as in `_OSQP_STATUS`; DAQP's exit flags 1 (optimal), 2 (optimal with soft
slack) -> solved, 4 (optimal, inexact) -> solved_inaccurate, -1 -> primal_infeasible,
-3 (unbounded) -> dual_infeasible, -4 (iteration limit) -> max_iter_reached, -5 ->
non_convex, -7 -> time_limit_reached, -2 (cycling), -6 -> unsolved, -8 -> solver_error;
vectors an engine refuses (OSQP: l > u) -> solver_error. An engine never raises in `solve` for
finite data; the controller catches ValueError and ArithmeticError around it anyway.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import osqp
import scipy.sparse as sp

from vmpc_ros.core.osqp_engine import OsqpEngine
from vmpc_ros.core.params import QP_SOLVERS
from vmpc_ros.core.status import StepStatus
from vmpc_ros.errors import VmpcError

_OSQP_STATUS = {
    osqp.SolverStatus.OSQP_SOLVED: StepStatus.SOLVED,
    osqp.SolverStatus.OSQP_SOLVED_INACCURATE: StepStatus.SOLVED_INACCURATE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE: StepStatus.PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE: StepStatus.PRIMAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE: StepStatus.DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_DUAL_INFEASIBLE_INACCURATE: StepStatus.DUAL_INFEASIBLE,
    osqp.SolverStatus.OSQP_MAX_ITER_REACHED: StepStatus.MAX_ITER_REACHED,
    osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED: StepStatus.TIME_LIMIT_REACHED,
    osqp.SolverStatus.OSQP_NON_CVX: StepStatus.NON_CONVEX,
    osqp.SolverStatus.OSQP_SIGINT: StepStatus.INTERRUPTED,
    osqp.SolverStatus.OSQP_UNSOLVED: StepStatus.UNSOLVED,
}
_DAQP_STATUS = {
    1: StepStatus.SOLVED, 2: StepStatus.SOLVED, 4: StepStatus.SOLVED_INACCURATE,
    -1: StepStatus.PRIMAL_INFEASIBLE, -2: StepStatus.UNSOLVED, -3: StepStatus.DUAL_INFEASIBLE,
    -4: StepStatus.MAX_ITER_REACHED, -5: StepStatus.NON_CONVEX, -6: StepStatus.UNSOLVED,
    -7: StepStatus.TIME_LIMIT_REACHED, -8: StepStatus.SOLVER_ERROR,
}


class QpEngineError(VmpcError, RuntimeError):
    """The chosen QP solver cannot be used (its package is missing)."""


class QpEngine(Protocol):
    """What `TrackingQp` needs of a solver (module docstring)."""

    uses_warm_start: bool  # False: `solve` ignores `warm` (the caller need not compute it)

    def set_matrices(self, P: np.ndarray, A: np.ndarray) -> None:
        """New P (dense, symmetric; the upper triangle is read) and A (dense, all rows)."""

    def solve(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              warm: np.ndarray) -> tuple[StepStatus, int, float, np.ndarray]:
        """(status, iterations, 1/2 z'Pz + q'z, z) for the vectors (`warm`: a guess of z)."""


class OsqpQpEngine:
    """OSQP on the fixed sparsity patterns `p_pattern` (upper triangle) and `a_pattern`."""

    uses_warm_start = True

    def __init__(self, p_pattern: np.ndarray, a_pattern: np.ndarray, q: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray, *, eps_abs: float, eps_rel: float,
                 max_iter: int, polish: bool, check_termination: int):
        self._p_rows, self._p_cols = _csc_order(p_pattern)
        self._a_rows, self._a_cols = _csc_order(a_pattern)
        nz = p_pattern.shape[0]
        # placeholder values with the full pattern for set-up (pattern entries must be non-zero)
        a_setup = np.where(a_pattern, 1.0, 0.0)
        p_setup = np.where(p_pattern, 1.0, 0.0) + np.eye(nz) * nz
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=_csc(p_setup, self._p_rows, self._p_cols), q=q,
            A=_csc(a_setup, self._a_rows, self._a_cols), l=lower, u=upper,
            eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter,
            polishing=polish, warm_starting=True, verbose=False,
            adaptive_rho_interval=25, check_termination=check_termination,
        )
        # the tick's calls (core/osqp_engine.py: the public update/solve cost ~35 us a tick)
        self._engine = OsqpEngine(self._solver)

    def set_matrices(self, P: np.ndarray, A: np.ndarray) -> None:
        self._solver.update(Px=P[self._p_rows, self._p_cols], Ax=A[self._a_rows, self._a_cols])

    def solve(self, q, lower, upper, warm):
        engine = self._engine
        if not engine.update_vectors(q, lower, upper):
            # OSQP refused the vectors (e.g. l > u): it would silently re-solve the old problem
            return StepStatus.SOLVER_ERROR, 0, math.nan, np.full(q.size, np.nan)
        engine.warm_start(warm)
        status_val, iterations, obj_val, z = engine.solve()
        return _OSQP_STATUS.get(status_val, StepStatus.UNKNOWN), iterations, obj_val, z


class DaqpQpEngine:
    """DAQP on the dense problem whose first `num_bounds` rows bound one variable each, in the
    variables' order (`bounds_first`; module docstring)."""

    uses_warm_start = False  # DAQP starts from its own working set of the previous solve

    def __init__(self, num_bounds: int, num_rows: int, *, max_iter: int):
        try:
            import daqp  # only when chosen: the osqp default does not need it installed
        except ImportError as exc:
            raise QpEngineError(f"qp_solver daqp needs the Python package daqp ({exc}): "
                                "pip install daqp==0.11.0 (README \"Deployment\"), or "
                                "qp_solver osqp") from None
        self._daqp = daqp
        self._nz = int(num_bounds)
        self._max_iter = int(max_iter)
        self._model = None  # set up with the first matrices
        self._H = np.empty((self._nz, self._nz))
        self._A = np.empty((num_rows - self._nz, self._nz))

    def set_matrices(self, P: np.ndarray, A: np.ndarray) -> None:
        # the upper triangle, mirrored (as OSQP reads P); the general rows of A
        np.copyto(self._H, np.triu(P) + np.triu(P, 1).T)
        np.copyto(self._A, A[self._nz:])
        if self._model is None:
            model = self._daqp.Model()
            model.settings = {"iter_limit": self._max_iter}
            m = self._nz + self._A.shape[0]
            exitflag, _ = model.setup(self._H, np.zeros(self._nz), self._A, np.ones(m),
                                      -np.ones(m))
            if exitflag < 0:
                raise ArithmeticError(f"DAQP set-up failed (exit flag {exitflag})")
            self._model = model
        elif self._model.update(H=self._H, A=self._A) < 0:
            self._model = None
            raise ArithmeticError("DAQP refused the new matrices")

    def solve(self, q, lower, upper, warm):
        model = self._model
        if model is None or model.update(f=q, bupper=upper, blower=lower) < 0:
            return StepStatus.SOLVER_ERROR, 0, math.nan, np.full(q.size, np.nan)
        z, fval, exitflag, info = model.solve()
        return (_DAQP_STATUS.get(exitflag, StepStatus.UNKNOWN), int(info["iterations"]),
                float(fval), z)


def bounds_first(name: str) -> bool:
    """Whether engine `name` wants the rows that bound one variable each first."""
    return name == "daqp"


def make_engine(name: str, p_pattern: np.ndarray, a_pattern: np.ndarray, q: np.ndarray,
                lower: np.ndarray, upper: np.ndarray, *, eps_abs: float, eps_rel: float,
                max_iter: int, polish: bool, check_termination: int) -> QpEngine:
    """The engine `name` (one of QP_SOLVERS) for a problem of these patterns (rows in the
    order `bounds_first(name)` says)."""
    if name == "osqp":
        return OsqpQpEngine(p_pattern, a_pattern, q, lower, upper, eps_abs=eps_abs,
                            eps_rel=eps_rel, max_iter=max_iter, polish=polish,
                            check_termination=check_termination)
    if name == "daqp":
        return DaqpQpEngine(p_pattern.shape[0], a_pattern.shape[0], max_iter=max_iter)
    raise ValueError(f"qp_solver = {name!r} is not one of {', '.join(QP_SOLVERS)}")


def _csc_order(pattern: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the True entries of `pattern` in CSC (column-major) order."""
    cols, rows = np.nonzero(pattern.T)
    return rows, cols


def _csc(dense: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> sp.csc_matrix:
    m = sp.csc_matrix((dense[rows, cols], (rows, cols)), shape=dense.shape)
    m.sort_indices()
    return m
