"""vmpc-rerun: re-run a recorded drive through the current controller code, offline (no DDS).

Feeds every recorded tick's inputs (odometry, path, time; see vmpc_ros.bags.rerun) through the
controller's per-tick logic with the given parameters and compares its commands with the
recorded ones: per field (steer, speed) the max |difference| and RMS, and the first tick that
differs by more than --tolerance. Exit code 0: within the tolerance on every tick; 1: a
difference (a regression, or the intended effect of a change); 2: bad input (a missing or
corrupt bag, missing topics, unknown message types, a bad params file), with a one-line error.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from vmpc_ros.tools.cli import fail

PROG = "vmpc-rerun"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path, help="bag directory (or .mcap / .db3 file)")
    parser.add_argument("--params-file", type=Path, default=None,
                        help="the controller's ROS params file (/**: ros__parameters:, as "
                             "config/vmpc_controller.yaml); default: the parameters recorded at "
                             "the controller's start on /parameter_events")
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="override one parameter (repeatable), e.g. "
                             "weight_steer_increment=20000.0")
    parser.add_argument("--tolerance", type=float, default=1e-9,
                        help="largest difference that is no difference, in rad for the steer "
                             "and m/s for the speed (default 1e-9; 0 = bit-identical)")
    parser.add_argument("--json", type=Path, default=None, help="write the report to this file")
    args = parser.parse_args(argv)
    if not args.tolerance >= 0.0:
        fail(PROG, f"--tolerance {args.tolerance:g} must be >= 0")

    from vmpc_ros.bags.reader import BagError, BagReader
    from vmpc_ros.bags.rerun import RerunError, parse_override, read_params_file, rerun
    try:
        overrides = dict(parse_override(p) for p in args.param)
        values, source = None, ""
        if args.params_file is not None:
            values, source = read_params_file(args.params_file), str(args.params_file)
        with BagReader(args.bag) as reader:
            report = rerun(reader, values, source, overrides, args.tolerance)
            if reader.recovered:
                report = replace(report, notes=report.notes + (reader.lost,))
    except (BagError, RerunError) as exc:
        fail(PROG, str(exc))
    except (ValueError, TypeError, KeyError) as exc:  # a malformed value in the bag or params
        fail(PROG, f"{args.bag}: cannot re-run it ({type(exc).__name__}: {exc})")
    for line in report.lines():
        print(f"{PROG}: {line}")
    if args.json is not None:
        args.json.write_text(json.dumps(report.as_dict(), indent=2) + "\n")
    return 1 if report.differs else 0


if __name__ == "__main__":
    sys.exit(main())
