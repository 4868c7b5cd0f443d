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
import yaml

from vmpc_ros.core.params import ConfigError, config_dir, load_controller
from vmpc_ros.loop.command_loop import loop_from_parameters
from vmpc_ros.tuning import study

BIN = Path(sys.executable).parent
SUITE = ["--scenario", "double_lane", "--speed-kmh", "70", "--plant", "st", "--sensing",
         "ideal", "--workers", "1", "--quiet"]


def run(tool, *args, timeout=300):
    return subprocess.run([str(BIN / tool), *args], capture_output=True, text=True,
                          timeout=timeout)


def evaluate_written(controller_yaml, out):
    """vmpc-eval's one record of the written controller on the suite's run."""
    proc = run("vmpc-eval", "--controller-config", str(controller_yaml), "--controller",
               "default", "--scenario", "double_lane", "--speed-kmh", "70", "--plant", "st",
               "--sensing", "ideal", "--workers", "1", "--quiet", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    [rec] = json.loads((out / "metrics.json").read_text())
    return rec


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
    rec = evaluate_written(out / "controller.yaml", tmp_path / "eval")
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
    # so is another search on the same suite
    proc = run("vmpc-tune", "--trials", "1", "--out", str(out), "--search", "schedule", *SUITE)
    assert proc.returncode == 2 and "another search" in proc.stderr, proc.stderr


def test_band_search_writes_bands_that_the_node_and_vmpc_eval_load(tmp_path):
    out = tmp_path / "study"
    proc = run("vmpc-tune", "--trials", "2", "--out", str(out), "--search", "band-weights",
               "--search", "schedule", "--steer-rate-ratio", "100", *SUITE)
    assert proc.returncode == 0, proc.stderr
    trials = json.loads((out / "trials.json").read_text())
    assert trials[0]["start"] and trials[0]["by_speed[1].short_steps"] == 16
    assert "by_speed[0].short_steps" not in trials[0]  # 70 km/h never reaches band 0
    chosen = min((t for t in trials if t["failed_runs"] == 0),
                 key=lambda t: t["max_abs_lateral_error_m"])
    values = {k: v for k, v in chosen.items() if k.startswith("by_speed")}
    tree = yaml.safe_load((config_dir() / "controller.yaml").read_text())
    expected = study.controller_of(tree, values)
    tuned = load_controller(out / "controller.yaml")
    assert tuned.bands == expected.bands
    # the node: a params file's weight_* set the global weights; the band's own stay
    node = loop_from_parameters({"controller_file": str(out / "controller.yaml"),
                                 "weight_steer_increment": 5000.0})
    params = node.controller.params
    assert params.weight_steer_increment == 5000.0
    assert params.bands[1].weights_of(params)["weight_steer_increment"] == \
        pytest.approx(chosen["by_speed[1].weights.steer_increment"], rel=1e-12)
    assert params.bands[0].weights_of(params)["weight_steer_increment"] == 5000.0
    rec = evaluate_written(out / "controller.yaml", tmp_path / "eval")
    assert rec["max_abs_lateral_error_m"] == chosen["max_abs_lateral_error_m"]


@pytest.mark.parametrize("args, words", [
    (["--trials", "-1"], "--trials -1 is out of range"),
    (["--trials", "2", "--scenario", "rally"], "unknown scenario 'rally'"),
    (["--trials", "2", "--speed-kmh", "400"], "--speed-kmh 400 is out of range"),
    (["--trials", "2", "--steer-lag", "0.9"], "--steer-lag 0.9 is out of range"),
    (["--trials", "2", "--plant", "abc"], "unknown plant 'abc'"),
    (["--trials", "2", "--condition", "highway"], "--condition 'highway' is not ROAD:KMH"),
    (["--trials", "2", "--condition", "highway:120", "--scenario", "highway"],
     "--condition replaces --scenario"),
    (["--trials", "2", "--search", "horizon"], "unknown --search 'horizon'"),
    (["--trials", "2", "--search", "weights", "--search", "band-weights"], "together"),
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


def test_search_space_covers_the_bands_the_suite_reaches():
    # config/controller.yaml's vmpc_speed: band 0 up to 16.7 m/s (25 + 8 steps, N_c 28), band 1
    # up to 45 m/s (16 + 12 steps of 0.1 s, N_c 20); weights 100, 100, 200, 1000
    tree = yaml.safe_load((config_dir() / "controller.yaml").read_text())
    high = study.search_space(tree, ["band-weights", "schedule"], [70 / 3.6, 120 / 3.6])
    assert high.names == tuple(f"by_speed[1].{k}" for k in (
        "weights.lateral_error", "weights.heading_error", "weights.steer_increment",
        "weights.slack", "short_steps", "long_steps", "control_horizon", "long_dt"))
    assert list(high.start().values()) == [100.0, 100.0, 200.0, 1000.0, 16, 12, 20, 0.1]
    assert all(d.low <= d.start <= d.high for d in high.dimensions)
    both = study.search_space(tree, ["schedule"], [50 / 3.6, 100 / 3.6])
    assert [d.name for d in both.dimensions][:4] == [
        "by_speed[0].short_steps", "by_speed[0].long_steps", "by_speed[0].control_horizon",
        "by_speed[0].long_dt"]
    assert both.start()["by_speed[0].short_steps"] == 25 and len(both.dimensions) == 8
    assert study.search_space(tree, ["weights"], []).names == study.WEIGHT_KEYS
    for searches, words in ((["weights", "band-weights"], "together"), (["nope"], "unknown"),
                            ([], "nothing to search")):
        with pytest.raises(ConfigError, match=words):
            study.search_space(tree, searches, [20.0])
    plain = dict(tree, schedule="vmpc")  # no speed bands
    with pytest.raises(ConfigError, match="needs a by_speed schedule"):
        study.search_space(plain, ["schedule"], [20.0])


def test_apply_writes_a_band_and_caps_its_control_horizon():
    tree = yaml.safe_load((config_dir() / "controller.yaml").read_text())
    values = {"by_speed[1].weights.steer_increment": 1234.5, "by_speed[1].short_steps": 10,
              "by_speed[1].long_steps": 5, "by_speed[1].long_dt": 0.17,
              "by_speed[1].control_horizon": 30}
    c = study.controller_of(tree, values)
    low, high = c.bands
    # band 1: 10 x 0.02 s + 5 x 0.17 s = 1.05 s over 15 points; N_c 30 capped at those 15
    assert high.schedule.num_steps == 15 and high.control_horizon == 15
    assert high.schedule.horizon == pytest.approx(10 * 0.02 + 5 * 0.17, abs=1e-12)
    assert high.weights_of(c) == {"weight_lateral_error": 100.0, "weight_heading_error": 100.0,
                                  "weight_steer_increment": 1234.5, "weight_slack": 1000.0}
    # band 0 and the global weights as in the file; the tree passed in is not changed
    start = load_controller(config_dir() / "controller.yaml")
    assert low == start.bands[0] and c.weight_steer_increment == start.weight_steer_increment
    assert tree["schedules"]["vmpc_speed"]["by_speed"][1]["control_horizon"] == 20
    # the start's values reproduce the start controller (bands' weights = the global ones)
    space = study.search_space(tree, ["band-weights", "schedule"], [30.0])
    again = study.controller_of(tree, space.start())
    assert [(b.schedule, b.control_horizon, b.weights_of(again)) for b in again.bands] == \
        [(b.schedule, b.control_horizon, b.weights_of(start)) for b in start.bands]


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
