"""vmpc-node-bench on the running graph (a small version of `make node-bench`): the real
executables in their own processes over DDS, its JSON layout and counts.

The timing targets are the benchmark's (README "The ROS 2 graph"), not asserted here; what is
asserted holds on any host: the figures' layout (the one versions are compared by), each part
within the whole it is measured in, and the counts adding up.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from ros_graph import graph_env, new_domain_id

BIN = Path(sys.executable).parent
FIGURES = ("tick", "tick_cpu", "odom_to_command", "step", "loop_cpu")


def test_the_graph_bench_writes_its_figures_and_the_controllers_tick_counts(tmp_path):
    """3 s of the free-running graph (double_lane 50 km/h, single-track plant, the default
    trigger odom), the controller at the normal policy (thread_priority 0: a FIFO controller
    would take a core from the tests beside it). At 50 Hz the controller ticks about 150 times
    in 3 s; at least 50 (a third: a host busy with other tests) must be seen. The step (build +
    solve) is a part of the tick's wall time and the loop's CPU a part of the tick's CPU, tick
    by tick, so their medians are too; an odometry is answered within its own tick (trigger
    odom), far below 0.1 s."""
    out = tmp_path / "bench.json"
    proc = subprocess.run(
        [str(BIN / "vmpc-node-bench"), "--seconds", "3", "--thread-priority", "0",
         "--json", str(out)],
        cwd=tmp_path, env=graph_env(new_domain_id()), capture_output=True, text=True,
        timeout=240, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(out.read_text())
    for name in FIGURES:
        f = result[name]
        assert set(f) == {"median_s", "p99_s", "max_s", "samples"}, (name, f)
        assert 0.0 < f["median_s"] <= f["p99_s"] <= f["max_s"], (name, f)
    assert result["step"]["median_s"] <= result["tick"]["median_s"]
    assert result["loop_cpu"]["median_s"] <= result["tick_cpu"]["median_s"]
    assert result["odom_to_command"]["median_s"] < 0.1
    received = result["reports_received"]
    assert received == result["tick"]["samples"] >= 50, result
    assert result["controller_ticks"] == received + result["reports_lost"]
    assert result["reports_lost"] >= 0
    by_trigger = result["ticks_by_trigger"]
    assert set(by_trigger) <= {"odom", "watchdog"} and sum(by_trigger.values()) == received
    assert by_trigger.get("odom", 0) > received / 2, by_trigger
    # a tick without a step, or on an odometry answered already, has no odom_to_command
    without = result["ticks_without_latency"]
    assert result["odom_to_command"]["samples"] == received - without
    assert result["thread_priority"] == 0
    assert f"the controller ticked {result['controller_ticks']} times" in proc.stdout
