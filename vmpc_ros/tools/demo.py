"""vmpc-demo: the main job. The whole graph with the simulated chassis on the highway at
100 km/h, faster than real time through sim time; then the tracking figures from the
simulator's ground truth, `out/demo/metrics.json` and the PNG figures.

The graph (vmpc-bringup's): chassis_sim (the multi-body plant, publishing /clock), lidar poses
and IMU -> localization_bridge -> odom -> vmpc_controller <- path_server; the command goes back
to chassis_sim. By default in lockstep (vmpc-bringup's docstring): simulated time starts when
the graph (this recorder included) is connected and advances one control period per answered
command, so the same run gives the same metrics whatever the host's load; --real-time-factor
is then an upper bound (0 = as fast as the graph answers). --free-running runs it against the
wall clock at --real-time-factor instead. The output names the mode and the number of lockstep
step timeouts (control periods advanced without their command; 0 in a load-independent run). This
process records `ground_truth`, `command`, `path` / `path_profile` and the controller's
`diagnostics` and computes the metrics of vmpc-eval's metrics.json: e_y and e_phi of the true pose
against the path (eq. 3), the true sideslip, the commanded front wheel angle and the controller's
step time (build + solve, from its diagnostics).

The run is also recorded as a rosbag2 bag, `out/demo/bag/` (mcap, with metadata.yaml), by
vmpc-record running as one more process of the graph with use_sim_time (log times in sim time)
and stopped with SIGINT with the graph: `vmpc-replay out/demo/bag --clock` plays it back, and
`ros2 bag play` on a real install reads it too.

`vmpc-demo --core-only` runs the controller core alone instead: an in-process closed loop on
a curved road, no ROS (vmpc_ros.tools.core_demo).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

PROG = "vmpc-demo"
BAG_DIR = "bag"
FREE_RUNNING_RTF = 2.0


def recording_graph_class(graph_class):
    """graph_class whose graph also runs vmpc-record into <out>/bag (out = log_dir's parent):
    started before the nodes so that it has the latched path and the first messages, stopped
    (SIGINT, the bag closed) with them."""

    class RecordingGraph(graph_class):
        def start(self) -> None:
            from vmpc_ros.tools.bringup import executable
            out = self.log_dir.parent
            bag = out / BAG_DIR
            if bag.exists() and ((bag / "metadata.yaml").exists() or any(bag.glob("*.mcap"))):
                shutil.rmtree(bag)   # the previous run's bag
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log = (self.log_dir / "vmpc_record.log").open("w")
            self._logs.append(log)
            cmd = [executable("vmpc-record"), "--out", str(bag)]
            if self.spec.sim_time:
                cmd += ["--ros-args", "-p", "use_sim_time:=true"]
            self.procs["vmpc_record"] = subprocess.Popen(
                cmd, env=self.env, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
            super().start()

    return RecordingGraph


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--core-only" in argv:
        argv.remove("--core-only")
        from vmpc_ros.tools.core_demo import main as core_main
        return core_main(argv)
    from vmpc_ros.tools.bringup import Graph, add_graph_arguments, spec_from_args
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    add_graph_arguments(parser)
    parser.add_argument("--real-time-factor", type=float, default=None,
                        help="lockstep: sim time at most this many times faster than wall time "
                             "(default 0 = as fast as the graph answers); --free-running: this "
                             f"many times faster (default {FREE_RUNNING_RTF:g})")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory")
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="give up after this many wall seconds")
    parser.add_argument("--core-only", action="store_true",
                        help="no ROS: the controller core in an in-process loop "
                             "(vmpc-demo --core-only --help)")
    args = parser.parse_args(argv)
    if args.real_time_factor is None:
        args.real_time_factor = FREE_RUNNING_RTF if args.free_running else 0.0
    lockstep_zero = args.real_time_factor == 0.0 and not args.free_running
    if not (lockstep_zero or 0.5 <= args.real_time_factor <= 20.0):
        raise SystemExit(f"{PROG}: error: --real-time-factor {args.real_time_factor:g} is out of "
                         "range [0.5, 20] (or 0 in lockstep)")
    spec = spec_from_args(args, True, args.real_time_factor)
    if not spec.in_lockstep and args.real_time_factor == 0.0:
        spec.real_time_factor = FREE_RUNNING_RTF  # lockstep was not available
    spec.gate_subscribers = 2  # simulated time waits for this recorder and the bag's
    # the controller's diagnostics every tick carry each tick's inputs, so that the bag can be
    # re-run offline (vmpc-rerun out/demo/bag --params-file config/vmpc_controller.yaml)
    spec.extra.setdefault("vmpc_controller", []).extend(["-p", "diagnostics_every:=1"])
    from vmpc_ros.tools.graph_recorder import record_run
    code = record_run(PROG, spec, args.out, args.timeout, recording_graph_class(Graph))
    bag = args.out / BAG_DIR
    if (bag / "metadata.yaml").is_file():
        print(f"{PROG}: recorded the run in {bag} (replay: vmpc-replay {bag} --clock; "
              f"recorder log: {args.out / 'logs' / 'vmpc_record.log'})")
    else:
        print(f"{PROG}: warning: no bag in {bag}; see {args.out / 'logs' / 'vmpc_record.log'}")
    return code


if __name__ == "__main__":
    sys.exit(main())
