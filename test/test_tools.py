"""The installed command-line tools: vmpc-demo, vmpc-bench and vmpc-path-bench (run as real
executables; vmpc-path-bench with a real controller process over DDS, under the tests'
scripts/run-isolated)."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


def run(tool, *args, timeout=120):
    return subprocess.run([str(BIN / tool), *args], capture_output=True, text=True,
                          timeout=timeout)


def test_demo_prints_and_writes_figures(tmp_path):
    out = tmp_path / "demo.json"
    proc = run("vmpc-demo", "--core-only", "--controller", "vmpc", "--speed-kmh", "50",
               "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "vmpc" in proc.stdout and "max|e_y| m" in proc.stdout
    (runs,) = json.loads(out.read_text())
    assert runs["controller"] == "vmpc" and runs["speed_kmh"] == 50 and runs["completed"]
    # the same closed loop as test_sim: the paper's 0.038 m bound at 50 km/h
    assert 0.0 < runs["max_abs_lateral_error_m"] < 0.038
    assert runs["rms_lateral_error_m"] <= runs["max_abs_lateral_error_m"]
    assert runs["simulated_s"] == pytest.approx(420.0 / (50 / 3.6), rel=0.02)


@pytest.mark.parametrize("args, words", [
    (["--controller", "lqr"], "unknown controller 'lqr'"),
    (["--speed-kmh", "500"], "--speed-kmh 500 is out of range"),
    (["--vehicle", "/nonexistent.yaml"], "cannot read"),
    (["--lateral-offset", "9"], "--lateral-offset 9"),
])
def test_demo_bad_arguments_exit_2_with_one_line(args, words):
    proc = run("vmpc-demo", "--core-only", *args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and lines[0].startswith("vmpc-demo: error:")


def test_demo_rejects_an_invalid_vehicle_value(tmp_path):
    bad = tmp_path / "v.yaml"
    src = (Path(__file__).resolve().parents[1] / "config" / "vehicle_sedan.yaml").read_text()
    bad.write_text(src.replace("mass: 1903.0", "mass: -1903.0"))
    proc = run("vmpc-demo", "--core-only", "--vehicle", str(bad))
    assert proc.returncode == 2 and "mass = -1903.0 is out of range" in proc.stderr


def test_bench_json_schema(tmp_path):
    out = tmp_path / "bench.json"
    proc = run("vmpc-bench", "--ticks", "150", "--rounds", "2", "--controller", "vmpc",
               "--controller", "mpc_long", "--json", str(out))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(out.read_text())
    for name in ("vmpc", "mpc_long"):
        for fig in (data[name], data[name]["every_tick"]):
            assert fig["ticks"] == 300  # 2 rounds of 150
            assert 0 < fig["median_s"] <= fig["p99_s"] <= fig["max_s"]
            assert 0 < fig["build_median_s"] and 0 < fig["solve_median_s"]
        # the default re-linearizes on 1 % speed changes only; every_tick on any change
        assert data[name]["every_tick"]["relinearized_ticks"] > data[name]["relinearized_ticks"]
    assert data["vmpc_over_mpc_long_median"] == pytest.approx(
        data["vmpc"]["median_s"] / data["mpc_long"]["median_s"])
    assert "vmpc / mpc_long median" in proc.stdout


def test_bench_rejects_too_few_ticks():
    proc = run("vmpc-bench", "--ticks", "5")
    assert proc.returncode == 2 and "--ticks 5 is too few" in proc.stderr


def path_bench(tmp_path, *args, timeout=300):
    """vmpc-path-bench on a DDS domain of its own (its controller and itself)."""
    from ros_graph import new_domain_id
    return subprocess.run(
        [str(BIN / "vmpc-path-bench"), "--log", str(tmp_path / "controller.log"), *args],
        capture_output=True, text=True, timeout=timeout,
        env=dict(os.environ, ROS_DOMAIN_ID=str(new_domain_id())))


def test_path_bench_kills_the_intake_child_and_sees_it_restarted(tmp_path):
    """`--kill-intake 1`, CI-sized (1 s phases, small paths): the real controller's child
    killed once; the child is up again, then the path comes again, not before the
    controller's first restart wait (path_intake_restart_delay, 1 s by default: the config
    leaves it) and within the bench's RESTART_WAIT (120 s); meanwhile its diagnostics said why
    (SIGKILL: exit code -9, subprocess's convention) and when."""
    out = tmp_path / "bench.json"
    proc = path_bench(tmp_path, "--seconds", "1", "--poses", "300", "--rate", "5",
                      "--big", "1000", "--kill-intake", "1", "--json", str(out))
    assert proc.returncode == 0, proc.stderr + (tmp_path / "controller.log").read_text()
    (f,) = json.loads(out.read_text())["restart"]
    assert 1.0 <= f["up_s"] <= f["path_s"] < 120.0, f
    ended = "path intake process ended (exit code -9); restart 1 "
    assert {ended + "in N s", ended + "starting"} & set(f["messages"]), f["messages"]
    assert any(m.startswith("path intake process restarted (1 restart)") for m in f["messages"])
    assert re.search(r"^vmpc-path-bench: restart 1: \d+ commands, .* the path again "
                     r"\d+\.\d\d s after the kill$", proc.stdout, re.M), proc.stdout


def test_path_bench_errors_are_one_line_exit_2(tmp_path):
    """A controller command that cannot start, one that ends at once (`false`), an argument
    out of range: one line each, exit code 2, no traceback."""
    for args, words in ((["--controller-cmd", str(tmp_path / "none")], "No such file"),
                        (["--controller-cmd", "false"],
                         "vmpc_controller ended (exit code 1) before it answered"),
                        (["--seconds", "0.5"], "--seconds 0.5 is out of range [1, 600]")):
        proc = path_bench(tmp_path, *args, timeout=120)
        err = proc.stderr.splitlines()
        assert proc.returncode == 2 and len(err) == 1, proc.stderr
        assert err[0].startswith("vmpc-path-bench: error: ") and words in err[0], err


def test_path_bench_kill_intake_without_a_child_is_one_line_exit_2(tmp_path):
    """`--kill-intake 1` against a controller whose path intake is a thread (a wrapper adds
    `-p path_intake_process:=false` to the bench's arguments): one line naming the reason,
    exit code 2, no traceback."""
    wrapper = tmp_path / "controller"
    wrapper.write_text(f'#!/bin/sh\nexec {BIN / "vmpc_controller"} "$@" '
                       '-p path_intake_process:=false\n')
    wrapper.chmod(0o755)
    proc = path_bench(tmp_path, "--seconds", "1", "--poses", "300", "--rate", "5", "--big",
                      "1000", "--kill-intake", "1", "--controller-cmd", str(wrapper))
    err = proc.stderr.splitlines()
    assert proc.returncode == 2 and len(err) == 1, proc.stderr
    assert err[0].startswith("vmpc-path-bench: error: no path intake child to kill: the "
                             "controller runs its path intake in a thread"), err
