"""The QP solvers behind `TrackingQp` (vmpc_ros/core/qp_engines.py): osqp and daqp.

Reference values: closed forms of small QPs (the unconstrained minimizer -P^-1 q; with one
bound active, the minimizer over the remaining variable), OSQP run to a tight tolerance with
polishing on the QPs the node's tick builds (recorded from the in-process sensed loop on the
double-lane road at 50 km/h and the highway at 100 km/h), and the closed-loop tolerances the
OSQP controller is held to in test_sim.py (the paper's Section 4.1 bound of 0.038 m).

Tolerances: DAQP's solution is exact up to rounding (primal tolerance 1e-6 on the constraints);
against OSQP at 1e-10 with polishing the increments agree within 1e-7 rad. The default OSQP
(eps 1e-5, no polishing) stops on its residuals, so its increments agree with DAQP's only
within 2e-4 rad (measured: at most 7.1e-5 rad for a cold-started OSQP on the recorded highway
QPs; 1.7e-6 rad for the warm-started OSQP of the running loop).
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np
import pytest

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import ConfigError, config_dir, load_controller
from vmpc_ros.core.qp import QpSettings, TrackingQp
from vmpc_ros.core.qp_engines import DaqpQpEngine, OsqpQpEngine
from vmpc_ros.core.status import StepStatus

# min 1/2 z'Pz + q'z; rows: z_0 in [-0.7, 0.7], z_1 in [-0.7, 0.5] (the bounds first, in the
# variables' order, as DAQP wants them), then -1 <= z_0 + z_1 <= 1
P = np.array([[4.0, 1.0], [1.0, 2.0]])
Q = np.array([1.0, -3.0])
A = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
L = np.array([-0.7, -0.7, -1.0])
U = np.array([0.7, 0.5, 1.0])
BIG = np.full(3, 1e3)


def engines(max_iter: int = 10000):
    osqp_engine = OsqpQpEngine(np.triu(np.ones((2, 2), dtype=bool)), A != 0.0, Q.copy(),
                               L.copy(), U.copy(), eps_abs=1e-10, eps_rel=1e-10,
                               max_iter=max_iter, polish=True, check_termination=5)
    daqp_engine = DaqpQpEngine(2, 3, max_iter=max_iter)
    for e in (osqp_engine, daqp_engine):
        e.set_matrices(P, A)
    return {"osqp": osqp_engine, "daqp": daqp_engine}


@pytest.mark.parametrize("name", ["osqp", "daqp"])
def test_unconstrained_quadratic_and_an_active_bound_in_closed_form(name):
    engine = engines()[name]
    status, iterations, objective, z = engine.solve(Q, -BIG, BIG, np.zeros(2))
    z_ref = -np.linalg.solve(P, Q)  # [-5/7, 13/7]: no bound active with these wide bounds
    assert status is StepStatus.SOLVED
    np.testing.assert_allclose(z, z_ref, atol=1e-8)
    assert objective == pytest.approx(0.5 * z_ref @ P @ z_ref + Q @ z_ref, abs=1e-8)
    status, iterations, objective, z = engine.solve(Q, L, U, np.zeros(2))
    # z_1 <= 0.5 active: z_0 = argmin 2 z_0^2 + z_0 (1 + 0.5) = -0.375
    assert status is StepStatus.SOLVED
    np.testing.assert_allclose(z, [-0.375, 0.5], atol=1e-7)
    assert objective == pytest.approx(2 * 0.375**2 - 0.375 * 1.5 + 0.25 - 1.5, abs=1e-8)


@pytest.mark.parametrize("name", ["osqp", "daqp"])
def test_an_infeasible_qp_is_reported_and_the_next_feasible_one_solved(name):
    engine = engines()[name]
    # z_0 + z_1 >= 1.5 with z_0 <= 0.7, z_1 <= 0.5: empty
    lower, upper = L.copy(), U.copy()
    lower[2], upper[2] = 1.5, 2.0
    status, _, _, _ = engine.solve(Q, lower, upper, np.zeros(2))
    assert status is StepStatus.PRIMAL_INFEASIBLE
    assert not status.solution_used
    status, _, _, z = engine.solve(Q, L, U, np.zeros(2))
    assert status is StepStatus.SOLVED
    np.testing.assert_allclose(z, [-0.375, 0.5], atol=1e-7)


def test_daqp_iteration_cap_is_max_iter_reached():
    # from a cold start DAQP needs two active-set changes (one bound added) here
    engine = engines(max_iter=1)["daqp"]
    status, _, _, _ = engine.solve(Q, L, U, np.zeros(2))
    assert status is StepStatus.MAX_ITER_REACHED


def test_daqp_refuses_nothing_before_its_matrices_and_says_solver_error():
    engine = DaqpQpEngine(2, 3, max_iter=100)
    status, iterations, objective, z = engine.solve(Q, L, U, np.zeros(2))
    assert status is StepStatus.SOLVER_ERROR and iterations == 0 and np.isnan(z).all()


def test_unknown_qp_solver_is_refused_naming_the_choices(tmp_path):
    text = (config_dir() / "controller.yaml").read_text().replace("qp_solver: osqp",
                                                               "qp_solver: qpoases")
    bad = tmp_path / "controller.yaml"
    bad.write_text(text)
    with pytest.raises(ConfigError, match=r"controller.yaml: solver.qp_solver = 'qpoases' is "
                                          r"not one of 'osqp', 'daqp'"):
        load_controller(bad)


# -- the QPs the tick builds ----------------------------------------------------------------

def _recorded_qps(road: str, speed_kmh: float, seconds: float = 3.0) -> list[dict]:
    """Every QP a CommandLoop (config/'s params files) solves on `road` in the sensed loop."""
    from vmpc_ros.evaluation.graph_params import graph_setup
    from vmpc_ros.sim.scenarios import built_in
    from vmpc_ros.sim.sensed_loop import run_sensed_loop

    records = []
    solve, set_prediction = TrackingQp.solve, TrackingQp.set_prediction

    def recording(self, y_free, u_prev, y_ref=None):
        records.append({"theta": self.recorded_theta, "qp": self,
                        "args": (y_free.copy(), u_prev, None if y_ref is None else y_ref.copy())})
        return solve(self, y_free, u_prev, y_ref)

    def keeping(self, theta):
        self.recorded_theta = theta.copy()
        return set_prediction(self, theta)

    cfg = config_dir()
    setup = graph_setup(cfg / "chassis_sim.yaml", cfg / "localization_bridge.yaml",
                        cfg / "vmpc_controller.yaml", {"chassis_sim": {"plant": "st"}})
    path = built_in(road).path
    TrackingQp.solve, TrackingQp.set_prediction = recording, keeping
    try:
        run_sensed_loop(setup.make_loop(), setup.make_localizer(), setup.make_plant(), path,
                        np.full(path.x.shape, speed_kmh / 3.6), sensing=setup.sensing,
                        max_time=seconds)
    finally:
        TrackingQp.solve, TrackingQp.set_prediction = solve, set_prediction
    return records


def _solve_fresh(record: dict, settings: QpSettings):
    """The recorded QP solved by a new TrackingQp of the same layout with `settings`."""
    src = record["qp"]
    qp = TrackingQp(np.ones((src.n_out, src.nc), dtype=bool), src.weights, src.limits, settings)
    qp.set_prediction(record["theta"])
    return qp.solve(*record["args"])


@pytest.mark.parametrize("road, speed_kmh", [("double_lane", 50.0), ("highway", 100.0)])
def test_daqp_solves_the_recorded_qps_as_a_tight_osqp_does(road, speed_kmh):
    records = _recorded_qps(road, speed_kmh)
    assert len(records) > 100
    tight = QpSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=100000, polish=True)
    default = QpSettings()
    worst_tight = worst_default = 0.0
    for record in records[::5]:
        d = _solve_fresh(record, dataclasses.replace(default, engine="daqp"))
        o = _solve_fresh(record, tight)
        od = _solve_fresh(record, default)
        assert d.status == "solved" and o.status == "solved"
        worst_tight = max(worst_tight, float(np.max(np.abs(d.increments - o.increments))))
        assert d.objective == pytest.approx(o.objective, rel=1e-7, abs=1e-9)
        assert d.slack == pytest.approx(o.slack, abs=1e-7)
        if od.accepted:
            worst_default = max(worst_default,
                                float(np.max(np.abs(d.increments - od.increments))))
    assert worst_tight < 1e-7, worst_tight
    assert worst_default < 2e-4, worst_default


