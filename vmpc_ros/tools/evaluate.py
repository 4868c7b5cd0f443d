"""vmpc-eval: reproduce the paper's simulation study (Section 4) on an open plant.

Runs every requested controller at every requested speed on a built-in road (`double_lane`,
`highway`) or a road from a CSV file, on CommonRoad's multi-body plant (`--plant mb`, default)
or single-track plant (`--plant st`), and writes to --out DIR:
  metrics.json  a list of runs (scenario, speed_kmh, controller, the tracking metrics, ...)
  report.md     the comparison table and VMPC's change against each baseline
  <scenario>_<speed>kmh_<figure>.png  trajectory, lateral error, heading error, sideslip,
                front wheel angle and step time, controllers overlaid
Bad input ends with a one-line error and exit code 2 before anything is written; the outputs
appear in DIR only once every run has finished. An --out that cannot be created or written
(read-only, full disk), SIGTERM or Ctrl-C leave nothing behind (vmpc_ros.tools.output);
the first two end with one line and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

from vmpc_ros.evaluation.plots import plot_set
from vmpc_ros.evaluation.report import render
from vmpc_ros.evaluation.runner import RunSpec, run_matrix
from vmpc_ros.sim.scenarios import BUILT_IN, ScenarioError, built_in, from_csv
from vmpc_ros.tools.output import staged_output
from vmpc_ros.tools.cli import (CONTROLLERS, add_config_arguments, fail, resolve_controllers,
                                resolve_vehicle, speeds_ms)

PROG = "vmpc-eval"
PLANTS = ("mb", "st")


def make_plant_factory(name: str):
    if name == "mb":
        from vmpc_ros.sim.multibody import MultiBodyPlant
        return MultiBodyPlant
    from vmpc_ros.sim.plant import SingleTrackPlant
    return SingleTrackPlant


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    road = parser.add_mutually_exclusive_group(required=True)
    road.add_argument("--scenario", help=f"built-in road: {', '.join(BUILT_IN)}")
    road.add_argument("--path-file", type=Path, help="road from a CSV file (columns x, y[, kappa, v])")
    parser.add_argument("--speed-kmh", type=float, action="append", default=None,
                        help="speed in km/h (repeatable; default: the paper's speeds for a "
                             "built-in road, the file's v column for a CSV road)")
    parser.add_argument("--controller", action="append", default=None,
                        help=f"controller (repeatable; default: {', '.join(CONTROLLERS)})")
    parser.add_argument("--plant", default="mb", help="mb (multi-body, default) or st (single-track)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_config_arguments(parser)
    args = parser.parse_args(argv)

    if args.plant not in PLANTS:
        fail(PROG, f"unknown plant {args.plant!r} (choose from {', '.join(PLANTS)})")
    try:
        scenario = built_in(args.scenario) if args.scenario else from_csv(args.path_file)
    except ScenarioError as exc:
        fail(PROG, str(exc))
    vehicle = resolve_vehicle(PROG, args.vehicle)
    controllers = resolve_controllers(PROG, args.controller_config,
                                      args.controller or list(CONTROLLERS))
    if args.speed_kmh:
        speeds: list[float | None] = list(args.speed_kmh)
        speeds_ms(PROG, args.speed_kmh)
    elif scenario.speeds_kmh:
        speeds = list(scenario.speeds_kmh)
    elif scenario.speed_profile is not None:
        speeds = [None]
        top = float(max(scenario.speed_profile))
        if top > controllers[0].max_speed:
            fail(PROG, f"{args.path_file}: speed profile reaches {top:g} m/s, above the "
                       f"controller's max_speed {controllers[0].max_speed:g} m/s")
    else:
        fail(PROG, f"{args.path_file} has no v column: give --speed-kmh")
    for c in controllers:
        for v in speeds:
            if v is not None and v / 3.6 > c.max_speed:
                fail(PROG, f"--speed-kmh {v:g} is above the controller's max_speed "
                           f"{c.max_speed:g} m/s")
    if args.out.exists() and not args.out.is_dir():
        fail(PROG, f"--out {args.out} exists and is not a directory")
    make_plant = make_plant_factory(args.plant)

    specs = [RunSpec(scenario, v, c) for v in speeds for c in controllers]
    stamp = [time.perf_counter()]

    def progress(i: int, spec: RunSpec, frac: float) -> None:
        now = time.perf_counter()
        if args.quiet or (now - stamp[0] < 2.0 and frac > 0.0):
            return
        stamp[0] = now
        speed = "profile" if spec.speed_kmh is None else f"{spec.speed_kmh:g} km/h"
        print(f"{PROG}: run {i + 1}/{len(specs)} {spec.controller.name} {scenario.name} {speed}: "
              f"{100 * frac:3.0f} %", file=sys.stderr, flush=True)

    with staged_output(PROG, args.out) as staging:
        results = []
        for res in run_matrix(specs, vehicle, make_plant, progress):
            results.append(res)
            if not args.quiet:
                m = res.metrics
                print(f"{PROG}: done {res.spec.controller.name} {scenario.name} "
                      f"{res.record()['speed_kmh']}: max|e_y| {m.max_abs_lateral_error_m:.4f} m, "
                      f"{res.trace.outcome}, "
                      f"{res.real_time_factor:.1f}x real time", file=sys.stderr, flush=True)
        records = [r.record() for r in results]
        groups = defaultdict(list)
        for r in results:
            groups[r.spec.speed_kmh].append(r)
        for speed, rs in groups.items():
            label = "profile" if speed is None else f"{speed:g}kmh"
            title = f"{scenario.name}, {'speed profile' if speed is None else f'{speed:g} km/h'}"
            plot_set([(r.spec.controller.name, r.trace) for r in rs], scenario.path, staging,
                     f"{scenario.name}_{label}", title)
        notes = [f"Plant: {'CommonRoad multi-body' if args.plant == 'mb' else 'CommonRoad single-track'}"
                 f" ({vehicle.name}); road: {scenario.name} ({scenario.path.length:.0f} m); "
                 "metrics from the plant's ground truth; step time = controller build + solve "
                 "on this machine."]
        (staging / "report.md").write_text(render(records, f"vmpc-eval: {scenario.name}", notes))
        (staging / "metrics.json").write_text(json.dumps(records, indent=2) + "\n")
    table = sum(r.wall_time for r in results)
    simulated = sum(float(r.trace.time[-1]) for r in results)
    print(f"{PROG}: wrote {args.out}/metrics.json, report.md and {6 * len(groups)} figures; "
          f"{simulated:.0f} s simulated in {table:.0f} s ({simulated / table:.1f}x real time)")
    return 0 if all(r.metrics.completed for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
