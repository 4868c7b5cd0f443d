"""vmpc-tune: tune the controller's weights and horizons on a scenario suite (Optuna, resumable).

The suite: built-in roads (`--scenario`, repeatable; default double_lane and highway) at
`--speed-kmh` (repeatable; default each road's paper speeds), or the pairs of `--condition
ROAD:KMH` (repeatable, e.g. double_lane:70 highway:120), on a grid of plant steering lag x
dead time (`--steer-lag`, `--dead-time`, repeatable; the controller is told the plant's values),
on the `--plant` with `--sensing` as in vmpc-eval. `--search` (repeatable) picks the decision
variables (vmpc_ros.tuning.study): `weights` (the four global cost weights, the default),
`band-weights` (the four weights of each speed band the suite reaches), `schedule` (N_s, the
long segment's count and step, N_c of each band the suite reaches). Each trial runs the
`schedule:` controller of `--controller-config` with the trial's values on every run of the
suite, on `--workers` local processes or the Dask cluster of `--scheduler ADDRESS`. Trial 0 of a
new study is the starting point. Objectives: worst max |e_y| and worst rms steering rate; a trial
with a run that did not complete is infeasible.

Writes to --out DIR:
  study.db         the Optuna study (SQLite); running again with the same DIR, suite and search
                   resumes it and adds --trials more trials
  controller.yaml  the starting controller YAML with the chosen trial's values: it loads as it
                   is in `vmpc-eval --controller-config DIR/controller.yaml --controller default`
                   and in the node (parameter controller_config)
  report.md, pareto.png, history.png, trials.json
Bad input ends with a one-line error and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import yaml

from vmpc_ros.core.params import ConfigError, config_file, load_controller
from vmpc_ros.evaluation import cluster
from vmpc_ros.evaluation.runner import Actuator, RunSpec
from vmpc_ros.sim.scenarios import BUILT_IN, built_in
from vmpc_ros.sim.sensed_loop import Sensing
from vmpc_ros.tools.cli import add_config_arguments, fail, resolve_vehicle, speeds_ms
from vmpc_ros.tools.evaluate import PLANTS, SENSING, make_plant_factory
from vmpc_ros.tuning import report, study

PROG = "vmpc-tune"


def parse(argv):
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, required=True,
                        help="trials to add (0..10000; 0: only re-choose and rewrite the outputs "
                             "of the study in --out)")
    parser.add_argument("--out", type=Path, required=True, help="study directory")
    parser.add_argument("--scenario", action="append", default=None,
                        help=f"built-in road to tune on (repeatable: {', '.join(BUILT_IN)})")
    parser.add_argument("--speed-kmh", type=float, action="append", default=None,
                        help="speed in km/h (repeatable; default: each road's paper speeds)")
    parser.add_argument("--condition", action="append", default=None, metavar="ROAD:KMH",
                        help="a built-in road at one speed (repeatable; instead of --scenario "
                             "and --speed-kmh)")
    parser.add_argument("--steer-lag", type=float, action="append", default=None, metavar="S",
                        help="plant steering time constant in s (repeatable grid axis)")
    parser.add_argument("--dead-time", type=float, action="append", default=None, metavar="S",
                        help="plant steering dead time in s (repeatable grid axis)")
    parser.add_argument("--plant", default="mb", help="mb (multi-body, default) or st")
    parser.add_argument("--sensing", default="realistic", help="realistic (default) or ideal")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the sensor noise and of the sampler (default 0)")
    parser.add_argument("--search", action="append", default=None,
                        help="decision variables (repeatable): weights (default), band-weights, "
                             "schedule")
    parser.add_argument("--steer-rate-ratio", type=float, default=1.25,
                        help="the chosen trial's worst rms steering rate is at most this times "
                             "the start's (default 1.25)")
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                        help="local worker processes (default: all cores)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run the trials' runs on this Dask scheduler's cluster")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    add_config_arguments(parser)
    return parser.parse_args(argv)


def _conditions(args) -> list[tuple[str, float | None]]:
    """(road name, km/h or None for the road's paper speeds) from --condition or --scenario x
    --speed-kmh."""
    if args.condition:
        if args.scenario or args.speed_kmh:
            fail(PROG, "--condition replaces --scenario and --speed-kmh: give one or the other")
        pairs = []
        for text in args.condition:
            name, _, kmh = text.partition(":")
            try:
                pairs.append((name, float(kmh)))
            except ValueError:
                fail(PROG, f"--condition {text!r} is not ROAD:KMH (e.g. highway:120)")
        return list(dict.fromkeys(pairs))
    names = args.scenario or ["double_lane", "highway"]
    return [(n, v) for n in dict.fromkeys(names) for v in (args.speed_kmh or [None])]


def suite(args, controller_max_speed: float) -> tuple[list, list[Actuator | None], str]:
    pairs = _conditions(args)
    for n, _ in pairs:
        if n not in BUILT_IN:
            fail(PROG, f"unknown scenario {n!r} (tuning uses the built-in roads: "
                       f"{', '.join(BUILT_IN)})")
    given = [v for _, v in pairs if v is not None]
    speeds_ms(PROG, given)
    for v in given:
        if v / 3.6 > controller_max_speed:
            fail(PROG, f"--speed-kmh {v:g} is above the controller's max_speed "
                       f"{controller_max_speed:g} m/s")
    roads = {n: built_in(n) for n, _ in pairs}
    conditions = [(roads[n], v) for n, given_v in pairs
                  for v in ([given_v] if given_v is not None else roads[n].speeds_kmh)]
    for opt, values, low in (("--steer-lag", args.steer_lag or [], 0.001),
                             ("--dead-time", args.dead_time or [], 0.0)):
        for v in values:
            if not (math.isfinite(v) and low <= v <= 0.5):
                fail(PROG, f"{opt} {v:g} is out of range [{low:g}, 0.5] s")
    if args.steer_lag is None and args.dead_time is None:
        grid: list[Actuator | None] = [None]
    else:
        grid = [Actuator(lag, dead, lag, dead) for lag in (args.steer_lag or [0.05])
                for dead in (args.dead_time or [0.0])]
    text = (f"roads {', '.join(f'{r.name} {v:g} km/h' for r, v in conditions)}; actuators "
            + ("the plant's default" if grid == [None] else
               ", ".join(f"lag {a.steer_lag:g} s dead {a.dead_time:g} s" for a in grid))
            + f"; plant {args.plant}; sensing {args.sensing}; seed {args.seed}")
    return conditions, grid, text


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    if not 0 <= args.trials <= 10000:
        fail(PROG, f"--trials {args.trials} is out of range [0, 10000]")
    if not 1 <= args.workers <= 256:
        fail(PROG, f"--workers {args.workers} is out of range [1, 256]")
    if not (math.isfinite(args.steer_rate_ratio) and args.steer_rate_ratio >= 1.0):
        fail(PROG, f"--steer-rate-ratio {args.steer_rate_ratio:g} must be >= 1")
    if args.plant not in PLANTS:
        fail(PROG, f"unknown plant {args.plant!r} (choose from {', '.join(PLANTS)})")
    if args.sensing not in SENSING:
        fail(PROG, f"unknown sensing {args.sensing!r} (choose from {', '.join(SENSING)})")
    if args.out.exists() and not args.out.is_dir():
        fail(PROG, f"--out {args.out} exists and is not a directory")
    vehicle = resolve_vehicle(PROG, args.vehicle)
    config = config_file(args.controller_config or "", "controller.yaml")
    try:
        start = load_controller(config)
        tree = yaml.safe_load(Path(config).read_text())
    except ConfigError as exc:
        fail(PROG, str(exc))
    except OSError as exc:
        fail(PROG, f"cannot read {config}: {exc.strerror}")
    sensing = None if args.sensing == "ideal" else Sensing(seed=args.seed)
    conditions, grid, suite_text = suite(args, start.max_speed)
    for name in args.search or []:
        if name not in study.SEARCHES:
            fail(PROG, f"unknown --search {name!r} (choose from {', '.join(study.SEARCHES)})")
    try:
        space = study.search_space(tree, args.search or ["weights"],
                                   [v / 3.6 for _, v in conditions])
    except ConfigError as exc:
        fail(PROG, f"{config}: {exc}")
    make_plant = make_plant_factory(args.plant, args.sensing)
    remote = cluster.executor(args.workers, args.scheduler)
    try:
        pool = remote.__enter__()
    except cluster.ClusterError as exc:
        fail(PROG, str(exc))
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        remote.__exit__(None, None, None)
        fail(PROG, f"cannot create --out {args.out}: {exc.strerror}")
    st = study.create_study(str(args.out / "study.db"), args.seed)
    recorded = st.user_attrs.get("suite")
    config_text = Path(config).read_text()
    # (a study written before --search existed searched the four global weights)
    default_space = study.search_space(tree, ["weights"], []).describe()
    if recorded is None:
        st.set_user_attr("suite", suite_text)
        st.set_user_attr("controller_config", config_text)
        st.set_user_attr("search", space.describe())
    elif recorded != suite_text or st.user_attrs.get("controller_config") != config_text:
        remote.__exit__(None, None, None)
        fail(PROG, f"{args.out / 'study.db'} holds a study of another suite or starting "
                   f"controller ({recorded}): use another --out")
    elif st.user_attrs.get("search", default_space) != space.describe():
        remote.__exit__(None, None, None)
        fail(PROG, f"{args.out / 'study.db'} holds a study of another search "
                   f"({st.user_attrs.get('search', default_space)}): use another --out")

    started = time.perf_counter()

    def evaluate(controller):
        specs = [RunSpec(sc, v, controller, act, label="trial") for act in grid
                 for sc, v in conditions]
        return [r.record() for r in cluster.run_on(pool, specs, vehicle, make_plant, sensing)]

    def on_trial(number, values, s):
        if not args.quiet:
            w = ", ".join(f"{k} {v:.4g}" for k, v in values.items())
            print(f"{PROG}: trial {number}: {w}: worst max|e_y| {s.max_abs_lateral_error_m:.4f} m, "
                  f"worst rms steer rate {s.rms_steer_rate_rad_s:.4f} rad/s, "
                  f"{s.runs - s.failed_runs}/{s.runs} runs completed "
                  f"({time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)

    try:
        study.run_trials(st, args.trials, tree, space, evaluate, on_trial)
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted: {len(study.rows(st, space.names))} trials kept in "
              f"{args.out / 'study.db'}; the same command resumes, --trials 0 writes the "
              "outputs", file=sys.stderr)
        return 130
    finally:
        remote.__exit__(None, None, None)
    trials = study.rows(st, space.names)
    front = study.pareto(trials)
    chosen = study.choose(trials, args.steer_rate_ratio)
    header = [f"Suite: {suite_text}; vehicle {vehicle.name}; starting point {config}.",
              f"Decision variables: {space.describe()}.",
              "Objectives: worst max |e_y| and worst rms steering rate over the suite's runs; "
              "a trial with a run that did not complete is infeasible. Chosen: the feasible "
              "trial with the smallest worst max |e_y| whose worst rms steering rate is at most "
              f"{args.steer_rate_ratio:g} x the start's."]
    values = chosen.values if chosen is not None else space.start()
    out_tree = study.apply(tree, values)
    note = ("# vmpc-tune: " + (f"trial {chosen.number} of {len(trials)}" if chosen is not None
                               else "no feasible trial: the starting values")
            + f"; suite: {suite_text}\n")
    tmp = args.out / ".controller.yaml.tmp"
    tmp.write_text(note + yaml.safe_dump(out_tree, sort_keys=False))
    try:
        load_controller(tmp)
    except ConfigError as exc:  # the search space lies inside the parameters' ranges
        tmp.unlink()
        fail(PROG, f"the chosen controller does not validate: {exc}")
    tmp.replace(args.out / "controller.yaml")
    report.plots(trials, front, chosen, args.out, f"vmpc-tune: {len(trials)} trials")
    (args.out / "report.md").write_text(report.markdown(trials, front, chosen, header,
                                                        space.names))
    (args.out / "trials.json").write_text(json.dumps(
        [{"number": t.number, "start": t.start, **t.values,
          "max_abs_lateral_error_m": t.max_abs_lateral_error_m,
          "rms_steer_rate_rad_s": t.rms_steer_rate_rad_s, "failed_runs": t.failed_runs}
         for t in trials], indent=2) + "\n")
    print(f"{PROG}: wrote {args.out}/controller.yaml, report.md, pareto.png, history.png; "
          f"{len(trials)} trials in the study"
          + ("" if chosen is None else
             f", chosen trial {chosen.number}: worst max|e_y| "
             f"{chosen.max_abs_lateral_error_m:.4f} m, worst rms steer rate "
             f"{chosen.rms_steer_rate_rad_s:.4f} rad/s")
          + f"; {time.perf_counter() - started:.0f} s wall")
    return 0 if chosen is not None else 1


if __name__ == "__main__":
    sys.exit(main())
