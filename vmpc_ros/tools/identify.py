"""vmpc-identify: the steering actuator's lag and dead time (and the speed loop's) from a recorded
drive, written into a copy of a vehicle YAML.

Reads /command and /actuator_feedback (sensor_msgs/JointState, vmpc_ros/ros/interfaces.py
convention) from the bag (vmpc_ros.identification.recording), fits a first-order lag plus dead
time to each actuator (vmpc_ros.identification.actuator; the steering with the vehicle's rate
and angle limits) and writes --out: the --vehicle YAML as it is, with the vehicle schema's
steering actuator keys (vmpc_ros.core.params, modelled by the controller) set at the top level,
where the file had them (vmpc_ros.identification.vehicle_yaml):

    # Identified by vmpc-identify from BAG (N s): first-order lag plus dead time, ...
    # speed loop (not modelled by the controller): time constant ... s, dead time ... s
    steer_time_constant: ...          # s, +- ... (1 sigma)
    steer_dead_time: ...              # s, +- ... (1 sigma)

The speed loop (identified when the drive moved the speed command enough; the simulator's
proportional loop has speed_gain = 1 / time constant) is no vehicle key: it is written as
comment lines of the header only, and printed. Prints each value with its 1-sigma
uncertainty; --json FILE writes them as JSON too.
Exit code 0 when written; 2 with one line for a missing or unreadable bag, missing topics, a
drive with too little steering excitation, a bad vehicle YAML, identified values outside the
vehicle schema's ranges or an unwritable output.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from vmpc_ros.tools.cli import fail

PROG = "vmpc-identify"


def fit_record(fit) -> dict:
    return {"time_constant_s": fit.time_constant, "time_constant_std_s": fit.time_constant_std,
            "dead_time_s": fit.dead_time, "dead_time_std_s": fit.dead_time_std,
            "time_constant_std_jacobian_s": fit.time_constant_std_jacobian,
            "time_constant_std_jackknife_s": fit.time_constant_std_jackknife,
            "dead_time_std_jacobian_s": fit.dead_time_std_jacobian,
            "dead_time_std_jackknife_s": fit.dead_time_std_jackknife,
            "rms_residual": fit.rms_residual, "fit_percent": fit.fit_percent,
            "samples": fit.samples, "moves": fit.excitation.moves,
            "duration_s": fit.excitation.duration}


def describe(name: str, fit, unit: str) -> str:
    return (f"{name}: time constant {fit.time_constant:.4f} +- {fit.time_constant_std:.4f} s, "
            f"dead time {fit.dead_time:.4f} +- {fit.dead_time_std:.4f} s (1 sigma; "
            f"{fit.samples} samples, {fit.excitation.moves} moves, rms residual "
            f"{fit.rms_residual:.2g} {unit}, fit {fit.fit_percent:.1f} %)")


def speed_comment(result) -> str:
    """The header's speed-loop lines (the controller does not model the speed loop)."""
    fit = result.speed
    if fit is None:
        return f"Speed loop not identified: {result.speed_reason}."
    return (f"Speed loop (no vehicle key: the controller does not model it): time constant "
            f"{fit.time_constant:.4g} +- {fit.time_constant_std:.2g} s\n"
            f"(speed_gain = 1 / time constant), dead time {fit.dead_time:.4g} "
            f"+- {fit.dead_time_std:.2g} s.")


