"""vmpc-tune on a tiny suite: the written controller YAML, its score, resuming, bad input.

Reference values: vmpc-eval's own metrics of the written controller on the same suite (the
score a trial reports must be that run's max |e_y| and rms steering rate, exactly: the runs are
deterministic); trial 0 is the starting point (config/controller.yaml's weights); the Pareto
front and the choice rule checked against a hand-made set of trials.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from vmpc_ros.core.params import config_dir, load_controller
from vmpc_ros.loop.command_loop import loop_from_parameters
from vmpc_ros.tuning import study

BIN = Path(sys.executable).parent
SUITE = ["--scenario", "double_lane", "--speed-kmh", "70", "--plant", "st", "--sensing",
         "ideal", "--workers", "1", "--quiet"]


def run(tool, *args, timeout=300):
    return subprocess.run([str(BIN / tool), *args], capture_output=True, text=True,
                          timeout=timeout)


def test_tune_writes_a_loadable_controller_and_resumes(tmp_path):
    out = tmp_path / "study"
    proc = run("vmpc-tune", "--trials", "2", "--out", str(out), *SUITE)
    assert proc.returncode == 0, proc.stderr
    trials = json.loads((out / "trials.json").read_text())
    assert [t["number"] for t in trials] == [0, 1]
    start = load_controller(config_dir() / "controller.yaml")
    assert trials[0]["start"] and trials[0]["lateral_error"] == start.weight_lateral_error
    assert trials[0]["steer_increment"] == start.weight_steer_increment
    assert all(t["failed_runs"] == 0 for t in trials)
    for name in ("report.md", "pareto.png", "history.png", "study.db"):
        assert (out / name).stat().st_size > 0, name

    # the YAML loads as it is, through the parameters' validation, in vmpc-eval and the node
    tuned = load_controller(out / "controller.yaml")
    chosen = min((t for t in trials if t["rms_steer_rate_rad_s"]
                  <= 1.25 * trials[0]["rms_steer_rate_rad_s"]),
                 key=lambda t: t["max_abs_lateral_error_m"])
    assert tuned.weight_lateral_error == pytest.approx(chosen["lateral_error"], rel=1e-12)
    assert tuned.weight_heading_error == pytest.approx(chosen["heading_error"], rel=1e-12)
    assert tuned.weight_slack == pytest.approx(chosen["slack"], rel=1e-12)
    assert tuned.name == start.name and tuned.schedule == start.schedule
    node = loop_from_parameters({"controller_file": str(out / "controller.yaml")})
    assert node.controller.params.weight_steer_increment == \
        pytest.approx(chosen["steer_increment"], rel=1e-12)
    ev = tmp_path / "eval"
    proc = run("vmpc-eval", "--controller-config", str(out / "controller.yaml"), "--controller",
               "default", "--scenario", "double_lane", "--speed-kmh", "70", "--plant", "st",
               "--sensing", "ideal", "--workers", "1", "--quiet", "--out", str(ev))
    assert proc.returncode == 0, proc.stderr
    [rec] = json.loads((ev / "metrics.json").read_text())
    # the trial's score is this very run's metrics (one run in the suite: worst = its own)
    assert rec["max_abs_lateral_error_m"] == chosen["max_abs_lateral_error_m"]
    assert rec["rms_steer_rate_rad_s"] == chosen["rms_steer_rate_rad_s"]

    # resuming adds trials to the same study and keeps the old ones
    proc = run("vmpc-tune", "--trials", "1", "--out", str(out), *SUITE)
    assert proc.returncode == 0, proc.stderr
    again = json.loads((out / "trials.json").read_text())
    assert [t["number"] for t in again] == [0, 1, 2]
    assert again[:2] == trials
    # another suite in the same study directory is refused
    proc = run("vmpc-tune", "--trials", "1", "--out", str(out),
               *[a if a != "70" else "50" for a in SUITE])
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "another suite" in proc.stderr


@pytest.mark.parametrize("args, words", [
    (["--trials", "-1"], "--trials -1 is out of range"),
    (["--trials", "2", "--scenario", "rally"], "unknown scenario 'rally'"),
    (["--trials", "2", "--speed-kmh", "400"], "--speed-kmh 400 is out of range"),
    (["--trials", "2", "--steer-lag", "0.9"], "--steer-lag 0.9 is out of range"),
    (["--trials", "2", "--plant", "abc"], "unknown plant 'abc'"),
    (["--trials", "2", "--controller-config", "/nonexistent.yaml"], "nonexistent.yaml"),
    # nothing listens on port 9 of loopback (discard; no server of the tests uses it)
    (["--trials", "2", "--scenario", "double_lane", "--scheduler", "tcp://127.0.0.1:9"],
     "scheduler tcp://127.0.0.1:9 does not answer"),
])
def test_tune_bad_input_exits_2_with_one_line(tmp_path, args, words):
    out = tmp_path / "out"
    proc = run("vmpc-tune", *args, "--out", str(out))
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], proc.stderr
    assert not out.exists()


def row(n, f1, f2, failed=0, start=False):
    return study.TrialRow(n, {}, f1, f2, failed, start)


def test_pareto_front_and_choice():
    trials = [row(0, 0.10, 1.0, start=True), row(1, 0.05, 1.2), row(2, 0.04, 2.0),
              row(3, 0.01, 0.5, failed=1), row(4, 0.08, 0.9), row(5, 0.12, 1.1)]
    # 3 is infeasible; 4 dominates 0 (both objectives smaller), 0 and 4 dominate 5
    assert [t.number for t in study.pareto(trials)] == [2, 1, 4]
    # f2 cap 1.25 x 1.0: 2 (f2 2.0) is out, 1 is the smallest f1 within it
    assert study.choose(trials, 1.25).number == 1
    assert study.choose(trials, 2.0).number == 2
    assert study.choose([row(0, 0.1, 1.0, failed=2, start=True)], 1.25) is None


def test_tuning_package_imports_no_rclpy():
    # a fresh interpreter (this one may have rclpy from other tests): the tuning layer and the
    # cluster executor are pure, as test_pure_layers.py checks for the other pure packages
    probe = ("import sys, vmpc_ros.tuning.study, vmpc_ros.tuning.report, "
             "vmpc_ros.evaluation.cluster; "
             "print(sorted(k for k in sys.modules if k.split('.')[0] == 'rclpy'))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[]"
