"""A route through a lane map and the reference it gives: the lane centre line along it.

A route is either an explicit list of lanelet ids (each must follow the one before it without a
lane change) or a start and a goal lanelet, routed by the map library's own routing
(`lanelet2.routing` for lanelet2 OSM maps, `Lanelet.all_lanelets_by_merging_successors_from_lanelet`
for CommonRoad scenarios). `load_route` picks the reader from the file name (`.osm`: lanelet2,
`.xml`: CommonRoad) and returns the centre-line vertices of the route, joined where consecutive
lanelets meet: a sparse polyline, to be conditioned (`vmpc_ros.maps.conditioning`). Every
problem (unreadable or malformed map, unknown lanelet, a list whose lanelets do not follow each
other, no route from start to goal) is a MapError with a one-line message naming it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vmpc_ros.errors import VmpcError

__all__ = ["MapError", "RouteSpec", "MapRoute", "parse_route", "load_route", "MAP_SUFFIXES",
           "join_centre_lines"]

MAP_SUFFIXES = (".osm", ".xml")
JOIN_DISTANCE = 1e-3  # m: consecutive centre lines whose ends are closer are joined there


class MapError(VmpcError, ValueError):
    """A map or a route that cannot be used; the message is one line naming the problem."""


@dataclass(frozen=True)
class RouteSpec:
    """Either `lanelets` (the route, in driving order) or `start` and `goal` (to be routed)."""

    lanelets: tuple[int, ...] = ()
    start: int | None = None
    goal: int | None = None

    def __post_init__(self):
        if bool(self.lanelets) == (self.start is not None or self.goal is not None):
            raise MapError("give either a lanelet id list or a start and a goal lanelet")
        if not self.lanelets and (self.start is None or self.goal is None):
            raise MapError("routing needs both a start and a goal lanelet")

    def describe(self) -> str:
        if self.lanelets:
            return "lanelets " + ",".join(str(i) for i in self.lanelets)
        return f"from lanelet {self.start} to {self.goal}"


@dataclass(frozen=True)
class MapRoute:
    """The route's lanelet ids (driving order) and its centre-line vertices x, y (m, map)."""

    source: str
    lanelets: tuple[int, ...]
    x: np.ndarray
    y: np.ndarray
    routed: bool


def _ids(text: str, what: str) -> tuple[int, ...]:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        return tuple(int(p) for p in parts)
    except ValueError:
        raise MapError(f"{what} {text!r} is not a list of integer lanelet ids") from None


def parse_route(lanelets: str = "", start: int | str | None = None,
                goal: int | str | None = None) -> RouteSpec:
    """A RouteSpec from text: `lanelets` "1001,1002 1003" (commas or spaces), or start and goal
    ids (None, 0 or "" = not given)."""
    ids = _ids(lanelets or "", "route")

    def one(value, what):
        if value is None or value == "" or value == 0:
            return None
        got = _ids(str(value), what)
        if len(got) != 1:
            raise MapError(f"{what} {value!r} must be one lanelet id")
        return got[0]

    return RouteSpec(ids, one(start, "route start"), one(goal, "route goal"))


def join_centre_lines(lines: list[np.ndarray],
                      ids: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate per-lanelet centre lines (each n x 2), dropping the repeated joint vertex;
    MapError if a lanelet does not start where the previous one ended."""
    parts = [np.asarray(lines[0], float)]
    for k in range(1, len(lines)):
        line = np.asarray(lines[k], float)
        gap = float(np.hypot(*(line[0] - parts[-1][-1])))
        if gap > 0.05:
            raise MapError(f"lanelet {ids[k]} starts {gap:.2f} m from the end of lanelet "
                           f"{ids[k - 1]} (their ends are not shared)")
        parts.append(line[1:] if gap < JOIN_DISTANCE else line)
    xy = np.vstack(parts)
    keep = np.concatenate(([True], np.hypot(*np.diff(xy, axis=0).T) >= JOIN_DISTANCE))
    xy = xy[keep]
    if len(xy) < 2:
        raise MapError(f"the route {','.join(map(str, ids))} has no length")
    return xy[:, 0].copy(), xy[:, 1].copy()


def load_route(path: str | Path, route: RouteSpec, origin: tuple[float, float] | None = None,
               ) -> MapRoute:
    """The route's centre line from a lanelet2 OSM map (`origin` (lat, lon, deg) of the map
    frame; None: the map's first node) or a CommonRoad XML scenario."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix == ".osm":
        from vmpc_ros.maps.lanelet2_map import load_lanelet2_route
        return load_lanelet2_route(p, route, origin)
    if suffix == ".xml":
        from vmpc_ros.maps.commonroad_map import load_commonroad_route
        return load_commonroad_route(p, route)
    raise MapError(f"{p}: unknown map format {p.suffix!r} (.osm: lanelet2, .xml: CommonRoad)")
