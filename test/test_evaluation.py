"""Evaluation: built-in roads, CSV roads, the report, and the vmpc-eval command line.

Reference values: the roads' curvature specification (vmpc_ros/sim/scenarios.py docstring);
relative changes computed by hand for the synthetic report records.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vmpc_ros.core.path import geometric_curvature
from vmpc_ros.evaluation.report import render
from vmpc_ros.sim.scenarios import ScenarioError, built_in, from_csv

BIN = Path(sys.executable).parent
METRIC_KEYS = {"scenario", "speed_kmh", "controller", "max_abs_lateral_error_m",
               "rms_lateral_error_m", "max_abs_heading_error_rad", "rms_heading_error_rad",
               "max_abs_sideslip_rad", "steer_min_rad", "steer_max_rad", "rms_steer_rate_rad_s",
               "solve_time_mean_s", "solve_time_p99_s", "completed"}


@pytest.mark.parametrize("name, length, extremes, speeds", [
    ("double_lane", 440.0, (1 / 80, -1 / 60), (15.0, 50.0, 70.0)),
    ("highway", 1680.0, (1 / 250, -1 / 300), (100.0, 120.0)),
])
def test_built_in_roads_match_their_specification(name, length, extremes, speeds):
    sc = built_in(name)
    assert sc.speeds_kmh == speeds
    assert sc.path.length == pytest.approx(length, abs=1e-3)  # chord vs arc length
    assert max(sc.path.curvature) == pytest.approx(extremes[0], rel=1e-12)
    assert min(sc.path.curvature) == pytest.approx(extremes[1], rel=1e-12)
    # the geometry bends as specified: the three-point (Menger) curvature averages kappa over
    # +-ds, so it may differ by the kink of kappa(s) at a vertex, |second difference| / 6
    k = sc.path.curvature
    geo = geometric_curvature(sc.path.x, sc.path.y)[1:-1]
    kink = np.abs(k[2:] - 2 * k[1:-1] + k[:-2]) / 6.0
    assert np.all(np.abs(geo - k[1:-1]) <= kink * 1.01 + 1e-9)


def test_double_lane_curvature_profile_at_sample_points():
    # spot checks of the table in the scenarios docstring
    path = built_in("double_lane").path
    for s, kappa in [(20.0, 0.0), (55.0, 0.5 / 80), (90.0, 1 / 80), (155.0, 0.0),
                     (220.0, -1 / 60), (312.5, 0.5 / 100), (350.0, 0.0), (420.0, 0.0)]:
        assert float(path.curvature_at(s)) == pytest.approx(kappa, abs=2e-6), s


def write(tmp_path, text, name="road.csv"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_csv_road_with_curvature_and_speed(tmp_path):
    s = np.linspace(0, 60, 61)
    rows = "\n".join(f"{x:.6f},{0.0},{0.0},{5 + 0.1 * x:.3f}" for x in s)
    sc = from_csv(write(tmp_path, "x,y,kappa,v\n" + rows + "\n"))
    assert sc.path.length == pytest.approx(60.0)
    assert sc.path.curvature_source == "given"
    assert sc.speed_at(30.0) == pytest.approx(8.0)


@pytest.mark.parametrize("text, words", [
    ("", "empty file"),
    ("a,b\n1,2\n", "lacks the columns x and y"),
    ("x,y,z\n0,0,0\n1,0,0\n2,0,0\n", "unknown column 'z'"),
    ("x,y\n0,0\n1,0\n", "2 points; at least 3"),
    ("x,y\n0,0\n1,zero\n2,0\n", "line 3, column y: 'zero' is not a number"),
    ("x,y\n0,0\n1,nan\n2,0\n", "line 3, column y: 'nan' is not finite"),
    ("x,y\n0,0\n1,0\n1,0\n2,0\n", "lines 3 and 4 are the same point"),
    ("x,y\n0,0\n1,0,5\n2,0\n", "line 3 has 3 fields"),
    ("x,y,v\n0,0,5\n1,0,-1\n2,0,5\n", "line 3: speed v = -1"),
    ("x,y\n0,0\n1,0\n1,0.001\n", "curvature"),
])
def test_bad_csv_roads_are_named(tmp_path, text, words):
    with pytest.raises(ScenarioError) as exc:
        from_csv(write(tmp_path, text))
    assert words in str(exc.value)


def test_report_relative_changes():
    base = {k: 1.0 for k in METRIC_KEYS - {"scenario", "speed_kmh", "controller", "completed"}}
    rec = lambda c, f: {**{k: v * f for k, v in base.items()}, "scenario": "s",  # noqa: E731
                        "speed_kmh": 50.0, "controller": c, "completed": True}
    text = render([rec("vmpc", 0.5), rec("mpc", 1.0), rec("mpc_long", 0.25)], "t", [])
    assert "| s | 50 km/h | vmpc | mpc | -50.0 % | -50.0 % | -50.0 % | -50.0 % |" in text
    assert "| s | 50 km/h | vmpc | mpc_long | +100.0 % | +100.0 % | +100.0 % | +100.0 % |" in text


def run(*args, timeout=300):
    return subprocess.run([str(BIN / "vmpc-eval"), *args], capture_output=True, text=True,
                          timeout=timeout)


def test_eval_writes_metrics_report_and_figures(tmp_path):
    # a short S-bend from a CSV file on the fast single-track plant
    s = np.arange(0.0, 120.0, 0.5)
    y = 2.0 * (1 - np.cos(np.pi * s / 120.0))  # 4 m lateral shift over 120 m
    road = write(tmp_path, "x,y\n" + "\n".join(f"{a:.4f},{b:.6f}" for a, b in zip(s, y)) + "\n")
    out = tmp_path / "out"
    # ground truth into the controller (the default, realistic sensing, adds the localization's
    # centimetres: test_sensed_loop.py)
    proc = run("--path-file", str(road), "--speed-kmh", "40", "--plant", "st",
               "--controller", "vmpc", "--controller", "mpc", "--sensing", "ideal",
               "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    runs = json.loads((out / "metrics.json").read_text())
    assert [r["controller"] for r in runs] == ["vmpc", "mpc"]
    for r in runs:
        assert METRIC_KEYS <= set(r) and r["completed"] and r["speed_kmh"] == 40.0
        # peak curvature 2 pi^2 / 120^2 = 1.4e-3 1/m: a gentle bend, centimetres at most
        assert r["max_abs_lateral_error_m"] < 0.02
    report = (out / "report.md").read_text()
    assert "| road | 40 km/h | vmpc |" in report and "VMPC against the baselines" in report
    figs = sorted(p.name for p in out.glob("*.png"))
    assert figs == sorted(f"road_40kmh_{k}.png" for k in (
        "trajectory", "lateral_error", "heading_error", "sideslip", "front_wheel_angle",
        "solve_time"))
    assert not [p for p in out.iterdir() if p.name.startswith(".vmpc-eval-")]


@pytest.mark.parametrize("args, words", [
    (["--scenario", "rally"], "unknown scenario 'rally'"),
    (["--scenario", "highway", "--speed-kmh", "400"], "--speed-kmh 400 is out of range"),
    (["--scenario", "highway", "--speed-kmh", "165"], "above the controller's max_speed"),
    (["--scenario", "highway", "--controller", "pid"], "unknown controller 'pid'"),
    (["--scenario", "highway", "--plant", "abc"], "unknown plant 'abc'"),
    (["--path-file", "/nonexistent.csv"], "cannot read"),
    (["--scenario", "highway", "--steer-lag", "0.9"], "--steer-lag 0.9 is out of range"),
    (["--scenario", "highway", "--dead-time", "-0.1"], "--dead-time -0.1 is out of range"),
    (["--scenario", "highway", "--steer-lag", "0.1", "--model-steer-lag", "fast"],
     "'fast' is neither seconds"),
    (["--scenario", "highway", "--workers", "0"], "--workers 0 is out of range"),
    (["--sweep", "--scenario", "highway"], "--sweep runs the paper's five conditions"),
    ([], "one of --scenario, --path-file, --map or --sweep is required"),
])
def test_eval_bad_input_exits_2_and_writes_nothing(tmp_path, args, words):
    out = tmp_path / "out"
    proc = run(*args, "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], proc.stderr
    assert not out.exists()


def test_eval_csv_without_speed_needs_one(tmp_path):
    road = write(tmp_path, "x,y\n0,0\n10,0\n20,0\n")
    proc = run("--path-file", str(road), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "has no v column: give --speed-kmh" in proc.stderr


def s_bend(tmp_path):
    s = np.arange(0.0, 100.0, 0.5)
    y = 2.0 * (1 - np.cos(np.pi * s / 100.0))
    return write(tmp_path, "x,y\n" + "\n".join(f"{a:.4f},{b:.6f}" for a, b in zip(s, y)) + "\n")


def test_actuator_grid_metrics_do_not_depend_on_the_worker_count(tmp_path):
    # a 2-cell grid (the CI version of `vmpc-eval --sweep`) on the single-track plant, on one
    # worker and on two: the same runs in the same order with the same metrics, timings aside
    road = s_bend(tmp_path)
    runs = {}
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        proc = run("--path-file", str(road), "--speed-kmh", "40", "--plant", "st",
                   "--controller", "default", "--steer-lag", "0.1", "--steer-lag", "0.3",
                   "--dead-time", "0.04", "--model-dead-time", "x0.5", "--workers", str(workers),
                   "--out", str(out), "--quiet")
        assert proc.returncode == 0, proc.stderr
        runs[workers] = json.loads((out / "metrics.json").read_text())
        assert sorted(p.name for p in out.glob("*.png")) == [
            "sweep_default_completed.png", "sweep_default_max_ey.png"]
        report = (out / "report.md").read_text()
        assert "| default | 0.1 | 0.04 | 0.1 / 0.02 | 1/1 |" in report
    timing = {"solve_time_mean_s", "solve_time_p99_s", "solve_time_max_s", "wall_s", "cpu_s"}
    for a, b in zip(runs[1], runs[2], strict=True):
        assert {k: v for k, v in a.items() if k not in timing} == \
            {k: v for k, v in b.items() if k not in timing}
    cells = [(r["steer_lag_s"], r["dead_time_s"], r["model_steer_lag_s"], r["model_dead_time_s"])
             for r in runs[1]]
    assert cells == [(0.1, 0.04, 0.1, 0.02), (0.3, 0.04, 0.3, 0.02)]
    assert all(r["controller"] == "default" and r["completed"] for r in runs[1])


def test_eval_repeats_the_runs_per_seed_and_each_seed_is_its_own_run(tmp_path):
    # realistic sensing on the single-track plant: two seeds in one call give two noise
    # realisations, and the seed-1 run is the run a call with --seed 1 alone makes
    road = s_bend(tmp_path)
    common = ("--path-file", str(road), "--speed-kmh", "40", "--plant", "st",
              "--controller", "vmpc", "--quiet", "--workers", "1")
    proc = run(*common, "--seed", "0", "--seed", "1", "--out", str(tmp_path / "both"))
    assert proc.returncode == 0, proc.stderr
    both = json.loads((tmp_path / "both" / "metrics.json").read_text())
    proc = run(*common, "--seed", "1", "--out", str(tmp_path / "one"))
    assert proc.returncode == 0, proc.stderr
    (one,) = json.loads((tmp_path / "one" / "metrics.json").read_text())
    assert [(r["seed"], r["qp_solver"]) for r in both] == [(0, "osqp"), (1, "osqp")]
    timing = {"solve_time_mean_s", "solve_time_p99_s", "solve_time_max_s", "wall_s", "cpu_s"}
    assert {k: v for k, v in both[1].items() if k not in timing} == \
        {k: v for k, v in one.items() if k not in timing}
    assert both[0]["rms_lateral_error_m"] != both[1]["rms_lateral_error_m"]
    report = (tmp_path / "both" / "report.md").read_text()
    assert "| road (seed 0) | 40 km/h | vmpc |" in report
    assert "| road (seed 1) | 40 km/h | vmpc |" in report
    assert "seed 0, 1," in report
    assert {p.name for p in (tmp_path / "both").glob("*_trajectory.png")} == {
        "road_40kmh_seed0_trajectory.png", "road_40kmh_seed1_trajectory.png"}


def test_eval_several_seeds_need_realistic_sensing(tmp_path):
    proc = run("--scenario", "highway", "--sensing", "ideal", "--seed", "0", "--seed", "1",
               "--out", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert proc.stderr.strip() == ("vmpc-eval: error: several --seed values need --sensing "
                                   "realistic (ideal has no noise)")
    assert not (tmp_path / "o").exists()
