"""vmpc-demo: the main job. The whole graph with the simulated chassis on the highway at
100 km/h, faster than real time through sim time; then the tracking figures from the
simulator's ground truth, `out/demo/metrics.json` and the PNG figures.

The graph (vmpc-bringup's): chassis_sim (the multi-body plant, publishing /clock), lidar poses
and IMU -> localization_bridge -> odom -> vmpc_controller <- path_server; the command goes back
to chassis_sim. This process records `ground_truth`, `command`, `path` / `path_profile` and the
controller's `diagnostics` and computes the metrics of vmpc-eval's metrics.json: e_y and e_phi of
the true pose against the path (eq. 3), the true sideslip, the commanded front wheel angle and
the controller's step time (build + solve, from its diagnostics).

`vmpc-demo --core-only` runs the earlier demo instead: the controller core in an in-process
closed loop on a curved road, no ROS.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


PROG = "vmpc-demo"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--core-only" in argv:
        argv.remove("--core-only")
        from vmpc_ros.tools.core_demo import main as core_main
        return core_main(argv)
    from vmpc_ros.tools.bringup import Graph, add_graph_arguments, spec_from_args
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    add_graph_arguments(parser)
    parser.add_argument("--real-time-factor", type=float, default=2.0,
                        help="sim time this many times faster than wall time (default 2)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory")
    parser.add_argument("--timeout", type=float, default=300.0,
                        help="give up after this many wall seconds")
    parser.add_argument("--core-only", action="store_true",
                        help="no ROS: the controller core in an in-process loop (vmpc-demo --core-only --help)")
    args = parser.parse_args(argv)
    if not 0.5 <= args.real_time_factor <= 20.0:
        raise SystemExit(f"{PROG}: error: --real-time-factor {args.real_time_factor:g} is out of "
                         "range [0.5, 20]")
    spec = spec_from_args(args, True, args.real_time_factor)
    from vmpc_ros.tools.graph_recorder import record_run
    return record_run(PROG, spec, args.out, args.timeout, Graph)


if __name__ == "__main__":
    sys.exit(main())
