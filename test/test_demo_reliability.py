"""vmpc-demo-reliability without running the demo: its summary and its argument errors (the
figures themselves are a benchmark: make demo-reliability)."""

import subprocess
import sys
from pathlib import Path

import pytest

from vmpc_ros.tools.demo_reliability import deterministic, summarize

BIN = Path(sys.executable).parent


def record(e_y, timeouts=0, wall=100.0, outcome="completed", rms=0.01):
    return {"outcome": outcome, "max_abs_lateral_error_m": e_y, "rms_lateral_error_m": rms,
            "solve_time_mean_s": wall * 1e-5, "wall_s": wall, "process_wall_s": wall,
            "step_timeouts": timeouts, "dir": f"/tmp/{wall}"}


def test_summary_counts_outcomes_and_compares_all_but_wall_clock_figures():
    runs = [record(0.05, wall=90.0), record(0.05, wall=120.0), record(0.05, 3, rms=0.02),
            record(5.1, outcome="diverged", rms=0.5)]
    s = summarize(runs)
    assert s["runs"] == 4 and s["completed"] == 3
    assert s["outcomes"] == {"completed": 3, "diverged": 1}
    assert s["max_abs_lateral_error_m"] == 5.1
    assert s["step_timeouts"] == 3
    assert not s["identical_metrics"]
    # the runs without a step timeout: two identical ones and the diverged one
    assert s["runs_without_timeouts"] == 3 and not s["identical_without_timeouts"]
    assert summarize(runs[:2])["identical_metrics"]  # wall times and solve times differ only
    assert "wall_s" not in deterministic(runs[0]) and "dir" not in deterministic(runs[0])
    assert s["wall_s_median"] == pytest.approx(100.0)  # of 90, 120, 100, 100 s


@pytest.mark.parametrize("args, words", [
    (["--busy", "x"], "--busy"),
    (["--busy", "99"], "--busy"),
    (["--runs", "0"], "--runs"),
    (["--command-latencies", "0.01", "--free-running"], "lockstep only"),
])
def test_bad_arguments_exit_2_with_one_line(args, words):
    proc = subprocess.run([str(BIN / "vmpc-demo-reliability"), *args], capture_output=True,
                          text=True, timeout=60, stdin=subprocess.DEVNULL)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], proc.stderr
