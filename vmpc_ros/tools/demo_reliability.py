"""vmpc-demo-reliability: how often the demo completes, as a figure (a benchmark, not a test).

Runs `vmpc-demo` (the whole graph, highway at 100 km/h, multi-body plant) N times at each load
level of --busy (the number of CPU-bound processes this command starts before the runs of that
level and ends by their PID after them), and prints per level: runs, completed, the other
outcomes (diverged, plant failure, ...), the largest max |e_y| over the runs, wall times, the
lockstep step timeouts, and whether the run-to-run metrics are identical: every key of
metrics.json except those measured on the wall clock (solve times, wall_s), over all runs and
over the runs without a step timeout (a timeout makes a lockstep run depend on the host). In
lockstep they must be; free-running (--free-running) they are not expected to be.

--command-latencies L1,L2,...: the delay margin. One lockstep run per modelled command delay
(chassis_sim `command_latency`, the command stamped t acts from t + L); the margin is the
largest L up to which every run completes (in lockstep one run per L is the answer: the run
does not depend on the host).

Each run writes <out>/<level>/<k>/ (metrics.json, figures, bag, logs); --json FILE writes all
records and the summary. Exit code 0 if every run completed, 1 otherwise, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from vmpc_ros.tools.bringup import executable
from vmpc_ros.tools.cli import fail

PROG = "vmpc-demo-reliability"
WALL_KEYS = ("solve_time_mean_s", "solve_time_p99_s", "solve_time_max_s", "wall_s")
BUSY_LOOP = "while True: pass"


def parse_list(text: str, kind, name: str) -> list:
    try:
        values = [kind(v) for v in text.split(",") if v.strip()]
    except ValueError:
        fail(PROG, f"{name} {text!r}: expected comma-separated numbers")
    if not values:
        fail(PROG, f"{name} is empty")
    return values


def start_busy(n: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", BUSY_LOOP], stdin=subprocess.DEVNULL)
            for _ in range(n)]


def stop_busy(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        p.kill()   # by the PID this command started
        p.wait(5)


def run_demo(out: Path, demo_args: list[str], domain: int, timeout: float) -> dict:
    """One vmpc-demo run; its metrics.json record (or an outcome saying why there is none)."""
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
    cmd = [executable("vmpc-demo"), "--out", str(out), "--timeout", str(timeout), *demo_args]
    t0 = time.monotonic()
    with (out / "demo.log").open("w") as log:
        try:
            code = subprocess.run(cmd, env=env, stdin=subprocess.DEVNULL, stdout=log,
                                  stderr=subprocess.STDOUT, timeout=timeout + 60.0).returncode
        except subprocess.TimeoutExpired:
            code = None
    wall = time.monotonic() - t0
    metrics = out / "metrics.json"
    if code is not None and metrics.is_file() and metrics.stat().st_mtime >= time.time() - wall:
        record = json.loads(metrics.read_text())[0]
    else:
        record = {"outcome": "no metrics (timeout)" if code is None else
                  f"no metrics (exit code {code})"}
    record["process_wall_s"] = wall
    record["dir"] = str(out)
    return record


def deterministic(record: dict) -> dict:
    return {k: v for k, v in record.items()
            if k not in WALL_KEYS and k not in ("process_wall_s", "dir")}


def summarize(records: list[dict]) -> dict:
    outcomes: dict[str, int] = {}
    for r in records:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    e_y = [r["max_abs_lateral_error_m"] for r in records if "max_abs_lateral_error_m" in r]
    walls = [r["process_wall_s"] for r in records]
    first = deterministic(records[0]) if records else {}
    clean = [deterministic(r) for r in records if not int(r.get("step_timeouts", 0))]
    return {
        "runs": len(records),
        "completed": outcomes.get("completed", 0),
        "outcomes": outcomes,
        "max_abs_lateral_error_m": max(e_y) if e_y else None,
        "identical_metrics": all(deterministic(r) == first for r in records),
        # a step timeout makes a lockstep run depend on the host: compare the others too
        "runs_without_timeouts": len(clean),
        "identical_without_timeouts": all(c == clean[0] for c in clean),
        "wall_s_median": statistics.median(walls) if walls else None,
        "wall_s_max": max(walls) if walls else None,
        "step_timeouts": sum(int(r.get("step_timeouts", 0)) for r in records),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="runs per load level (default 5)")
    parser.add_argument("--busy", default="0,2",
                        help="load levels: CPU-bound processes during the runs (default 0,2)")
    parser.add_argument("--free-running", action="store_true",
                        help="the demo free-running (against the wall clock) instead of lockstep")
    parser.add_argument("--real-time-factor", type=float, default=None,
                        help="the demo's --real-time-factor (default: the demo's)")
    parser.add_argument("--command-latency", type=float, default=0.0,
                        help="the demo's --command-latency (s)")
    parser.add_argument("--command-latencies", default=None, metavar="L1,L2,...",
                        help="instead of the load levels: one lockstep run per command delay "
                             "(s) at no extra load; prints the delay margin")
    parser.add_argument("--node-command", action="append", default=[], metavar="NODE=COMMAND",
                        help="passed to the demo (a node from another command)")
    parser.add_argument("--timeout", type=float, default=1200.0,
                        help="wall seconds one run may take (the demo's --timeout; default 1200: "
                             "a lockstep run on a host loaded by others took 330 s)")
    parser.add_argument("--out", type=Path, default=Path("out/demo-reliability"))
    parser.add_argument("--json", type=Path, default=None, help="write records and summary here")
    args = parser.parse_args(argv)
    if not 1 <= args.runs <= 1000:
        fail(PROG, f"--runs {args.runs} is out of range [1, 1000]")
    levels = parse_list(args.busy, int, "--busy")
    if any(not 0 <= n <= 16 for n in levels):
        fail(PROG, f"--busy {args.busy!r}: each level must be in [0, 16]")
    latencies = (parse_list(args.command_latencies, float, "--command-latencies")
                 if args.command_latencies else None)
    if latencies and (args.free_running or any(not 0.0 <= v <= 1.0 for v in latencies)):
        fail(PROG, "--command-latencies: values in [0, 1] s, lockstep only")
    demo_args = []
    if args.free_running:
        demo_args.append("--free-running")
    if args.real_time_factor is not None:
        demo_args += ["--real-time-factor", str(args.real_time_factor)]
    for item in args.node_command:
        demo_args.append(f"--node-command={item}")
    base_domain = int(os.environ.get("ROS_DOMAIN_ID", "10"))
    mode = "free-running" if args.free_running else "lockstep"
    report: dict = {"mode": mode, "demo_args": demo_args, "levels": {}, "records": []}
    run_no = 0

    def one(out: Path, extra: list[str]) -> dict:
        nonlocal run_no
        run_no += 1
        return run_demo(out, demo_args + extra, 1 + (base_domain + run_no) % 100, args.timeout)

    all_completed = True
    if latencies:
        margin, broken = None, False
        for lat in latencies:
            r = one(args.out / f"latency_{lat:g}", ["--command-latency", str(lat)])
            r["command_latency_s"] = lat
            report["records"].append(r)
            ok = r["outcome"] == "completed"
            print(f"{PROG}: command latency {lat * 1e3:.0f} ms: {r['outcome']}, max|e_y| "
                  f"{r.get('max_abs_lateral_error_m', float('nan')):.4f} m, "
                  f"{r['process_wall_s']:.0f} s wall", flush=True)
            if ok and not broken:
                margin = lat
            broken = broken or not ok
        report["delay_margin_s"] = margin
        print(f"{PROG}: delay margin (largest command latency up to which the demo completes): "
              + ("none" if margin is None else f"{margin * 1e3:.0f} ms"))
        all_completed = not broken
    else:
        for n in levels:
            busy = start_busy(n)
            try:
                records = []
                for k in range(args.runs):
                    r = one(args.out / f"busy{n}" / str(k),
                            ["--command-latency", str(args.command_latency)])
                    r["busy"] = n
                    records.append(r)
                    print(f"{PROG}: {n} busy, run {k + 1}/{args.runs}: {r['outcome']}, max|e_y| "
                          f"{r.get('max_abs_lateral_error_m', float('nan')):.4f} m, "
                          f"{r['process_wall_s']:.0f} s wall, "
                          f"{r.get('step_timeouts', 0)} step timeouts", flush=True)
            finally:
                stop_busy(busy)
            s = summarize(records)
            report["levels"][str(n)] = s
            report["records"] += records
            all_completed = all_completed and s["completed"] == s["runs"]
            print(f"{PROG}: {mode}, {n} busy process(es): {s['completed']}/{s['runs']} completed "
                  f"{s['outcomes']}, max|e_y| {s['max_abs_lateral_error_m']}, metrics identical "
                  f"run to run: {'yes' if s['identical_metrics'] else 'no'} (in the "
                  f"{s['runs_without_timeouts']} without step timeouts: "
                  f"{'yes' if s['identical_without_timeouts'] else 'no'}), wall median "
                  f"{s['wall_s_median']:.0f} s (max {s['wall_s_max']:.0f} s), "
                  f"{s['step_timeouts']} step timeouts", flush=True)
    load = os.getloadavg()
    report["load_average_after"] = load
    print(f"{PROG}: load average after the runs {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"{PROG}: wrote {args.json}")
    return 0 if all_completed else 1


if __name__ == "__main__":
    sys.exit(main())
