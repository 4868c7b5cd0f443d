"""vmpc-bench: time the controller step (build + solve) in a curved-road closed loop.

For each controller, runs the closed loop (sedan, single-track plant) for `--ticks` control
ticks on the built-in curved road (repeated as often as needed), `--rounds` times interleaved
with the other controllers, and times every `step()`:
build = error model, discretization, prediction and QP matrices (when re-linearized) plus the
free response; solve = OSQP update and solve. Printed: median, p99 and max of the total, the
medians of build and solve, how many ticks re-linearized, and the ratio of each controller's
median to mpc_long's. A
second pass re-linearizes every tick (`relinearize_speed_change = 0`): the cost of a tick whose
speed changed, i.e. the worst case of the default. `default` is the controller the node ships
(config/controller.yaml's `schedule:`), on the vehicle file's actuator model.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np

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

PROG = "vmpc-bench"


def figures(step: np.ndarray, build: np.ndarray, solve: np.ndarray, rebuilds: int) -> dict:
    return {"median_s": float(np.median(step)), "p99_s": float(np.percentile(step, 99)),
            "max_s": float(np.max(step)), "build_median_s": float(np.median(build)),
            "solve_median_s": float(np.median(solve)), "ticks": int(len(step)),
            "relinearized_ticks": int(rebuilds)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000,
                        help="control ticks per controller (>= 100)")
    parser.add_argument("--rounds", type=int, default=3,
                        help="interleaved rounds of --ticks ticks per controller (default 3)")
    parser.add_argument("--speed-kmh", type=float, default=50.0, help="reference speed (km/h)")
    parser.add_argument("--controller", action="append", default=None,
                        help=f"controller (repeatable; default: {', '.join(CONTROLLERS)})")
    parser.add_argument("--json", type=Path, default=None, help="write the figures as JSON")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    if args.ticks < 100:
        fail(PROG, f"--ticks {args.ticks} is too few (at least 100)")
    if not 1 <= args.rounds <= 20:
        fail(PROG, f"--rounds {args.rounds} is out of range [1, 20]")
    vehicle = resolve_vehicle(PROG, args.vehicle)
    controllers = resolve_controllers(PROG, args.controller_config,
                                      args.controller or list(CONTROLLERS))
    (speed,) = speeds_ms(PROG, [args.speed_kmh])
    period = controllers[0].control_period
    one_lap = road_from_segments(curved_road()).length
    laps = int(np.ceil((args.ticks + 50) * period * speed / one_lap)) + 1
    path = road_from_segments(curved_road() * laps)
    print(f"{PROG}: {args.rounds} x {args.ticks} ticks per controller "
          f"at {args.speed_kmh:g} km/h on "
          f"{path.length:.0f} m of curved road; {platform.python_version()}, "
          f"{os.cpu_count()} cpus")
    print(f"{'controller':<10} {'mode':<11} {'median ms':>9} {'p99 ms':>8} {'max ms':>8} "
          f"{'build ms':>8} {'solve ms':>8} {'relinearized':>12}")
    # Rounds interleave the controllers so that a slow phase of the machine (another process,
    # a noisy neighbour) does not land on one controller only; each round is a full closed loop
    # of --ticks ticks, and the figures pool the ticks of all rounds.
    samples: dict[tuple[str, str], list] = {}
    for _ in range(args.rounds):
        for params in controllers:
            for mode, tol in (("default", params.relinearize_speed_change), ("every_tick", 0.0)):
                p = dataclasses.replace(params, relinearize_speed_change=tol)
                trace = run_closed_loop(PathTrackingController(vehicle, p),
                                        SingleTrackPlant(vehicle), path, speed,
                                        max_time=(args.ticks - 0.5) * period)
                if len(trace.time) < args.ticks:
                    fail(PROG, f"{params.name}: the run ended after {len(trace.time)} ticks")
                samples.setdefault((params.name, mode), []).append(trace)
    results: dict[str, dict] = {}
    for (name, mode), traces in samples.items():
        fig = figures(np.concatenate([t.step_time for t in traces]),
                      np.concatenate([t.build_time for t in traces]),
                      np.concatenate([t.solve_time for t in traces]),
                      sum(t.rebuilds for t in traces))
        if mode == "default":
            results[name] = fig
        else:
            results[name]["every_tick"] = fig
        print(f"{name:<10} {mode:<11} {1e3 * fig['median_s']:>9.3f} "
              f"{1e3 * fig['p99_s']:>8.3f} {1e3 * fig['max_s']:>8.3f} "
              f"{1e3 * fig['build_median_s']:>8.3f} {1e3 * fig['solve_median_s']:>8.3f} "
              f"{fig['relinearized_ticks']:>12d}")
    if "mpc_long" in results:
        for name in [n for n in results if n != "mpc_long"]:
            ratio = results[name]["median_s"] / results["mpc_long"]["median_s"]
            ratio_every = (results[name]["every_tick"]["median_s"]
                           / results["mpc_long"]["every_tick"]["median_s"])
            print(f"{name} / mpc_long median: {ratio:.2f} (default), {ratio_every:.2f} "
                  "(every tick)")
            results[f"{name}_over_mpc_long_median"] = ratio
            results[f"{name}_over_mpc_long_median_every_tick"] = ratio_every
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2) + "\n")
        print(f"{PROG}: wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
