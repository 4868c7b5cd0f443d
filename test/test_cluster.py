"""vmpc-eval on a real Dask cluster: a `dask scheduler` and two `dask worker` processes.

The cluster runs on loopback only (127.0.0.1, a free port; the test runs inside
scripts/run-isolated like every other). Reference: the same vmpc-eval on local workers. Runs are
deterministic closed loops (vmpc_ros.evaluation.cluster), so every metric but the timings must
be identical, bit for bit, and the runs come back in the same order.
"""

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

BIN = Path(sys.executable).parent
TIMING = {"solve_time_mean_s", "solve_time_p99_s", "solve_time_max_s", "wall_s", "cpu_s"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(procs):
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


@pytest.fixture
def cluster(tmp_path):
    """tcp://127.0.0.1:PORT of a scheduler with two single-threaded workers (no nanny: one
    process each, ended by PID). The scheduler and workers also end by themselves if the test
    process dies (--idle-timeout, --death-timeout)."""
    from distributed import Client
    address = f"tcp://127.0.0.1:{free_port()}"
    log = tmp_path / "dask"
    log.mkdir()
    procs = [subprocess.Popen(
        [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port",
         address.rsplit(":", 1)[1], "--no-dashboard", "--idle-timeout", "600s"],
        stdout=subprocess.DEVNULL, stderr=open(log / "scheduler.log", "w"))]
    try:
        for i in range(2):
            procs.append(subprocess.Popen(
                [str(BIN / "dask"), "worker", address, "--host", "127.0.0.1", "--nthreads",
                 "1", "--no-nanny", "--no-dashboard", "--name", f"w{i}", "--death-timeout",
                 "60", "--local-directory", str(log)],
                stdout=subprocess.DEVNULL, stderr=open(log / f"worker{i}.log", "w")))
        deadline = time.monotonic() + 120.0  # two interpreters importing distributed, busy host
        while True:
            try:
                with Client(address, timeout=10, set_as_default=False) as client:
                    client.wait_for_workers(2, timeout=max(1.0, deadline - time.monotonic()))
                    break
            except OSError:
                if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                    raise
                time.sleep(0.5)
        yield address, procs
    finally:
        stop(procs)


def s_bend(tmp_path):
    s = np.arange(0.0, 100.0, 0.5)
    y = 2.0 * (1 - np.cos(np.pi * s / 100.0))  # 4 m lateral shift over 100 m
    road = tmp_path / "road.csv"
    road.write_text("x,y\n" + "\n".join(f"{a:.4f},{b:.6f}" for a, b in zip(s, y)) + "\n")
    return road


def run(*args, timeout=300):
    return subprocess.run([str(BIN / "vmpc-eval"), *args], capture_output=True, text=True,
                          timeout=timeout)


def test_eval_on_a_dask_cluster_matches_local_workers(tmp_path, cluster):
    address, procs = cluster
    road = s_bend(tmp_path)
    # 2 cells x 2 speeds x 1 controller = 4 runs of ~9 s simulated each, realistic sensing
    # (seeded noise) on the single-track plant
    common = ["--path-file", str(road), "--speed-kmh", "40", "--speed-kmh", "60", "--plant", "st",
              "--controller", "default", "--steer-lag", "0.05", "--steer-lag", "0.2",
              "--seed", "3", "--quiet"]
    local = run(*common, "--workers", "1", "--out", str(tmp_path / "local"))
    assert local.returncode == 0, local.stderr
    remote = run(*common, "--scheduler", address, "--out", str(tmp_path / "remote"))
    assert remote.returncode == 0, remote.stderr
    assert address in remote.stdout
    a = json.loads((tmp_path / "local" / "metrics.json").read_text())
    b = json.loads((tmp_path / "remote" / "metrics.json").read_text())
    assert len(a) == len(b) == 4
    for x, y in zip(a, b, strict=True):
        assert {k: v for k, v in x.items() if k not in TIMING} == \
            {k: v for k, v in y.items() if k not in TIMING}
        assert x["completed"]
    # the four runs went to both workers (each had one thread: the scheduler spreads them)
    from distributed import Client
    with Client(address, timeout=10, set_as_default=False) as client:
        counts = client.run(lambda dask_worker: dask_worker.state.executed_count)
    assert sorted(counts.values())[0] >= 1 and sum(counts.values()) >= 4, counts
    assert all(p.poll() is None for p in procs)


def test_eval_with_a_scheduler_that_does_not_answer_exits_2(tmp_path):
    out = tmp_path / "out"
    address = f"tcp://127.0.0.1:{free_port()}"  # nothing listens there
    proc = run("--scenario", "double_lane", "--speed-kmh", "40", "--plant", "st",
               "--controller", "default", "--scheduler", address, "--out", str(out),
               timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and f"scheduler {address} does not answer" in lines[0], proc.stderr
    assert not out.exists()
