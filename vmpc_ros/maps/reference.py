"""A road as path_server and vmpc-eval read it: built-in, CSV or map route -> the reference.

One loader for both, so that the node publishes what the evaluation tracks:

- built-in roads (`vmpc_ros.sim.scenarios.BUILT_IN`): used as generated (dense, exact
  curvature); never conditioned.
- CSV files (x, y[, kappa, v]): conditioned (`vmpc_ros.maps.conditioning`: the kappa column is
  then ignored, the curvature comes from the smooth result; v is carried over by arc length),
  or with condition=False used as they stand (kappa given or from the geometry).
- lanelet2 OSM maps (`.osm`) and CommonRoad scenarios (`.xml`) with a route
  (`vmpc_ros.maps.route`): the centre line along the route, conditioned (or, with
  condition=False, the raw centre-line polyline with its Menger curvature).

Every reference is then checked against max_abs_curvature (1/m: the tighter of a configured
bound and 1 / the vehicle's minimum turning radius), on its curvature and on its points' own
Menger curvature (`vmpc_ros.core.path.check_path_curvature`): too tight is refused with the
place and the radius. All problems are RoadError with a one-line message.

`speed_profile` makes the curvature speed profile (`vmpc_ros.maps.speed_profile`) the road's
speed; `write_reference_csv` writes what is tracked (x, y, s, kappa[, v]).
"""

from __future__ import annotations

import csv
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vmpc_ros.core.path import PathError, ReferencePath, check_path_curvature
from vmpc_ros.errors import VmpcError
from vmpc_ros.maps.conditioning import DEFAULT_SPACING, DEFAULT_TOLERANCE, Conditioned, condition
from vmpc_ros.maps.route import MAP_SUFFIXES, MapError, RouteSpec, load_route
from vmpc_ros.maps.speed_profile import SpeedLimits, curvature_speed_profile
from vmpc_ros.sim import scenarios
from vmpc_ros.sim.scenarios import Scenario, ScenarioError

__all__ = ["RoadError", "RoadSource", "Reference", "load_reference", "with_speed_profile",
           "write_reference_csv", "road_kind"]


class RoadError(VmpcError, ValueError):
    """A road that cannot be used; one line naming the problem."""


@dataclass(frozen=True)
class RoadSource:
    """road: a built-in name, a CSV file, or a `.osm` / `.xml` map (then `route` is needed;
    `origin` (lat, lon, deg) places a lanelet2 map, None = its first node). condition: smooth
    CSV and map roads; tolerance (m), spacing (m): see `conditioning.condition`."""

    road: str
    route: RouteSpec | None = None
    origin: tuple[float, float] | None = None
    condition: bool = True
    tolerance: float = DEFAULT_TOLERANCE
    spacing: float = DEFAULT_SPACING


@dataclass(frozen=True)
class Reference:
    """scenario: the reference path (and the CSV's v column or a speed profile, per point);
    kind: built-in, csv, lanelet2 or commonroad; conditioned: the conditioning report (None
    when used as it stands); lanelets: the route's lanelet ids (map roads)."""

    scenario: Scenario
    kind: str
    conditioned: Conditioned | None = None
    lanelets: tuple[int, ...] = ()

    def summary(self) -> str:
        text = f"{self.kind} road {self.scenario.name!r}"
        if self.lanelets:
            text += f", lanelets {','.join(map(str, self.lanelets))}"
        if self.conditioned is not None:
            return f"{text}: {self.conditioned.summary()}"
        return f"{text}: {self.scenario.path.x.size} points, {self.scenario.path.length:.1f} m"


def road_kind(road: str) -> str:
    road = road.strip()
    if road in scenarios.BUILT_IN:
        return "built-in"
    suffix = Path(road).suffix.lower()
    if suffix == ".osm":
        return "lanelet2"
    if suffix == ".xml":
        return "commonroad"
    if suffix == ".csv" or "/" in road:
        return "csv"
    raise RoadError(f"unknown road {road!r} (choose from {', '.join(scenarios.BUILT_IN)}, or "
                    f"give a CSV file or a map ({', '.join(MAP_SUFFIXES)}))")


def _conditioned(name: str, x, y, source: RoadSource, bound: float | None,
                 speed: np.ndarray | None,
                 raw_s: np.ndarray | None) -> tuple[Scenario, Conditioned]:
    c = condition(x, y, tolerance=source.tolerance, spacing=source.spacing,
                  max_abs_curvature=bound)
    profile = None
    if speed is not None:  # the v column, carried over by the fraction of arc length
        frac = c.path.s / c.path.length
        profile = np.interp(frac * raw_s[-1], raw_s, speed)
    return Scenario(name, c.path, (), speed_profile=profile), c


def load_reference(source: RoadSource, max_abs_curvature: float | None = None) -> Reference:
    """The reference of `source` (module docstring); RoadError with the reason."""
    road = source.road.strip()
    if not road:
        raise RoadError("road is empty (a built-in name, a CSV file or a map file)")
    bound = None if max_abs_curvature is None else float(max_abs_curvature)
    try:
        kind = road_kind(road)
        if kind in ("lanelet2", "commonroad") and source.route is None:
            raise RoadError(f"road {road!r}: a map road needs a route (a lanelet id list, or "
                            "a start and a goal lanelet)")
        if kind not in ("lanelet2", "commonroad") and source.route is not None:
            raise RoadError(f"road {road!r}: a route is only for map roads (.osm, .xml)")
        if kind == "built-in":
            ref = Reference(scenarios.built_in(road), kind)
        elif kind == "csv":
            if source.condition:
                raw = scenarios.from_csv(road, max_abs_curvature=None)
                sc, c = _conditioned(raw.name, raw.path.x, raw.path.y, source, bound,
                                     raw.speed_profile, np.asarray(raw.path.s))
                ref = Reference(sc, kind, c)
            else:
                ref = Reference(scenarios.from_csv(road), kind)
        else:
            route = load_route(road, source.route, source.origin)
            name = Path(road).stem
            if source.condition:
                sc, c = _conditioned(name, route.x, route.y, source, bound, None, None)
                ref = Reference(sc, kind, c, route.lanelets)
            else:
                path = ReferencePath.from_points(route.x, route.y)
                ref = Reference(Scenario(name, path, ()), kind, None, route.lanelets)
        if bound is not None:
            check_path_curvature(ref.scenario.path, bound)
    except (ScenarioError, PathError, MapError) as exc:
        text = str(exc)
        if text.startswith(f"{road}: "):  # the map readers name the file themselves
            text = text[len(road) + 2:]
        raise RoadError(f"road {road!r}: {text}") from None
    return ref


def with_speed_profile(scenario: Scenario, limits: SpeedLimits) -> Scenario:
    """The scenario with the curvature speed profile (capped at limits.max_speed) as its speed."""
    v = curvature_speed_profile(scenario.path, limits)
    return dataclasses.replace(scenario, speed_profile=v)


def write_reference_csv(path: str | Path, ref: ReferencePath, speed: np.ndarray | None = None,
                        ) -> Path:
    """x, y, s (m), kappa (1/m)[, v (m/s)] per point, with a header row."""
    p = Path(path)
    header = ["x", "y", "s", "kappa"] + (["v"] if speed is not None else [])
    cols = [ref.x, ref.y, ref.s, ref.curvature] + ([np.asarray(speed)] if speed is not None else [])
    with p.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for row in zip(*cols):
            w.writerow([f"{float(v):.9g}" for v in row])
    return p
