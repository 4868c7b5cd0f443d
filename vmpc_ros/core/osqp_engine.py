"""The OSQP calls of one tick, behind one small class (pure, no rclpy).

`TrackingQp.solve` runs every control tick. osqp-python's public `OSQP.update` and `OSQP.solve`
add about 35 us a tick (argument checks, a derivative cache, a results namespace), so the tick
calls the compiled solver the `OSQP` object holds in its attribute `_solver` (an
`osqp.ext_builtin.OSQPSolver` in osqp 1.1): `update_data_vec(q=, l=, u=)` (0 when accepted),
`warm_start(x, y)`, `solve()`, `info` (`status_val`, `iter`, `obj_val`) and `solution.x`.

That attribute is not osqp's public API, so `OsqpEngine` checks, once at set-up, that the
installed osqp is a version it was written against (`SUPPORTED_VERSIONS`; requirements.txt pins
osqp==1.1.3) and that every member it calls is there, and raises `OsqpEngineError` naming the
version and what is missing otherwise. test/test_osqp_engine.py compares the engine's solution
with the public API's on the installed osqp.
"""

from __future__ import annotations

import numpy as np
import osqp

from vmpc_ros.errors import VmpcError

SUPPORTED_VERSIONS = ("1.1",)  # major.minor of osqp-python whose `_solver` the adapter calls
_ENGINE_MEMBERS = ("update_data_vec", "warm_start", "solve", "info", "solution")
_INFO_MEMBERS = ("status_val", "iter", "obj_val")


class OsqpEngineError(VmpcError, RuntimeError):
    """The installed osqp is not one whose solver engine this adapter can drive."""


def _major_minor(version: str) -> str:
    return ".".join(version.split(".")[:2])


class OsqpEngine:
    """The compiled solver of a set-up `osqp.OSQP` (its private `_solver`), version-checked."""

    def __init__(self, solver: osqp.OSQP, version: str | None = None):
        version = getattr(osqp, "__version__", "unknown") if version is None else version
        if _major_minor(version) not in SUPPORTED_VERSIONS:
            raise OsqpEngineError(
                f"osqp {version} is installed; vmpc_ros drives the solver engine of osqp "
                f"{' / '.join(SUPPORTED_VERSIONS)} (requirements.txt pins osqp==1.1.3): "
                "install that version")
        engine = getattr(solver, "_solver", None)
        missing = [m for m in _ENGINE_MEMBERS if not hasattr(engine, m)]
        if not missing:
            missing = [f"info.{m}" for m in _INFO_MEMBERS if not hasattr(engine.info, m)]
            if not hasattr(engine.solution, "x"):
                missing.append("solution.x")
        if engine is None or missing:
            raise OsqpEngineError(
                f"osqp {version}: the solver engine OSQP._solver "
                f"{'is missing' if engine is None else 'lacks ' + ', '.join(missing)} "
                "(set up the OSQP object first; requirements.txt pins osqp==1.1.3)")
        self._engine = engine

    def update_vectors(self, q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
        """New q, l, u; False when OSQP refuses them (e.g. l > u: it would re-solve the old
        problem)."""
        return self._engine.update_data_vec(q=q, l=lower, u=upper) == 0

    def warm_start(self, x: np.ndarray) -> None:
        self._engine.warm_start(x, None)

    def solve(self) -> tuple[int, int, float, np.ndarray]:
        """Solve; (OSQP status code, iterations, objective of OSQP's form, solution x)."""
        engine = self._engine
        engine.solve()
        info = engine.info
        return info.status_val, int(info.iter), float(info.obj_val), np.array(engine.solution.x)