def load_vehicle_text(prog: str, name: str):
    """(path, text, VehicleParams) of --vehicle: 'sedan', 'chassis' or a file."""
    import yaml

    from vmpc_ros.core.params import ConfigError, vehicle_from_mapping
    from vmpc_ros.tools.cli import vehicle_file
    path = vehicle_file(name)
    try:
        text = path.read_text()
    except OSError as exc:
        fail(prog, f"--vehicle {path}: cannot read ({exc.strerror})")
    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        fail(prog, f"--vehicle {path}: not valid YAML ({str(exc).splitlines()[0]})")
    if not isinstance(tree, dict):
        fail(prog, f"--vehicle {path}: expected a mapping at the top level")
    try:
        vehicle = vehicle_from_mapping(tree, str(path))
    except ConfigError as exc:
        fail(prog, str(exc))
    return path, text, vehicle


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("bag", type=Path, help="bag directory (or .mcap / .db3 file)")
    parser.add_argument("--vehicle", default="chassis",
                        help="vehicle YAML to copy: 'sedan', 'chassis' or a file "
                             "(default chassis); its max_steer_rate and max_steer_angle are "
                             "the steering model's limits")
    parser.add_argument("--out", type=Path, required=True, help="vehicle YAML to write")
    parser.add_argument("--command-topic", default="/command")
    parser.add_argument("--feedback-topic", default="/actuator_feedback")
    parser.add_argument("--max-dead-time", type=float, default=0.5,
                        help="largest dead time searched, s (default 0.5)")
    parser.add_argument("--no-speed", action="store_true", help="identify the steering only")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    if not (math.isfinite(args.max_dead_time) and 0.0 < args.max_dead_time <= 2.0):
        fail(PROG, f"--max-dead-time {args.max_dead_time:g} is out of range (0, 2] s")
    if args.out.is_dir():
        fail(PROG, f"--out {args.out} is a directory (a YAML file is written)")

    import yaml

    from vmpc_ros.bags.reader import BagError
    from vmpc_ros.core.params import ConfigError, vehicle_from_mapping
    from vmpc_ros.identification.actuator import IdentificationError
    from vmpc_ros.identification.drive import identify_drive
    from vmpc_ros.identification.recording import read_actuator_recording
    from vmpc_ros.identification.vehicle_yaml import MARK, KeyValue, with_actuator_keys

    vehicle_path, text, vehicle = load_vehicle_text(PROG, args.vehicle)
    try:
        rec = read_actuator_recording(args.bag, args.command_topic, args.feedback_topic)
        result = identify_drive(rec, vehicle, args.max_dead_time, speed=not args.no_speed)
    except (BagError, IdentificationError) as exc:
        fail(PROG, str(exc))
    except (ValueError, TypeError, KeyError) as exc:  # a malformed message in the bag
        fail(PROG, f"{args.bag}: cannot identify from it ({type(exc).__name__}: {exc})")

    values = [KeyValue("steer_time_constant", result.steer.time_constant,
                       result.steer.time_constant_std, "s"),
              KeyValue("steer_dead_time", result.steer.dead_time, result.steer.dead_time_std,
                       "s")]
    header = (f"{MARK} from {args.bag.resolve().name} "
              f"({result.steer.excitation.duration:.0f} s): first-order lag plus dead time,\n"
              f"command -> measured (actuator_feedback), +- 1 sigma.\n{speed_comment(result)}")
    try:
        out_text = with_actuator_keys(text, values, header)
    except ValueError as exc:
        fail(PROG, f"cannot write {args.out}: {exc}")
    try:  # the written file must load as a vehicle (the schema's ranges)
        vehicle_from_mapping(yaml.safe_load(out_text), str(args.out))
    except ConfigError as exc:
        fail(PROG, f"identified values outside the vehicle schema, nothing written: {exc}")
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(out_text)
        if args.json is not None:
            record = {"bag": str(args.bag), "vehicle": str(vehicle_path), "out": str(args.out),
                      "steer": fit_record(result.steer),
                      "speed": fit_record(result.speed) if result.speed else None,
                      "speed_reason": result.speed_reason, "skipped_messages": rec.skipped}
            args.json.write_text(json.dumps(record, indent=2) + "\n")
    except OSError as exc:
        fail(PROG, f"cannot write {args.out}: {exc}")
    print(f"{PROG}: {describe('steering', result.steer, 'rad')}")
    if result.speed is not None:
        print(f"{PROG}: {describe('speed loop', result.speed, 'm/s')}")
    else:
        print(f"{PROG}: speed loop not identified: {result.speed_reason}")
    if rec.skipped:
        print(f"{PROG}: warning: {rec.skipped} message(s) could not be decoded and were skipped",
              file=sys.stderr)
    print(f"{PROG}: wrote {args.out} ({', '.join(v.key for v in values)} at the top level; "
          f"the speed loop as a comment only)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
