"""vmpc-eval's road options beyond --scenario / --path-file: map roads, conditioning, the
curvature speed profile, and the reference file it writes.

--map FILE (a lanelet2 `.osm` map or a CommonRoad `.xml` scenario) with --route IDS or
--route-start ID --route-goal ID (routed by the map library), --map-origin LAT,LON for a
lanelet2 map; --no-condition uses a CSV or map road as it stands (default: conditioned,
--tolerance M, --spacing M); --speed-profile curvature makes the reference speed the curvature
profile (vmpc_ros.maps.speed_profile, --max-lateral-accel, --max-accel, --max-decel) capped at
the one --speed-kmh. The roads are read by vmpc_ros.maps.reference.load_reference, the loader
path_server uses, bounded by the vehicle's minimum turning radius.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from vmpc_ros.core.params import VehicleParams
from vmpc_ros.maps.conditioning import DEFAULT_SPACING, DEFAULT_TOLERANCE, min_turning_radius
from vmpc_ros.maps.reference import (
    Reference,
    RoadError,
    RoadSource,
    load_reference,
    with_speed_profile,
    write_reference_csv,
)
from vmpc_ros.maps.route import MAP_SUFFIXES, MapError, parse_route
from vmpc_ros.maps.speed_profile import SpeedLimits
from vmpc_ros.sim.scenarios import MAX_ABS_CURVATURE, Scenario, ScenarioError, built_in
from vmpc_ros.tools.cli import fail

__all__ = ["add_road_arguments", "resolve_road", "profile_speeds", "write_tracked_reference"]


def add_road_arguments(parser: argparse.ArgumentParser, road_group) -> None:
    road_group.add_argument("--map", help="road from a lane map: a lanelet2 OSM map (.osm) or a "
                                          "CommonRoad scenario (.xml); needs a route")
    g = parser.add_argument_group("map roads and conditioning")
    g.add_argument("--route", default="", help="lanelet ids in driving order, e.g. 1001,1002")
    g.add_argument("--route-start", type=int, default=None, help="start lanelet id (routed)")
    g.add_argument("--route-goal", type=int, default=None, help="goal lanelet id (routed)")
    g.add_argument("--map-origin", default="",
                   help="lat,lon (deg) of a lanelet2 map's origin (default: its first node)")
    g.add_argument("--no-condition", action="store_true",
                   help="use a CSV or map road as it stands (default: conditioned)")
    g.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help="conditioning: largest vertex deviation, m "
                        f"(default {DEFAULT_TOLERANCE:g})")
    g.add_argument("--spacing", type=float, default=DEFAULT_SPACING,
                   help=f"conditioning: point spacing, m (default {DEFAULT_SPACING:g})")
    g.add_argument("--speed-profile", default="constant", choices=("constant", "curvature"),
                   help="curvature: the speed from the reference's curvature and the limits "
                        "below, capped at the one --speed-kmh")
    g.add_argument("--max-lateral-accel", type=float, default=2.0, help="m/s^2 (default 2)")
    g.add_argument("--max-accel", type=float, default=1.0, help="m/s^2 (default 1)")
    g.add_argument("--max-decel", type=float, default=1.5, help="m/s^2 (default 1.5)")


def _origin(prog: str, text: str) -> tuple[float, float] | None:
    if not text:
        return None
    try:
        lat, lon = (float(v) for v in text.split(","))
    except ValueError:
        fail(prog, f"--map-origin {text!r} is not LAT,LON in degrees")
    return lat, lon


def resolve_road(prog: str, args: argparse.Namespace, vehicle: VehicleParams,
                 ) -> tuple[Scenario, Reference | None]:
    """The scenario to run (with the curvature profile as its speed when asked) and how it was
    read (None for a built-in --scenario); exits 2 with one line on any problem."""
    if args.tolerance <= 0.0 or args.spacing <= 0.0:
        fail(prog, "--tolerance and --spacing must be positive (m)")
    if args.speed_profile == "curvature" and (not args.speed_kmh or len(args.speed_kmh) != 1):
        fail(prog, "--speed-profile curvature needs one --speed-kmh (the cap)")
    if args.map and Path(args.map).suffix.lower() not in MAP_SUFFIXES:
        fail(prog, f"--map {args.map}: unknown map format {Path(args.map).suffix!r} "
                   "(.osm: lanelet2, .xml: CommonRoad)")
    if args.scenario:
        if args.route or args.route_start is not None or args.route_goal is not None:
            fail(prog, "--route, --route-start and --route-goal are for --map roads")
        try:
            scenario, ref = built_in(args.scenario), None
        except ScenarioError as exc:
            fail(prog, str(exc))
    else:
        road = args.map if args.map else str(args.path_file)
        route = None
        if args.map:
            try:
                route = parse_route(args.route, args.route_start, args.route_goal)
            except MapError as exc:
                fail(prog, f"--map {args.map}: {exc}")
        elif args.route or args.route_start is not None or args.route_goal is not None:
            fail(prog, "--route, --route-start and --route-goal are for --map roads")
        bound = min(MAX_ABS_CURVATURE,
                    1.0 / min_turning_radius(vehicle.wheelbase, vehicle.max_steer_angle))
        source = RoadSource(road, route, _origin(prog, args.map_origin), not args.no_condition,
                            args.tolerance, args.spacing)
        try:
            ref = load_reference(source, bound)
        except RoadError as exc:
            fail(prog, str(exc))
        scenario = ref.scenario
        if not args.quiet:
            print(f"{prog}: {ref.summary()}", file=sys.stderr, flush=True)
    if args.speed_profile == "curvature":
        try:
            limits = SpeedLimits(args.speed_kmh[0] / 3.6, args.max_lateral_accel,
                                 args.max_accel, args.max_decel)
        except ValueError as exc:
            fail(prog, str(exc))
        scenario = with_speed_profile(scenario, limits)
    return scenario, ref


def profile_speeds(args: argparse.Namespace) -> list[float | None] | None:
    """[None] (run the scenario's profile) with --speed-profile curvature, else None."""
    return [None] if args.speed_profile == "curvature" else None


def write_tracked_reference(directory, scenario: Scenario):
    """<directory>/<road>_reference.csv: x, y, s, kappa[, v] of the tracked reference."""
    return write_reference_csv(directory / f"{scenario.name}_reference.csv", scenario.path,
                               scenario.speed_profile)
