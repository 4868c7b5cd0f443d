"""The statuses of a controller step (`PathTrackingController.step`, `StepResult.status`).

A str-valued Enum: a status compares equal to its value and formats as it ("solved"), so the
diagnostics, traces and reports that carry it as text read the same.

| status                   | command                                                        |
|--------------------------|----------------------------------------------------------------|
| `solved`                 | the QP solution                                                |
| `solved_inaccurate`      | the QP solution (OSQP within its inaccurate tolerance, DAQP's  |
|                          | optimal-but-inexact exit)                                      |
| `invalid_state`          | fallback: the error state is not 4 (5) finite numbers          |
| `speed_out_of_range`     | fallback: speed <= 0, non-finite or above max_speed            |
| `invalid_curvature`      | fallback: curvature preview of the wrong length or not finite  |
| `invalid_previous_steer` | fallback: previous command not a finite real, or beyond 1.5 x  |
|                          | the steering limit (the controller's own last command is used) |
| `primal_infeasible`, `dual_infeasible`, `max_iter_reached`, `time_limit_reached`,           |
| `non_convex`, `interrupted`, `unsolved`, `unknown`: fallback, the QP solver (OSQP or DAQP, |
| `vmpc_ros.core.qp_engines`) gave no usable solution                                         |
| `solver_error`           | fallback: the QP data was refused or its set-up failed         |

The fallback holds the previous steering, moved back inside the steering and rate limits.
"""

from __future__ import annotations

from enum import StrEnum


class StepStatus(StrEnum):
    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    INVALID_STATE = "invalid_state"
    SPEED_OUT_OF_RANGE = "speed_out_of_range"
    INVALID_CURVATURE = "invalid_curvature"
    INVALID_PREVIOUS_STEER = "invalid_previous_steer"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    MAX_ITER_REACHED = "max_iter_reached"
    TIME_LIMIT_REACHED = "time_limit_reached"
    NON_CONVEX = "non_convex"
    INTERRUPTED = "interrupted"
    UNSOLVED = "unsolved"
    UNKNOWN = "unknown"
    SOLVER_ERROR = "solver_error"

    @property
    def solution_used(self) -> bool:
        """True for the statuses whose command is the QP solution."""
        return self in _SOLVED


_SOLVED = frozenset({StepStatus.SOLVED, StepStatus.SOLVED_INACCURATE})
