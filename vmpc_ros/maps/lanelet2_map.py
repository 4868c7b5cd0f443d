"""lanelet2 OSM maps: load, route (lanelet2.routing) and take the centre line along a route.

The map's latitude / longitude are projected with lanelet2's UtmProjector about an origin
(lat, lon): x east, y north in metres from the origin (REP-103 `map`, ENU). Without an origin,
the first node of the file is the origin. Routing uses the German vehicle traffic rules of
lanelet2 (`traffic_rules.create(Locations.Germany, Participants.Vehicle)`); lanelets are
routable only with the attributes `subtype`, `location` and `one_way`, and follow each other
only when they share their end Points.

The centre line of a lanelet is the mean of its left and right bounds, both taken at the same
fractions of their lengths: the union of the fractions at which either bound has a vertex,
t_j, and c(t_j) = (l(t_j) + r(t_j)) / 2 with l, r linear between the bound's vertices.
lanelet2's own `Lanelet.centerline` is not used: it alternates between points derived from
either bound's vertices, which on an arc gives a zigzag of the order of the bounds' chord
sagitta (measured 0.09 m on the test map's R 20 m arc with a vertex every 15 deg), and a
conditioning that keeps every vertex within 0.1 m has to follow it (curvature spikes of
0.15 1/m on that 0.05 1/m arc).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from vmpc_ros.maps.route import MapError, MapRoute, RouteSpec, join_centre_lines

__all__ = ["load_lanelet2_route", "first_node_origin", "centre_line"]


def _at_fractions(line: np.ndarray, t: np.ndarray) -> np.ndarray:
    s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))))
    f = s / s[-1]
    return np.column_stack((np.interp(t, f, line[:, 0]), np.interp(t, f, line[:, 1])))


def _fractions(line: np.ndarray) -> np.ndarray:
    s = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(line, axis=0).T))))
    return s / s[-1]


def centre_line(lanelet) -> np.ndarray:
    """Mean of the two bounds at the union of their vertex fractions (module docstring)."""
    left = np.array([(p.x, p.y) for p in lanelet.leftBound])
    right = np.array([(p.x, p.y) for p in lanelet.rightBound])
    if len(left) < 2 or len(right) < 2:
        raise MapError(f"lanelet {lanelet.id} has a bound with fewer than 2 points")
    for name, line in (("left", left), ("right", right)):
        if np.hypot(*np.diff(line, axis=0).T).sum() <= 0.0:
            raise MapError(f"lanelet {lanelet.id}: its {name} bound has no length")
    t = np.unique(np.round(np.concatenate((_fractions(left), _fractions(right))), 9))
    return 0.5 * (_at_fractions(left, t) + _at_fractions(right, t))


def _one_line(exc: BaseException) -> str:
    lines = [ln.strip(" \t-") for ln in str(exc).splitlines() if ln.strip(" \t-")]
    return "; ".join(lines[:3]) + (" ..." if len(lines) > 3 else "")


def first_node_origin(path: Path) -> tuple[float, float]:
    """(lat, lon) of the first node of an OSM file."""
    try:
        for _, elem in ET.iterparse(path, events=("start",)):
            if elem.tag == "node":
                return float(elem.attrib["lat"]), float(elem.attrib["lon"])
    except (OSError, ET.ParseError, KeyError, ValueError) as exc:
        raise MapError(f"{path}: not a readable OSM map ({_one_line(exc)})") from None
    raise MapError(f"{path}: the OSM map has no nodes")


def load_lanelet2_route(path: Path, route: RouteSpec,
                        origin: tuple[float, float] | None = None) -> MapRoute:
    try:
        from lanelet2 import io, projection, routing, traffic_rules
    except ImportError as exc:  # pragma: no cover - a deployment without the package
        raise MapError(f"lanelet2 maps need the lanelet2 package ({exc})") from None
    if not path.is_file():
        raise MapError(f"{path}: no such map file")
    lat, lon = origin if origin is not None else first_node_origin(path)
    try:
        lmap = io.load(str(path), projection.UtmProjector(io.Origin(lat, lon)))
    except Exception as exc:  # noqa: BLE001 - lanelet2 raises RuntimeError with its parse errors
        raise MapError(f"{path}: lanelet2 cannot load the map: {_one_line(exc)}") from None
    layer = lmap.laneletLayer
    if len(layer) == 0:
        raise MapError(f"{path}: the map has no lanelets")

    def get(lid: int):
        if lid not in layer:
            raise MapError(f"{path}: no lanelet {lid} in the map")
        return layer[lid]

    rules = traffic_rules.create(traffic_rules.Locations.Germany,
                                 traffic_rules.Participants.Vehicle)
    graph = routing.RoutingGraph(lmap, rules)
    if route.lanelets:
        lanelets = [get(i) for i in route.lanelets]
        for a, b in zip(lanelets, lanelets[1:]):
            if b.id not in [f.id for f in graph.following(a, False)]:
                raise MapError(f"{path}: lanelet {b.id} does not follow lanelet {a.id} "
                               "(no shared end Points, or not passable for a vehicle)")
        if len(lanelets) == 1 and not rules.canPass(lanelets[0]):
            raise MapError(f"{path}: lanelet {lanelets[0].id} is not passable for a vehicle")
    else:
        start, goal = get(route.start), get(route.goal)
        found = graph.shortestPath(start, goal, 0, False)
        if found is None:
            raise MapError(f"{path}: no route from lanelet {route.start} to {route.goal} "
                           "(not connected in driving direction, or lanelets lack subtype / "
                           "location / one_way)")
        lanelets = list(found)
    ids = tuple(int(ll.id) for ll in lanelets)
    lines = [centre_line(ll) for ll in lanelets]
    x, y = join_centre_lines(lines, ids)
    return MapRoute(str(path), ids, x, y, routed=not route.lanelets)
