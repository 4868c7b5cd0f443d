"""vmpc-eval: reproduce the paper's simulation study (Section 4) on an open plant.

Runs every requested controller at every requested speed on a built-in road (`double_lane`,
`highway`), a road from a CSV file or a route through a lane map (lanelet2 / CommonRoad;
vmpc_ros.tools.road_options), on CommonRoad's multi-body plant (`--plant mb`, default)
or single-track plant (`--plant st`), with `--sensing realistic` (default: the graph's parts in
one process, so the figures are the ones the node would give: simulated lidar pose and IMU with
noise, bias and latency, seeded by --seed (repeatable: the runs are repeated per seed, the
records carry it), the localization filter, the controller node's tick
with its delay compensation, speed command and watchdogs, and --command-latency) or
`--sensing ideal` (the plant's ground truth straight into the controller core every period: the
paper's Section 4 set-up, kept for comparison with it), and writes to --out DIR:
  metrics.json  a list of runs (scenario, speed_kmh, controller, qp_solver, seed with realistic
                sensing, the tracking metrics, ...)
  report.md     the comparison table and VMPC's change against each baseline
  <road>_reference.csv  the reference tracked: x, y, s, kappa[, v]
  <scenario>_<speed>kmh_<figure>.png  trajectory, lateral error, heading error, sideslip,
                front wheel angle and step time, controllers overlaid
Actuator robustness (`vmpc_ros.evaluation.sweep`): `--steer-lag S` and `--dead-time S`
(repeatable) set the plant's steering actuator, and the runs are the grid road x speed x lag x
dead time x controller; the controller is told the plant's values unless `--model-steer-lag` /
`--model-dead-time` say otherwise (seconds, or `x0.5`: a factor of the plant's value).
`--sweep` is the grid lag {0.05, 0.1, 0.2, 0.3} s x dead time {0, 0.04, 0.08, 0.12} s on the
paper's five conditions (double_lane 15/50/70 km/h, highway 100/120 km/h), with the `default`
controller unless --controller is given. Runs go to `--workers N` local processes (default: all
cores), or with `--scheduler ADDRESS` to a Dask cluster (vmpc_ros.evaluation.cluster; a scheduler
that does not answer within 10 s is an error, exit code 2); the metrics, timings aside, depend
on neither. A grid of more than one cell writes,
instead of the figure sets, sweep_<controller>_completed.png and sweep_<controller>_max_ey.png
(heat maps) and the per-cell table in report.md; metrics.json then holds every run with
steer_lag_s, dead_time_s, model_steer_lag_s and model_dead_time_s.
Bad input ends with a one-line error and exit code 2 before anything is written; the outputs
appear in DIR only once every run has finished. An --out that cannot be created or written
(read-only, full disk), SIGTERM or Ctrl-C leave nothing behind (vmpc_ros.tools.output);
the first two end with one line and exit code 2.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import math
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

from vmpc_ros.evaluation import cluster, sweep
from vmpc_ros.evaluation.plots import plot_set
from vmpc_ros.evaluation.report import render
from vmpc_ros.evaluation.runner import Actuator, RunSpec, run_matrix
from vmpc_ros.sim.actuators import ActuatorParams
from vmpc_ros.sim.scenarios import BUILT_IN, built_in
from vmpc_ros.sim.sensed_loop import Sensing
from vmpc_ros.tools.cli import (
    CONTROLLERS,
    DEFAULT_CONTROLLER,
    add_config_arguments,
    fail,
    resolve_controllers,
    resolve_vehicle,
    speeds_ms,
)
from vmpc_ros.tools.output import staged_output
from vmpc_ros.tools.road_options import (
    add_road_arguments,
    profile_speeds,
    resolve_road,
    write_tracked_reference,
)

PROG = "vmpc-eval"
PLANTS = ("mb", "st")
SENSING = ("realistic", "ideal")


# RK4 sub-step of the multi-body plant with --sensing realistic (ideal keeps the plant's default
# 1 ms, so that its figures stay the paper-comparison ones). At 2 ms the plant costs half as
# much; on the highway at 100 km/h the lateral error differs from 1 ms by 1e-5 m (< 5e-5 m,
# test_sensed_loop.py) and the wheel-spin mode stays stable (the plant shortens the step below
# 8 m/s, multibody.stable_substep).
REALISTIC_MB_SUBSTEP = 0.002  # s


def make_plant_factory(name: str, sensing: str = "ideal"):
    if name == "mb":
        from vmpc_ros.sim.multibody import MultiBodyPlant
        if sensing == "realistic":
            return functools.partial(MultiBodyPlant, substep=REALISTIC_MB_SUBSTEP)
        return MultiBodyPlant
    from vmpc_ros.sim.plant import SingleTrackPlant
    return SingleTrackPlant


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    road = parser.add_mutually_exclusive_group()
    road.add_argument("--scenario", help=f"built-in road: {', '.join(BUILT_IN)}")
    road.add_argument("--path-file", type=Path,
                      help="road from a CSV file (columns x, y[, kappa, v])")
    add_road_arguments(parser, road)
    parser.add_argument("--speed-kmh", type=float, action="append", default=None,
                        help="speed in km/h (repeatable; default: the paper's speeds for a "
                             "built-in road, the file's v column for a CSV road)")
    parser.add_argument("--controller", action="append", default=None,
                        help=f"controller (repeatable; default: {', '.join(CONTROLLERS)})")
    parser.add_argument("--plant", default="mb",
                        help="mb (multi-body, default) or st (single-track)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--sensing", default="realistic",
                        help="realistic (default: sensors, localization filter and the node's "
                             "tick, as in the ROS graph: what the vehicle would do) or ideal "
                             "(ground truth straight into the controller: the paper's set-up)")
    parser.add_argument("--seed", type=int, action="append", default=None,
                        help="seed of the sensor noise (--sensing realistic; repeatable: every "
                             "run once per seed; default 0)")
    parser.add_argument("--command-latency", type=float, default=0.0,
                        help="s from a command's stamp to the actuators (--sensing realistic; "
                             "default 0, range 0..2)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_config_arguments(parser)
    add_actuator_arguments(parser)
    return parser


def _check_mode(args) -> Sensing | None:
    """--sweep against a road choice, --plant, --sensing; the Sensing of realistic sensing
    (None: ideal). Exits 2 with one line on a bad choice."""
    if args.sweep:
        if args.scenario or args.path_file or args.map or args.speed_kmh:
            fail(PROG, "--sweep runs the paper's five conditions: give no --scenario, "
                       "--path-file, --map or --speed-kmh (or a grid without --sweep)")
        args.controller = args.controller or [DEFAULT_CONTROLLER]
    elif not (args.scenario or args.path_file or args.map):
        fail(PROG, "one of --scenario, --path-file, --map or --sweep is required")
    if args.plant not in PLANTS:
        fail(PROG, f"unknown plant {args.plant!r} (choose from {', '.join(PLANTS)})")
    if args.sensing not in SENSING:
        fail(PROG, f"unknown sensing {args.sensing!r} (choose from {', '.join(SENSING)})")
    args.seed = list(dict.fromkeys(args.seed or [0]))
    if args.sensing != "realistic":
        if len(args.seed) > 1:
            fail(PROG, "several --seed values need --sensing realistic (ideal has no noise)")
        return None
    try:
        for seed in args.seed:
            sensing = Sensing(seed=seed, command_latency=args.command_latency)
    except ValueError as exc:
        fail(PROG, f"--seed / --command-latency: {exc}")
    return sensing


def _speeds(args, scenario, road_name, controllers) -> list[float | None]:
    """The speeds to run (km/h; None: the road's speed profile), each checked against the
    controllers' max_speed. Exits 2 with one line when there is none or one is too fast."""
    if args.sweep:
        speeds: list[float | None] | None = [v for _, v in sweep.PAPER_CONDITIONS]
    elif (speeds := profile_speeds(args)) is not None:
        speeds_ms(PROG, args.speed_kmh)
    elif args.speed_kmh:
        speeds = list(args.speed_kmh)
        speeds_ms(PROG, args.speed_kmh)
    elif scenario.speeds_kmh:
        speeds = list(scenario.speeds_kmh)
    elif scenario.speed_profile is not None:
        speeds = [None]
    else:
        fail(PROG, f"{road_name} has no v column: give --speed-kmh")
    if speeds == [None]:
        top = float(max(scenario.speed_profile))
        if top > controllers[0].max_speed:
            fail(PROG, f"{road_name}: speed profile reaches {top:g} m/s, above the "
                       f"controller's max_speed {controllers[0].max_speed:g} m/s")
    for c in controllers:
        for v in speeds:
            if v is not None and v / 3.6 > c.max_speed:
                fail(PROG, f"--speed-kmh {v:g} is above the controller's max_speed "
                           f"{c.max_speed:g} m/s")
    return speeds


def _progress_printer(args, specs: list[RunSpec]):
    """The runs' progress callback: a line per run at most every 2 s (none with --quiet)."""
    stamp = [time.perf_counter()]

    def progress(i: int, spec: RunSpec, frac: float) -> None:
        now = time.perf_counter()
        if args.quiet or (now - stamp[0] < 2.0 and frac > 0.0):
            return
        stamp[0] = now
        speed = "profile" if spec.speed_kmh is None else f"{spec.speed_kmh:g} km/h"
        print(f"{PROG}: run {i + 1}/{len(specs)} {spec.label} {spec.scenario.name} {speed}: "
              f"{100 * frac:3.0f} %", file=sys.stderr, flush=True)
    return progress


def _print_done(res) -> None:
    m, a = res.metrics, res.spec.actuator
    cell = "" if a is None else (f" lag {a.steer_lag:g} s dead {a.dead_time:g} s "
                                 f"(model {a.model_steer_lag:g}/{a.model_dead_time:g})")
    seed = "" if res.spec.seed is None else f" seed {res.spec.seed}"
    print(f"{PROG}: done {res.spec.label} {res.spec.scenario.name} "
          f"{res.record()['speed_kmh']}{cell}{seed}: max|e_y| "
          f"{m.max_abs_lateral_error_m:.4f} m, {res.trace.outcome}, "
          f"{res.real_time_factor:.1f}x real time "
          f"({res.cpu_real_time_factor:.1f}x per CPU second)", file=sys.stderr,
          flush=True)


def _notes(args, vehicle, conditions, sensing: Sensing | None) -> list[str]:
    """The report's set-up note: plant, vehicle, roads, sensing, where the metrics come from."""
    plant_label = "CommonRoad multi-body" if args.plant == "mb" else "CommonRoad single-track"
    return [f"Plant: {plant_label}"
            f" ({vehicle.name}); roads: "
            + ", ".join(f"{sc.name} ({sc.path.length:.0f} m)"
                        for sc in {id(c[0]): c[0] for c in conditions}.values())
            + ("; sensing: ideal (ground truth into the controller core)"
               if sensing is None else
               "; sensing: realistic (simulated lidar + IMU, seed "
               f"{', '.join(str(s) for s in args.seed)}, "
               "localization filter, the node's tick, command latency "
               f"{sensing.command_latency:g} s)")
            + "; metrics from the plant's ground truth; step time = controller build + "
            "solve on this machine."]


def _write_report(args, staging: Path, results, grid, notes: list[str], scenario,
                  vehicle) -> int:
    """report.md, metrics.json and the figures (a figure set per road and speed, or the heat
    maps of a grid) into `staging`; the number of figures."""
    records = [r.record() for r in results]
    names = list(dict.fromkeys(r.spec.label for r in results))
    figures = 0
    if len(grid) == 1:
        several = len(args.seed) > 1
        groups = defaultdict(list)
        for r in results:
            groups[(r.spec.scenario.name, r.spec.speed_kmh, r.spec.seed)].append(r)
        for (road, speed, seed), rs in groups.items():
            label = ("profile" if speed is None else f"{speed:g}kmh") + \
                (f"_seed{seed}" if several else "")
            title = f"{road}, {'speed profile' if speed is None else f'{speed:g} km/h'}" + \
                (f", seed {seed}" if several else "")
            figures += len(plot_set([(r.spec.label, r.trace) for r in rs],
                                    rs[0].spec.scenario.path, staging, f"{road}_{label}",
                                    title))
        text = render(records, f"vmpc-eval: {scenario.name if not args.sweep else 'sweep'}",
                      notes)
    else:
        title = f"vmpc-eval sweep ({vehicle.name}, {args.plant} plant)"
        for name in names:
            figures += len(sweep.heat_maps(records, name, staging, title))
        text = (f"# {title}\n\n" + "\n".join(notes) + "\n\n" + sweep.table(records, names))
    (staging / "report.md").write_text(text)
    (staging / "metrics.json").write_text(json.dumps(records, indent=2) + "\n")
    return figures


def _print_summary(args, results, figures: int, reference, wall: float) -> None:
    table = sum(r.wall_time for r in results)
    cpu = sum(r.cpu_time for r in results)
    simulated = sum(float(r.trace.time[-1]) for r in results)
    written = "" if reference is None else f", {reference.name}"
    print(f"{PROG}: wrote {args.out}/metrics.json, report.md{written} and {figures} figures; "
          f"{len(results)} runs, {simulated:.0f} s simulated in {table:.0f} s of run time "
          f"({simulated / table:.1f}x real time; {cpu:.0f} s of CPU time, "
          f"{simulated / cpu:.1f}x), {wall:.0f} s wall on "
          + (f"{args.workers} workers" if args.scheduler is None else args.scheduler))


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    grid = actuator_grid(args)
    sensing = _check_mode(args)
    vehicle = resolve_vehicle(PROG, args.vehicle)
    if args.sweep:
        roads = {name: built_in(name) for name, _ in sweep.PAPER_CONDITIONS}
        scenario = roads["double_lane"]
    else:
        scenario, _ = resolve_road(PROG, args, vehicle)
    road_name = args.path_file or args.map or args.scenario
    controllers = resolve_controllers(PROG, args.controller_config,
                                      args.controller or list(CONTROLLERS))
    speeds = _speeds(args, scenario, road_name, controllers)
    if args.out.exists() and not args.out.is_dir():
        fail(PROG, f"--out {args.out} exists and is not a directory")
    make_plant = make_plant_factory(args.plant, args.sensing)

    if args.sweep:
        conditions = [(roads[name], v) for name, v in sweep.PAPER_CONDITIONS]
    else:
        conditions = [(scenario, v) for v in speeds]
    seeds = [None] if sensing is None else args.seed
    specs = [RunSpec(sc, v, c, act, label=c.name, seed=seed) for act in grid
             for sc, v in conditions for seed in seeds for c in controllers]
    progress = _progress_printer(args, specs)

    remote = contextlib.ExitStack()
    if args.scheduler is not None:
        try:
            pool = remote.enter_context(cluster.executor(scheduler=args.scheduler))
        except cluster.ClusterError as exc:
            fail(PROG, str(exc))
    started = time.perf_counter()
    with remote, staged_output(PROG, args.out) as staging:
        results = []
        for res in (run_matrix(specs, vehicle, make_plant, progress, sensing=sensing,
                               workers=args.workers) if args.scheduler is None else
                    cluster.run_on(pool, specs, vehicle, make_plant, sensing, progress)):
            results.append(res)
            if not args.quiet:
                _print_done(res)
        figures = _write_report(args, staging, results, grid,
                                _notes(args, vehicle, conditions, sensing), scenario, vehicle)
        reference = None if args.sweep else write_tracked_reference(staging, scenario)
    _print_summary(args, results, figures, reference, time.perf_counter() - started)
    return 0 if all(r.metrics.completed for r in results) else 1


def add_actuator_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--steer-lag", type=float, action="append", default=None, metavar="S",
                        help="plant steering time constant in s (repeatable: a grid axis; "
                             "default: the plant's 0.05 s)")
    parser.add_argument("--dead-time", type=float, action="append", default=None, metavar="S",
                        help="plant steering dead time in s (repeatable: a grid axis; default 0)")
    parser.add_argument("--model-steer-lag", default=None, metavar="S|xF",
                        help="steering lag the controller is told: seconds or xF (F times the "
                             "plant's; default: the plant's)")
    parser.add_argument("--model-dead-time", default=None, metavar="S|xF",
                        help="dead time the controller is told (as --model-steer-lag)")
    parser.add_argument("--sweep", action="store_true",
                        help="lag {0.05, 0.1, 0.2, 0.3} s x dead time {0, 0.04, 0.08, 0.12} s "
                             "x the paper's five conditions")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="local worker processes (default: all cores)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run on the Dask cluster of this scheduler (e.g. "
                             "tcp://127.0.0.1:8786) instead of local workers")


