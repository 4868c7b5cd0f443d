"""Shared command-line plumbing: the config files named by options, one-line errors with exit code
2."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import NoReturn

from vmpc_ros.core.params import (
    ConfigError,
    ControllerParams,
    VehicleParams,
    config_file,
    load_controller,
    load_vehicle,
    schedule_names,
)

CONTROLLERS = ("default", "vmpc", "mpc", "mpc_long")  # the default set; the YAML has more
# the controller configuration the node ships as its default: the controller YAML's `schedule:`
DEFAULT_CONTROLLER = "default"
VEHICLES = ("sedan", "chassis")


def fail(prog: str, message: str) -> NoReturn:
    print(f"{prog}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicle", default="sedan",
                        help="vehicle: 'sedan' (Table 1), 'chassis' (Section 5) or a YAML file")
    parser.add_argument("--controller-config", type=Path, default=None,
                        help="controller YAML (default: config/controller.yaml)")


def vehicle_file(name: str) -> Path:
    """The file of --vehicle: `sedan` and `chassis` are config/vehicle_<name>.yaml; any other
    name is a file, looked up as a node's vehicle_file (core.params.config_file)."""
    return config_file(f"vehicle_{name}.yaml" if name in VEHICLES else name)


def resolve_vehicle(prog: str, name: str) -> VehicleParams:
    path = vehicle_file(name)
    try:
        return load_vehicle(path)
    except ConfigError as exc:
        fail(prog, str(exc))


def resolve_controllers(prog: str, config: Path | None, names: list[str]) -> list[ControllerParams]:
    """The named schedules of the controller YAML; `default` is the one its `schedule:` picks
    (what the node runs without a `schedule` parameter), named `default`."""
    path = config_file(config or "", "controller.yaml")
    try:
        known = schedule_names(path)
        unknown = [n for n in names if n not in known and n != DEFAULT_CONTROLLER]
        if unknown:
            fail(prog, f"unknown controller {unknown[0]!r} (choose from "
                       f"{', '.join([DEFAULT_CONTROLLER, *known])})")
        return [dataclasses.replace(load_controller(path), name=DEFAULT_CONTROLLER)
                if n == DEFAULT_CONTROLLER and DEFAULT_CONTROLLER not in known
                else load_controller(path, n) for n in names]
    except ConfigError as exc:
        fail(prog, str(exc))


def speeds_ms(prog: str, speeds_kmh: list[float], low_kmh: float = 1.0,
              high_kmh: float = 170.0) -> list[float]:
    for v in speeds_kmh:
        if not (low_kmh <= v <= high_kmh):
            fail(prog, f"--speed-kmh {v:g} is out of range [{low_kmh:g}, {high_kmh:g}] km/h")
    return [v / 3.6 for v in speeds_kmh]
