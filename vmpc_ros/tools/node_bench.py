"""vmpc-node-bench: the controller node's timing inside the running graph.

Starts the simulated graph (vmpc-bringup's, single-track plant by default so that the plant
does not starve the controller of CPU on a 2-core machine), asks the controller for diagnostics
every tick, and reports for `--seconds` of driving:
  tick: the controller's timer callback start -> command published (the end-to-end tick:
        projection, preview, build, solve, speed command, publish), wall time;
  tick_cpu: the same tick's CPU time (what is left once preemption by the other processes of
        the graph on the same cores is taken out);
  loop_cpu: the part of tick_cpu spent in CommandLoop.tick (the rest is stamping and
        publishing the command);
  odom_to_command: receipt of an odometry -> the first command computed from it published
        (with `--trigger timer` this includes waiting for the next tick; a tick without a
        step, e.g. a stop, or one on an odometry already answered has none: their count is
        printed);
  step: the controller core's build + solve time of the same ticks (the part of the tick that
        is PathTrackingController.step's QP; it grows on ticks that re-linearize before the
        solve: with the default `relinearize: after_command` only the first tick, a speed band
        change and a jump in speed, the node re-linearizing after the command otherwise).
Median, p99 and max of each; `--json FILE` writes them (keys tick, tick_cpu, odom_to_command,
step, loop_cpu, each with median_s, p99_s, max_s, samples). The figures are of the reports
received: the controller numbers its ticks, and the bench prints how many ticks the controller
made between the first and the last report seen and how many of their reports did not arrive
(the bench's own process runs at the normal priority: on a busy host it falls behind and the
diagnostics' queue of 10 drops the oldest; a graph that stalls shows as few ticks made). The
JSON has those counts too: controller_ticks, reports_received, reports_lost,
ticks_by_trigger (the reports by the tick's trigger), ticks_without_latency (reports
without an odom_to_command: no step ran, e.g. a stop, or the odometry was answered already)
and thread_priority (the controller's, in force; null if not reported).

`--in-process` starts no graph: it times `CommandLoop.tick` alone, configured by the same params
files (vmpc_controller.yaml: schedule, tuning, settings; the plant, sensors and filter of
chassis_sim.yaml and localization_bridge.yaml, single-track plant). One drive of the in-process
sensed loop (`vmpc_ros.sim.sensed_loop`, `--seconds` of simulated time on `--road` at
`--speed-kmh`) records every tick's inputs; each tick time is then moved a uniform 0-3 ms (seed
0) after its control instant, as the node's ticks come after the odometry's stamp (on the grid,
the odometry's ages would repeat and the delay compensation's ZOH step of each would come from
the propagator's cache of durations; in the node they are new every tick), and `--rounds` fresh
loops replay the ticks, each timed by wall clock and thread CPU time: JSON keys
command_loop_tick, command_loop_tick_cpu (same layout); after each tick, untimed in those,
`CommandLoop.relinearize` as the node runs it once the command is out: the CPU time of those
that built, relinearize_cpu (when any did). The replay runs its ticks back to back, with warm
caches; `--gap S` sleeps S seconds before each tick (the node's thread sleeps about one control
period, 0.02 s, between two odometry messages; a thread that has slept runs its next tick
slower, the longer it slept: its caches and the processor's predictors were used by others
meanwhile); `--cold` also reads 16 MB of other data before each tick (and sleeps 2 ms unless
`--gap` says otherwise). The sleeps and the reading are not timed.

`--profile FILE` runs the controller under cProfile (its executor thread, start-up to shutdown;
vmpc_controller's PROFILE_ENV), writes the statistics to FILE (pstats) and prints the functions
with the most time, per tick (cProfile's own overhead inflates Python-heavy parts: compare
the parts with each other, not with the timings above).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import pstats
import sys
import time
from pathlib import Path

import numpy as np

PROG = "vmpc-node-bench"
COLD_BYTES = 16 * 2**20   # --cold: data read between two ticks (more than the caches)
COLD_SLEEP = 0.002        # s, --cold without --gap: the pause before each tick


def main(argv: list[str] | None = None) -> int:
    from vmpc_ros.tools.bringup import Graph, add_graph_arguments, spec_from_args
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    add_graph_arguments(parser)
    # wall-clock latencies: the free-running graph, not the lockstep simulation
    parser.set_defaults(plant="st", road="double_lane", speed_kmh=50.0, free_running=True)
    parser.add_argument("--seconds", type=float, default=20.0, help="wall seconds to measure")
    parser.add_argument("--trigger", default="odom", choices=("timer", "odom"),
                        help="the controller's trigger parameter")
    parser.add_argument("--thread-priority", type=int, default=None, metavar="P",
                        help="the controller's thread_priority parameter (SCHED_FIFO priority, "
                             "0: the normal policy; default: the params file's)")
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--in-process", action="store_true",
                        help="time CommandLoop.tick alone, without ROS (no graph)")
    parser.add_argument("--rounds", type=int, default=3, help="--in-process: replays timed")
    parser.add_argument("--gap", type=float, default=None, metavar="SECONDS",
                        help="--in-process: sleep this long before each tick (the node sleeps "
                             "about one control period, 0.02 s, between two odometry messages; "
                             "default: none, or 0.002 with --cold)")
    parser.add_argument("--cold", action="store_true",
                        help="--in-process: before each tick read 16 MB of other data (and "
                             "sleep --gap, default 2 ms: the node's ticks run 20 ms apart, "
                             "between the other processes: its caches are cold)")
    parser.add_argument("--profile", type=Path, default=None,
                        help="profile the controller with cProfile, write the statistics here")
    args = parser.parse_args(argv)
    if not 2.0 <= args.seconds <= 600.0:
        raise SystemExit(f"{PROG}: error: --seconds {args.seconds:g} is out of range [2, 600]")
    if args.in_process and args.thread_priority is not None:
        parser.error("--thread-priority is the graph's (the controller's parameter), not "
                     "--in-process's")
    if not args.in_process and (args.gap is not None or args.cold):
        parser.error("--gap and --cold are --in-process's")
    if args.in_process:
        if not 1 <= args.rounds <= 100:
            parser.error(f"--rounds {args.rounds} is out of range [1, 100]")
        if args.gap is not None and not 0.0 <= args.gap <= 1.0:  # also refuses NaN
            parser.error(f"--gap {args.gap:g} s is out of range [0, 1]")
        try:
            result = in_process(args)
        except (OSError, ValueError) as exc:  # a params file or road that cannot be used
            print(f"{PROG}: error: {exc}", file=sys.stderr)
            return 2
        report(result)
        if args.json is not None:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(result, indent=2) + "\n")
        return 0
    from vmpc_ros.ros.realtime import MAX_PRIORITY
    if args.thread_priority is not None and not 0 <= args.thread_priority <= MAX_PRIORITY:
        parser.error(f"--thread-priority {args.thread_priority} is out of range "
                     f"[0, {MAX_PRIORITY}]")
    spec = spec_from_args(args, True, 0.0)
    spec.extra["vmpc_controller"] = ["-p", "diagnostics_every:=1", "-p", f"trigger:={args.trigger}"]
    if args.thread_priority is not None:
        spec.extra["vmpc_controller"] += ["-p", f"thread_priority:={args.thread_priority}"]

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray

    from vmpc_ros.ros import interfaces as ifc
    ticks, cpu, latencies, steps, loop_cpu = [], [], [], [], []
    numbers: list[int] = []  # the controller's own tick numbers of the reports seen
    triggers: dict[str, int] = {}
    no_latency = [0]  # reports without an odom_to_command (no step ran, or odometry answered)
    priority = ["?"]  # the controller's thread_priority in force (its diagnostics)

    def on_diag(m):
        for st in m.status:
            if st.name == "vmpc_controller":
                v = {kv.key: kv.value for kv in st.values}
                if v.get("status"):
                    ticks.append(float(v["tick_time_s"]))
                    cpu.append(float(v["tick_cpu_time_s"]))
                    loop_cpu.append(float(v["loop_cpu_time_s"]))
                    steps.append(float(v["build_time_s"]) + float(v["solve_time_s"]))
                    triggers[v.get("trigger", "")] = triggers.get(v.get("trigger", ""), 0) + 1
                    priority[0] = v.get("thread_priority", "?")
                    numbers.append(int(v["tick"]))
                    if v.get("odom_to_command_s", "nan") != "nan":
                        latencies.append(float(v["odom_to_command_s"]))
                    else:
                        no_latency[0] += 1

    env = None
    if args.profile is not None:
        from vmpc_ros.nodes.vmpc_controller import PROFILE_ENV
        args.profile.parent.mkdir(parents=True, exist_ok=True)
        args.profile.unlink(missing_ok=True)
        env = {**os.environ, PROFILE_ENV: str(args.profile.resolve())}
    graph = Graph(spec, env=env, log_dir=Path("out/node_bench/logs"))
    rclpy.init()
    node = rclpy.create_node("vmpc_node_bench")
    node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, on_diag, ifc.QOS_DEFAULT)
    from vmpc_ros.tools.bringup import GraphError
    try:
        graph.start()
    except GraphError as exc:  # the graph is stopped already
        node.destroy_node()
        rclpy.try_shutdown()
        raise SystemExit(f"{PROG}: error: {exc}") from None
    try:
        t0 = time.monotonic()
        while len(ticks) < 10 and time.monotonic() - t0 < 30.0:  # the graph warming up
            rclpy.spin_once(node, timeout_sec=0.05)
        ticks.clear()
        cpu.clear()
        loop_cpu.clear()
        latencies.clear()
        steps.clear()
        triggers.clear()
        numbers.clear()
        no_latency[0] = 0
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.seconds:
            rclpy.spin_once(node, timeout_sec=0.05)
            if graph.dead():
                name, code = graph.dead()
                raise SystemExit(f"{PROG}: error: {name} exited with code {code}")
    finally:
        graph.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    if len(ticks) < 10:
        raise SystemExit(f"{PROG}: error: only {len(ticks)} controller ticks seen "
                         "(see out/node_bench/logs)")
    result = {name: figures(values) for name, values in
              (("tick", ticks), ("tick_cpu", cpu), ("odom_to_command", latencies),
               ("step", steps), ("loop_cpu", loop_cpu))}
    report(result)
    print(f"{PROG}: ticks by trigger: "
          + ", ".join(f"{k} {n}" for k, n in sorted(triggers.items()))
          + f"; without odom_to_command (no step, or odometry answered): {no_latency[0]}; "
          f"the controller's thread_priority in force: {priority[0]}")
    span = max(numbers) - min(numbers) + 1
    print(f"{PROG}: the controller ticked {span} times from the first report seen to the "
          f"last; reports not received: {span - len(numbers)}")
    if args.json is not None:
        counts = {"controller_ticks": span, "reports_received": len(numbers),
                  "reports_lost": span - len(numbers), "ticks_by_trigger": dict(triggers),
                  "ticks_without_latency": no_latency[0],
                  "thread_priority": int(priority[0]) if priority[0].isdigit() else None}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({**result, **counts}, indent=2) + "\n")
    if args.profile is not None:
        if not args.profile.is_file():
            raise SystemExit(f"{PROG}: error: the controller wrote no profile to {args.profile}")
        print_profile(args.profile)
    return 0


def figures(values) -> dict:
    a = np.array(values)
    return {"median_s": float(np.median(a)), "p99_s": float(np.percentile(a, 99)),
            "max_s": float(np.max(a)), "samples": int(len(a))}


def report(result: dict) -> None:
    for name, f in result.items():
        print(f"{PROG}: {name:<22} median {1e3 * f['median_s']:.3f} ms  "
              f"p99 {1e3 * f['p99_s']:.3f} ms  max {1e3 * f['max_s']:.3f} ms"
              f"  ({f['samples']} ticks)")


def in_process(args) -> dict:
    """CommandLoop.tick's wall and CPU time on recorded inputs (module docstring)."""
    from vmpc_ros.core.params import config_dir
    from vmpc_ros.evaluation.graph_params import graph_setup
    from vmpc_ros.sim.sensed_loop import PATH_STAMP_NS, run_sensed_loop
    from vmpc_ros.tools.bringup import load_road
    pdir = args.params_dir or config_dir()
    setup = graph_setup(pdir / "chassis_sim.yaml", pdir / "localization_bridge.yaml",
                        pdir / "vmpc_controller.yaml",
                        {"chassis_sim": {"plant": "st"},
                         **({"vmpc_controller": {"schedule": args.schedule}}
                            if args.schedule else {})})
    path = load_road(args.road).path
    speeds = np.full(path.x.shape, args.speed_kmh / 3.6)
    loop, inputs = setup.make_loop(), []
    tick = loop.tick

    def recording(now_ns, odom, age=0.0):
        inputs.append((now_ns, odom, age))
        return tick(now_ns, odom, age)

    loop.tick = recording
    run_sensed_loop(loop, setup.make_localizer(), setup.make_plant(), path, speeds,
                    sensing=setup.sensing, max_time=args.seconds)
    offsets = np.random.default_rng(0).integers(0, 3_000_000, len(inputs))
    inputs = [(n + int(d), o, a) for (n, o, a), d in zip(inputs, offsets)]
    wall, cpu, builds = [], [], []
    clock, cpu_clock = time.perf_counter, time.thread_time
    other = np.ones(COLD_BYTES // 8) if args.cold else None
    gap = args.gap if args.gap is not None else COLD_SLEEP if args.cold else 0.0
    for _ in range(args.rounds):
        loop = setup.make_loop()
        loop.set_path(PATH_STAMP_NS, "map", path.x, path.y, path.curvature, speeds)
        for now_ns, odom, age in inputs:
            if other is not None:
                other.sum()
            if gap > 0.0:
                time.sleep(gap)
            t0, c0 = clock(), cpu_clock()
            loop.tick(now_ns, odom, age)
            c1, t1 = cpu_clock(), clock()
            if loop.relinearize():  # after the command, as the node does
                builds.append(cpu_clock() - c1)
            wall.append(t1 - t0)
            cpu.append(c1 - c0)
    result = {"command_loop_tick": figures(wall), "command_loop_tick_cpu": figures(cpu)}
    if builds:
        result["relinearize_cpu"] = figures(builds)
    return result


def print_profile(path: Path, top: int = 30) -> None:
    """The functions with the most cumulative and own time in a cProfile statistics file."""
    for order, label in (("cumulative", "cumulative time"), ("tottime", "own time")):
        out = io.StringIO()
        pstats.Stats(str(path), stream=out).strip_dirs().sort_stats(order).print_stats(top)
        print(f"{PROG}: profile by {label} ({path})")
        print(out.getvalue().split("\n", 5)[-1].rstrip())  # without pstats' own header


if __name__ == "__main__":
    sys.exit(main())
