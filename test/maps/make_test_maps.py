"""Writes the small test maps of test/maps: one road network as a lanelet2 OSM map and as a
CommonRoad scenario (XML, 2020a format). Run from the repository root:

    .venv/bin/python test/maps/make_test_maps.py

The network (lane width 3.5 m, lanelet ids the same in both files; heading 0 = +x):

    1001 straight 40 m from (0, 0), heading 0
    1002 left arc R 20 m, 90 deg            (after 1001)
    1003 straight 30 m, heading 90 deg      (after 1002)
    1004 right arc R 15 m, 90 deg           (after 1003)
    1005 straight 40 m, heading 0           (after 1004)
    1006 left arc R 12 m, 90 deg            (after 1003: a fork)
    1007 straight 30 m, heading 180 deg     (after 1006)
    1010 straight 20 m at (0, -50), heading 0, connected to nothing

Bounds are polylines with a vertex every 15 deg on the arcs and only the end points on the
straights, as sparse as map lanes are; consecutive lanelets share their end Points (lanelet2)
or list each other as predecessor / successor (CommonRoad). The lanelet2 map is written in
latitude / longitude through a UTM projector with its origin at ORIGIN (the first Point);
load it with the same origin.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ORIGIN = (49.0, 8.4)  # lat, lon of the map frame's origin
HALF_WIDTH = 1.75
STEP = math.radians(15.0)

# id: (predecessor id or None, kind, length or radius, turn (rad, + left))
LANELETS = {
    1001: (None, "straight", 40.0, 0.0),
    1002: (1001, "arc", 20.0, math.pi / 2),
    1003: (1002, "straight", 30.0, 0.0),
    1004: (1003, "arc", 15.0, -math.pi / 2),
    1005: (1004, "straight", 40.0, 0.0),
    1006: (1003, "arc", 12.0, math.pi / 2),
    1007: (1006, "straight", 30.0, 0.0),
    1010: (None, "straight", 20.0, 0.0),
}
STARTS = {1001: (0.0, 0.0, 0.0), 1010: (0.0, -50.0, 0.0)}


def centre_poses(kind, size, turn, x0, y0, h0):
    """(x, y, heading) of the cross-sections of one lanelet."""
    if kind == "straight":
        return [(x0, y0, h0), (x0 + size * math.cos(h0), y0 + size * math.sin(h0), h0)]
    n = max(1, round(abs(turn) / STEP))
    sign = 1.0 if turn > 0 else -1.0
    cx, cy = x0 - sign * size * math.sin(h0), y0 + sign * size * math.cos(h0)
    poses = []
    for i in range(n + 1):
        h = h0 + turn * i / n
        poses.append((cx + sign * size * math.sin(h), cy - sign * size * math.cos(h), h))
    return poses


def network():
    """Cross-sections (x, y, heading) per lanelet, in the order of LANELETS."""
    out = {}
    for lid, (pred, kind, size, turn) in LANELETS.items():
        x0, y0, h0 = STARTS[lid] if pred is None else out[pred][-1]
        out[lid] = centre_poses(kind, size, turn, x0, y0, h0)
    return out


def bounds(poses):
    c = np.array([(x, y) for x, y, _ in poses])
    n = np.array([(-math.sin(h), math.cos(h)) for _, _, h in poses])
    return c + HALF_WIDTH * n, c, c - HALF_WIDTH * n


def write_lanelet2(path: Path) -> None:
    from lanelet2 import core, io, projection
    lmap = core.LaneletMap()
    ends: dict[int, tuple] = {}  # lanelet id -> its last (left, right) Points
    next_id = [1]

    def point(x, y):
        p = core.Point3d(next_id[0], x, y, 0.0)
        next_id[0] += 1
        return p

    for lid, poses in network().items():
        left, _, right = bounds(poses)
        pred = LANELETS[lid][0]
        lp = [point(*v) for v in left]
        rp = [point(*v) for v in right]
        if pred is not None:  # share the predecessor's end Points: that is the connection
            lp[0], rp[0] = ends[pred]
        ends[lid] = (lp[-1], rp[-1])
        attrs = {"type": "line_thin", "subtype": "solid"}
        ls_l = core.LineString3d(lid * 10 + 1, lp, attrs)
        ls_r = core.LineString3d(lid * 10 + 2, rp, attrs)
        ll = core.Lanelet(lid, ls_l, ls_r, {"type": "lanelet", "subtype": "road",
                                            "location": "urban", "one_way": "yes"})
        lmap.add(ll)
    io.write(str(path), lmap, projection.UtmProjector(io.Origin(*ORIGIN)))


def write_commonroad(path: Path) -> None:
    from commonroad.common.file_writer import CommonRoadFileWriter, OverwriteExistingFile
    from commonroad.common.util import FileFormat
    from commonroad.planning.planning_problem import PlanningProblemSet
    from commonroad.scenario.lanelet import Lanelet, LaneletType
    from commonroad.scenario.scenario import Scenario, ScenarioID, Tag
    scenario = Scenario(0.1, ScenarioID(country_id="ZAM", map_name="VmpcTest", map_id=1))
    succ = {lid: [k for k, v in LANELETS.items() if v[0] == lid] for lid in LANELETS}
    for lid, poses in network().items():
        left, centre, right = bounds(poses)
        pred = LANELETS[lid][0]
        scenario.lanelet_network.add_lanelet(Lanelet(
            left, centre, right, lid, predecessor=[] if pred is None else [pred],
            successor=succ[lid], lanelet_type={LaneletType.URBAN}))
    CommonRoadFileWriter(scenario, PlanningProblemSet(), author="vmpc_ros", affiliation="test",
                         source="test/maps/make_test_maps.py", tags={Tag.URBAN},
                         file_format=FileFormat.XML
                         ).write_to_file(str(path), OverwriteExistingFile.ALWAYS)


def main(out: Path = HERE) -> None:
    write_lanelet2(out / "test_network.osm")
    write_commonroad(out / "test_network.xml")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else HERE)
