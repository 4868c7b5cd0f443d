"""The installed command-line tools: vmpc-demo and vmpc-bench (run as real executables)."""

import json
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
