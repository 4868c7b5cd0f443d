"""vmpc-analyze: the tracking metrics and figures of a recorded run, from its bag.

Reads the bag's /ground_truth where recorded (simulation), else /odom (a real drive: the
localization's estimate), /path + /path_profile, /command and the controller's /diagnostics
(step times), and writes to --out DIR (see vmpc_ros.bags.analysis):
  metrics.json  a list with one run, with the keys of vmpc-eval's runs (scenario = the bag's
                name unless --scenario, speed_kmh = the path profile's top speed, controller,
                the tracking metrics, outcome, simulated_s, wall_s = the bag's duration)
  <stem>_<figure>.png  trajectory, lateral error, heading error, sideslip, front wheel angle
                and step time, as vmpc-eval's figures
The outputs appear in DIR only once all are written; an --out that cannot be created or written
(read-only, full disk) ends with one line and exit code 2 and leaves nothing behind. Exit code 0
when written; 2 with a one-line error for a missing or corrupt bag, a bag without the needed topics
or with unknown message types.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from vmpc_ros.tools.cli import fail
from vmpc_ros.tools.output import staged_output

PROG = "vmpc-analyze"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path, help="bag directory (or .mcap / .db3 file)")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--scenario", default=None, help="run name (default: the bag's name)")
    parser.add_argument("--controller", default="vmpc_controller",
                        help="controller label in metrics.json and the figures")
    args = parser.parse_args(argv)
    if args.out.exists() and not args.out.is_dir():
        fail(PROG, f"--out {args.out} exists and is not a directory")

    from vmpc_ros.bags.analysis import AnalysisError, analyze, write_figures
    from vmpc_ros.bags.reader import BagError, BagReader
    scenario = args.scenario or args.bag.resolve().name
    try:
        with BagReader(args.bag) as reader:
            rec, trace, record = analyze(reader, scenario, args.controller)
            lost = reader.lost
    except (BagError, AnalysisError) as exc:
        fail(PROG, str(exc))
    except (ValueError, TypeError, KeyError) as exc:  # a malformed message in the bag
        fail(PROG, f"{args.bag}: cannot analyse it ({type(exc).__name__}: {exc})")
    if lost:
        print(f"{PROG}: warning: {lost}", file=sys.stderr)
    with staged_output(PROG, args.out) as staging:
        figures = write_figures(trace, rec.reference, staging, scenario,
                                f"{scenario} ({rec.source})", args.controller)
        (staging / "metrics.json").write_text(json.dumps([record], indent=2) + "\n")
    m = trace.metrics()
    print(f"{PROG}: {record['outcome']}: {record['simulated_s']:.1f} s from {rec.source}, "
          f"{len(rec.commands)} commands, {len(rec.steps)} controller steps")
    print(f"{PROG}: max|e_y| {m.max_abs_lateral_error_m:.4f} m, rms e_y "
          f"{m.rms_lateral_error_m:.4f} m, max|e_phi| {m.max_abs_heading_error_rad:.4f} rad, "
          f"max|beta| {m.max_abs_sideslip_rad:.4f} rad, steer {m.steer_min_rad:.4f}.."
          f"{m.steer_max_rad:.4f} rad, rms steer rate {m.rms_steer_rate_rad_s:.4f} rad/s")
    print(f"{PROG}: wrote {args.out / 'metrics.json'} and {len(figures)} figures")
    return 0


if __name__ == "__main__":
    sys.exit(main())