# -- the controller with daqp ---------------------------------------------------------------

def _controller(vehicle, controller_file, schedule="vmpc", **changes):
    params = dataclasses.replace(load_controller(controller_file, schedule), qp_solver="daqp",
                                 **changes)
    return PathTrackingController(vehicle, params)


def test_daqp_controller_holds_on_an_infeasible_qp(sedan, controller_file):
    # as test_controller's OSQP case: Table 2's 0.0148 slack bound cannot absorb 0.3 m against
    # a 0.1 m bound; DAQP proves it exactly (no iteration cap involved)
    ctl = _controller(sedan, controller_file, lateral_error_limit=0.1, slack_max=0.0148)
    res = ctl.step(np.array([0.3, 0.0, 0.0, 0.0]), 10.0, np.zeros(25), 0.004)
    assert res.status == "primal_infeasible" and not res.used_solution
    assert res.steer == pytest.approx(0.004)
    ok = ctl.step(np.zeros(4), 10.0, np.zeros(25), 0.0)  # the next, feasible tick solves
    assert ok.status == "solved" and ok.steer == pytest.approx(0.0, abs=1e-12)


def test_daqp_controller_absorbs_an_unreachable_bound_with_the_slack(sedan, controller_file):
    # test_controller's slack case with DAQP: eps > 1.9, active (|e_y| at 0.1 (1 + eps))
    ctl = _controller(sedan, controller_file, lateral_error_limit=0.1, slack_max=100.0)
    res = ctl.step(np.array([0.3, 0.0, 0.0, 0.0]), 10.0, np.zeros(25), 0.0)
    assert res.status == "solved"
    e_y = res.predicted_outputs[:, 0]
    assert res.slack > 1.9
    assert np.max(np.abs(e_y)) == pytest.approx(0.1 * (1.0 + res.slack), rel=1e-6)


