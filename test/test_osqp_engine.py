"""The adapter around OSQP's compiled solver (vmpc_ros/core/osqp_engine.py).

On the installed osqp (requirements.txt's pin) the adapter's calls give what osqp's public API
gives for the same problem; an osqp of another version, or one whose OSQP object lacks the
private engine or one of its members, is refused at set-up with a message naming the version
and what is missing. A change of osqp's private API therefore fails here, not in a tick."""

from __future__ import annotations

import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from vmpc_ros.core.osqp_engine import SUPPORTED_VERSIONS, OsqpEngine, OsqpEngineError

REQUIREMENTS = Path(__file__).resolve().parents[1] / "requirements.txt"

# a small strictly convex QP: min 1/2 z'Pz + q'z, l <= A z <= u, whose bound z_1 <= 0.5 is active
P = np.array([[4.0, 1.0], [1.0, 2.0]])
Q = np.array([1.0, -3.0])
A = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
L = np.array([-1.0, -0.7, -0.7])
U = np.array([1.0, 0.7, 0.5])


def _setup() -> osqp.OSQP:
    solver = osqp.OSQP()
    solver.setup(P=sp.csc_matrix(np.triu(P)), q=Q.copy(), A=sp.csc_matrix(A), l=L.copy(),
                 u=U.copy(), eps_abs=1e-9, eps_rel=1e-9, max_iter=10000, polishing=True,
                 verbose=False)
    return solver


def test_the_pinned_osqp_is_a_supported_version():
    pin = re.search(r"^osqp==(\S+)$", REQUIREMENTS.read_text(), re.M).group(1)
    assert osqp.__version__ == pin
    assert ".".join(pin.split(".")[:2]) in SUPPORTED_VERSIONS


def test_the_engine_solves_as_the_public_api_does():
    public = _setup().solve()
    engine = OsqpEngine(_setup())
    assert engine.update_vectors(Q, L, U)
    engine.warm_start(np.zeros(2))
    status, iterations, objective, x = engine.solve()
    assert status == osqp.SolverStatus.OSQP_SOLVED == public.info.status_val
    assert iterations > 0
    np.testing.assert_allclose(x, public.x, atol=1e-8)
    assert objective == pytest.approx(public.info.obj_val, abs=1e-8)
    # independent: z_1 = 0.5 (active bound), z_0 = argmin 2 z_0^2 + z_0 (1 + 0.5) = -0.375
    np.testing.assert_allclose(x, [-0.375, 0.5], atol=1e-7)


def test_refused_vectors_are_reported():
    engine = OsqpEngine(_setup())
    assert not engine.update_vectors(Q, U + 1.0, U)  # l > u


def test_another_osqp_version_is_refused():
    with pytest.raises(OsqpEngineError, match=r"osqp 2\.0\.0 is installed; .* osqp==1\.1\.3"):
        OsqpEngine(_setup(), version="2.0.0")


def test_a_missing_private_engine_is_refused():
    with pytest.raises(OsqpEngineError, match=r"OSQP\._solver is missing"):
        OsqpEngine(osqp.OSQP())  # not set up: no engine yet
    stand_in = SimpleNamespace(_solver=SimpleNamespace(
        update_data_vec=None, warm_start=None, solve=None,
        info=SimpleNamespace(status_val=1, iter=1), solution=SimpleNamespace(x=[])))
    with pytest.raises(OsqpEngineError, match=r"lacks info\.obj_val"):
        OsqpEngine(stand_in)
    with pytest.raises(OsqpEngineError, match=r"lacks warm_start, solve"):
        OsqpEngine(SimpleNamespace(_solver=SimpleNamespace(update_data_vec=None, info=None,
                                                           solution=None)))
