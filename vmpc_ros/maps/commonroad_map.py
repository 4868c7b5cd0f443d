"""CommonRoad scenarios (XML): load, route and take the centre line along a route.

The scenario's lanelet network is read with commonroad-io's `CommonRoadFileReader` (the 2020a
XML format); coordinates are the scenario's own (metres, used as the `map` frame). A lanelet
follows another when it is in its `successor` list. A start and a goal are routed by
commonroad-io's `Lanelet.all_lanelets_by_merging_successors_from_lanelet`, which lists every
chain of successors from the start; the chains that reach the goal are cut there and the
shortest (by the lanelets' centre-line lengths) is the route. The centre line is each
lanelet's `center_vertices`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from vmpc_ros.maps.route import MapError, MapRoute, RouteSpec, join_centre_lines

__all__ = ["load_commonroad_route"]


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return (text[:200] + " ...") if len(text) > 200 else (text or type(exc).__name__)


def load_commonroad_route(path: Path, route: RouteSpec) -> MapRoute:
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
        from commonroad.scenario.lanelet import Lanelet
    except ImportError as exc:  # pragma: no cover - a deployment without the package
        raise MapError(f"CommonRoad scenarios need the commonroad-io package ({exc})") from None
    if not path.is_file():
        raise MapError(f"{path}: no such scenario file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            scenario, _ = CommonRoadFileReader(filename_2020a=str(path)).open()
    except Exception as exc:  # noqa: BLE001 - the reader raises many kinds on a bad file
        raise MapError(f"{path}: commonroad-io cannot read the scenario: "
                       f"{type(exc).__name__}: {_one_line(exc)}") from None
    network = scenario.lanelet_network
    if not network.lanelets:
        raise MapError(f"{path}: the scenario has no lanelets")

    def get(lid: int):
        ll = network.find_lanelet_by_id(lid)
        if ll is None:
            raise MapError(f"{path}: no lanelet {lid} in the scenario")
        return ll

    if route.lanelets:
        lanelets = [get(i) for i in route.lanelets]
        for a, b in zip(lanelets, lanelets[1:]):
            if b.lanelet_id not in a.successor:
                raise MapError(f"{path}: lanelet {b.lanelet_id} is not a successor of lanelet "
                               f"{a.lanelet_id}")
    else:
        start, goal = get(route.start), get(route.goal)
        if start.lanelet_id == goal.lanelet_id:
            chains = [[start.lanelet_id]]
        else:
            reach = sum(float(ll.distance[-1]) for ll in network.lanelets) + 1.0
            _, jobs = Lanelet.all_lanelets_by_merging_successors_from_lanelet(
                start, network, max_length=reach)
            chains = [job[:job.index(goal.lanelet_id) + 1] for job in jobs
                      if goal.lanelet_id in job]
        if not chains:
            raise MapError(f"{path}: no route from lanelet {route.start} to {route.goal} "
                           "(the goal is not reached through successors)")
        best = min(chains, key=lambda ids: sum(float(get(i).distance[-1]) for i in ids))
        lanelets = [get(i) for i in best]
    ids = tuple(int(ll.lanelet_id) for ll in lanelets)
    lines = [np.asarray(ll.center_vertices, float) for ll in lanelets]
    x, y = join_centre_lines(lines, ids)
    return MapRoute(str(path), ids, x, y, routed=not route.lanelets)