def test_daqp_controller_tracks_the_curved_road_at_50_kmh(sedan, controller_file):
    """test_sim's OSQP closed loop with DAQP: the same bounds (paper Section 4.1: 0.038 m)."""
    from vmpc_ros.sim.closed_loop import run_closed_loop
    from vmpc_ros.sim.plant import SingleTrackPlant
    from vmpc_ros.sim.roads import curved_road, road_from_segments

    path = road_from_segments(curved_road())
    runs = {}
    for solver in ("osqp", "daqp"):
        params = dataclasses.replace(load_controller(controller_file, "vmpc"), qp_solver=solver)
        trace = run_closed_loop(PathTrackingController(sedan, params), SingleTrackPlant(sedan),
                                path, 50 / 3.6)
        m = trace.metrics()
        assert m.completed and set(trace.statuses) <= {"solved", "solved_inaccurate"}
        assert m.max_abs_lateral_error_m < 0.038
        assert m.max_abs_sideslip_rad < 0.02
        runs[solver] = m
    # the two solvers' closed loops agree far within the bound (same QP, OSQP's tolerance)
    assert runs["daqp"].max_abs_lateral_error_m == pytest.approx(
        runs["osqp"].max_abs_lateral_error_m, abs=1e-4)


def test_the_nodes_qp_solver_parameter_replaces_the_files_in_every_band():
    from vmpc_ros.loop.command_loop import loop_from_parameters

    for value, engine in (("", OsqpQpEngine), ("osqp", OsqpQpEngine), ("daqp", DaqpQpEngine)):
        controller = loop_from_parameters({"qp_solver": value}).controller
        assert controller.params.qp_solver == (value or "osqp")  # controller.yaml: osqp
        assert all(isinstance(h["qp"]._engine, engine) for h in controller._horizons)
    with pytest.raises(ConfigError, match=r"qp_solver = 'cvx' is not one of '', 'osqp', "
                                          r"'daqp'"):
        loop_from_parameters({"qp_solver": "cvx"})


def test_qp_solver_daqp_without_the_package_is_refused_naming_the_fix(monkeypatch):
    from vmpc_ros.core.qp_engines import QpEngineError
    from vmpc_ros.loop.command_loop import loop_from_parameters

    monkeypatch.setitem(sys.modules, "daqp", None)  # `import daqp` raises ImportError
    fix = r"\): pip install daqp==0.11.0 \(README \"Deployment\"\), or qp_solver osqp$"
    with pytest.raises(QpEngineError, match=r"^qp_solver daqp needs the Python package daqp \("
                                            + r".*" + fix):
        DaqpQpEngine(2, 3, max_iter=10)
    with pytest.raises(QpEngineError, match=fix):
        loop_from_parameters({"qp_solver": "daqp"})
    # osqp needs no daqp
    assert loop_from_parameters({"qp_solver": "osqp"}).controller.params.qp_solver == "osqp"