def actuator_grid(args) -> list[Actuator | None]:
    """The actuator cells the options ask for ([None]: the plant's default, as without them)."""
    if not 1 <= args.workers <= 256:
        fail(PROG, f"--workers {args.workers} is out of range [1, 256]")
    lags = args.steer_lag or (list(sweep.SWEEP_LAGS) if args.sweep else None)
    deads = args.dead_time or (list(sweep.SWEEP_DEAD_TIMES) if args.sweep else None)
    if lags is None and deads is None and args.model_steer_lag is None \
            and args.model_dead_time is None:
        return [None]
    for opt, values, low in (("--steer-lag", lags or [], 0.001), ("--dead-time", deads or [], 0.0)):
        for v in values:
            if not (math.isfinite(v) and low <= v <= 0.5):
                fail(PROG, f"{opt} {v:g} is out of range [{low:g}, 0.5] s")
    try:
        model_lag = sweep.ModelValue.parse(args.model_steer_lag or "x1")
        model_dead = sweep.ModelValue.parse(args.model_dead_time or "x1")
    except ValueError as exc:
        fail(PROG, f"--model-steer-lag/--model-dead-time: {exc}")
    default = ActuatorParams()
    return [Actuator(lag, dead, model_lag.of(lag), model_dead.of(dead))
            for lag in (lags or [default.steer_time_constant])
            for dead in (deads or [default.steer_dead_time])]

if __name__ == "__main__":
    sys.exit(main())
