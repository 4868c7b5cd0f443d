"""vmpc-demo --core-only: the controller core in closed loop on the built-in curved road.

Runs each controller (VMPC and the two MPC baselines by default) on the demo road of
`vmpc_ros.sim.roads.curved_road` with CommonRoad's single-track plant parameterized as the
Table 1 sedan, and prints the tracking figures (from the plant's ground truth).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.sim.closed_loop import run_closed_loop
from vmpc_ros.sim.plant import SingleTrackPlant
from vmpc_ros.sim.roads import curved_road, road_from_segments
from vmpc_ros.tools.cli import (
    CONTROLLERS,
    add_config_arguments,
    fail,
    resolve_controllers,
    resolve_vehicle,
    speeds_ms,
)

PROG = "vmpc-demo"  # run as `vmpc-demo --core-only ...`


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--controller", action="append", default=None,
                        help="controller schedule to run "
                             f"(repeatable; default: {', '.join(CONTROLLERS)})")
    parser.add_argument("--speed-kmh", type=float, action="append", default=None,
                        help="reference speed in km/h (repeatable; default 50)")
    parser.add_argument("--lateral-offset", type=float, default=0.0,
                        help="initial lateral offset from the path in m (left positive)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    vehicle = resolve_vehicle(PROG, args.vehicle)
    controllers = resolve_controllers(PROG, args.controller_config,
                                      args.controller or list(CONTROLLERS))
    speeds_kmh = args.speed_kmh or [50.0]
    speeds = speeds_ms(PROG, speeds_kmh)
    if abs(args.lateral_offset) > 3.0:
        fail(PROG, f"--lateral-offset {args.lateral_offset:g} is out of range [-3, 3] m")
    path = road_from_segments(curved_road())
    print(f"{PROG}: {vehicle.name} on the built-in curved road ({path.length:.0f} m, "
          f"max |kappa| {max(abs(path.curvature)):.3f} 1/m), single-track plant")
    header = (f"{'controller':<10} {'km/h':>5} {'max|e_y| m':>10} {'rms e_y m':>9} "
              f"{'max|e_phi| rad':>14} {'max|beta| rad':>13} {'rms steer rate':>14} "
              f"{'step mean ms':>12} {'step p99 ms':>11} {'done':>5}")
    print(header)
    runs = []
    for params in controllers:
        for v_kmh, v in zip(speeds_kmh, speeds):
            t0 = time.perf_counter()
            trace = run_closed_loop(PathTrackingController(vehicle, params),
                                    SingleTrackPlant(vehicle), path, v,
                                    lateral_offset=args.lateral_offset)
            wall = time.perf_counter() - t0
            m = trace.metrics()
            print(f"{params.name:<10} {v_kmh:>5.0f} {m.max_abs_lateral_error_m:>10.4f} "
                  f"{m.rms_lateral_error_m:>9.4f} {m.max_abs_heading_error_rad:>14.4f} "
                  f"{m.max_abs_sideslip_rad:>13.4f} {m.rms_steer_rate_rad_s:>14.4f} "
                  f"{1e3 * m.solve_time_mean_s:>12.3f} {1e3 * m.solve_time_p99_s:>11.3f} "
                  f"{'yes' if m.completed else 'NO':>5}")
            runs.append({"scenario": "curved_road", "speed_kmh": v_kmh, "controller": params.name,
                         **m.as_dict(), "simulated_s": float(trace.time[-1]), "wall_s": wall})
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(runs, indent=2) + "\n")
        print(f"{PROG}: wrote {args.json}")
    return 0 if all(r["completed"] for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
