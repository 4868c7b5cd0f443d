"""Map roads: the test network (test/maps, written by test/maps/make_test_maps.py) as a lanelet2
OSM map and as a CommonRoad scenario: loaded, routed, conditioned and driven; bad maps and
impossible routes refused with one line; the curvature speed profile; the reference CSV.

Reference values: the network's own geometry (make_test_maps.LANELETS: arcs of R 20, 15 and
12 m about known centres, straights between them), closed-form speeds v = sqrt(a_lat R) and
v^2 = v0^2 - 2 a d for the speed profile.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import load_controller
from vmpc_ros.maps.reference import (
    RoadError,
    RoadSource,
    load_reference,
    with_speed_profile,
    write_reference_csv,
)
from vmpc_ros.maps.route import MapError, load_route, parse_route
from vmpc_ros.maps.speed_profile import SpeedLimits, curvature_speed_profile
from vmpc_ros.sim.closed_loop import run_closed_loop
from vmpc_ros.sim.multibody import MultiBodyPlant
from vmpc_ros.sim.roads import Segment, road_from_segments

MAPS = Path(__file__).resolve().parent / "maps"
OSM, XML = MAPS / "test_network.osm", MAPS / "test_network.xml"
ORIGIN = (49.0, 8.4)  # make_test_maps.ORIGIN
R_MIN_CHASSIS = 1.6 / math.tan(0.45)  # config/vehicle_chassis.yaml: L / tan(delta_max)
LEFT_FORK = (1001, 1002, 1003, 1006, 1007)
RIGHT_FORK = (1001, 1002, 1003, 1004, 1005)
# arc centres and radii of the network (make_test_maps.py): 1002 left R 20 about (40, 20);
# 1004 right R 15 about (75, 50); 1006 left R 12 about (48, 50)
ARCS = {1002: ((40.0, 20.0), 20.0), 1004: ((75.0, 50.0), 15.0), 1006: ((48.0, 50.0), 12.0)}


def test_generator_writes_these_maps(tmp_path):
    # the committed maps are what the script writes (the CommonRoad file carries a date)
    sys.path.insert(0, str(MAPS))
    try:
        import make_test_maps
    finally:
        sys.path.remove(str(MAPS))
    make_test_maps.main(tmp_path)
    assert (tmp_path / "test_network.osm").read_text() == OSM.read_text()
    strip = lambda t: "\n".join(ln for ln in t.splitlines() if "date=" not in ln)  # noqa: E731
    assert strip((tmp_path / "test_network.xml").read_text()) == strip(XML.read_text())


@pytest.mark.parametrize("path", [OSM, XML], ids=["lanelet2", "commonroad"])
@pytest.mark.parametrize("goal, expected", [(1007, LEFT_FORK), (1005, RIGHT_FORK)])
def test_start_and_goal_are_routed_by_the_library(path, goal, expected):
    route = load_route(path, parse_route(start=1001, goal=goal), ORIGIN)
    assert route.lanelets == expected and route.routed
    assert (route.x[0], route.y[0]) == pytest.approx((0.0, 0.0), abs=1e-6)


@pytest.mark.parametrize("path", [OSM, XML], ids=["lanelet2", "commonroad"])
def test_both_formats_give_the_same_conditioned_reference(path):
    ref = load_reference(RoadSource(str(path), parse_route(start=1001, goal=1005), ORIGIN),
                         1.0 / R_MIN_CHASSIS)
    other = load_reference(RoadSource(str(XML if path == OSM else OSM),
                                      parse_route(",".join(map(str, RIGHT_FORK))), ORIGIN))
    p, q = ref.scenario.path, other.scenario.path
    assert ref.lanelets == other.lanelets == RIGHT_FORK
    # centre lines agree to the float precision of the OSM latitude/longitude (1e-11 deg)
    np.testing.assert_allclose(p.x, q.x, atol=2e-3)
    np.testing.assert_allclose(p.y, q.y, atol=2e-3)
    c = ref.conditioned
    assert c.max_deviation <= 0.10 and c.tolerance == 0.10
    # on the R 20 m arc (1002) and the R 15 m arc (1004), away from the arc ends: on the circle
    # within the bounds' chord sagitta (R (1 - cos 7.5 deg) = 0.17 m; the centre line's vertices
    # are the mean of the two bounds' vertices, on the circle), curvature within 10 % from
    # 0.45 rad (9 m on R 20, 6.8 m on R 15) past the arc's ends: the straights join the arcs
    # with a step in curvature, which the spline spreads out with an overshoot (measured 12 %
    # at 0.3 rad into the R 20 m arc)
    for lid in (1002, 1004):
        (cx, cy), radius = ARCS[lid]
        r = np.hypot(p.x - cx, p.y - cy)
        ang = np.arctan2(p.y - cy, p.x - cx)
        if lid == 1002:
            inner = (ang > -math.pi / 2 + 0.45) & (ang < -0.45) & (np.abs(r - radius) < 1.0)
        else:
            inner = (ang > math.pi / 2 + 0.45) & (ang < math.pi - 0.45) & (np.abs(r - radius) < 1.0)
        assert inner.sum() > 10
        np.testing.assert_allclose(r[inner], radius, atol=0.10)
        np.testing.assert_allclose(np.abs(p.curvature[inner]), 1.0 / radius, rtol=0.10)


def test_explicit_routes_and_bad_maps_are_refused_with_one_line(tmp_path):
    cases = [
        (RoadSource(str(OSM), parse_route("1001,1003"), ORIGIN),
         "lanelet 1003 does not follow lanelet 1001"),
        (RoadSource(str(XML), parse_route("1001,1003")), "lanelet 1003 is not a successor of"),
        (RoadSource(str(OSM), parse_route(start=1001, goal=1010), ORIGIN),
         "no route from lanelet 1001 to 1010"),
        (RoadSource(str(XML), parse_route(start=1005, goal=1001)),
         "no route from lanelet 1005 to 1001"),
        (RoadSource(str(OSM), parse_route("1001,4242"), ORIGIN), "no lanelet 4242 in the map"),
        (RoadSource(str(XML), parse_route("4242")), "no lanelet 4242 in the scenario"),
        (RoadSource(str(OSM)), "a map road needs a route"),
        (RoadSource(str(tmp_path / "none.osm"), parse_route("1")), "no such map file"),
    ]
    bad_osm = tmp_path / "bad.osm"
    bad_osm.write_text("not a map")
    cases.append((RoadSource(str(bad_osm), parse_route("1"), ORIGIN),
                  "lanelet2 cannot load the map"))
    cases.append((RoadSource(str(bad_osm), parse_route("1")), "not a readable OSM map"))
    empty_osm = tmp_path / "empty.osm"
    empty_osm.write_text("<osm><node id='1' lat='49' lon='8'/></osm>")
    cases.append((RoadSource(str(empty_osm), parse_route("1")), "the map has no lanelets"))
    bad_xml = tmp_path / "bad.xml"
    bad_xml.write_text("<commonRoad><lanelet id='x'></commonRoad>")
    cases.append((RoadSource(str(bad_xml), parse_route("1")),
                  "commonroad-io cannot read the scenario"))
    for source, reason in cases:
        with pytest.raises(RoadError) as info:
            load_reference(source)
        message = str(info.value)
        assert reason in message and "\n" not in message, message
    with pytest.raises(MapError, match="not a list of integer lanelet ids"):
        parse_route("1001,next")
    with pytest.raises(MapError, match="either a lanelet id list or a start and a goal"):
        parse_route("1001", start=1001, goal=1002)


def test_a_map_route_too_tight_for_the_vehicle_is_refused():
    # lanelet 1006 is R 12 m: refused for a vehicle that needs 15 m, with the place and radius
    with pytest.raises(RoadError, match=r"bends with radius 1[01]\.\d m .*radius 15 m"):
        load_reference(RoadSource(str(OSM), parse_route(start=1001, goal=1007), ORIGIN),
                       1.0 / 15.0)


@pytest.mark.parametrize("path", [OSM, XML], ids=["lanelet2", "commonroad"])
def test_chassis_drives_the_routed_map_road(path, chassis, controller_file):
    # measured: max |e_y| 0.041 m against the reference at 15 km/h (multi-body plant; the
    # R 12 m arc of lanelet 1006 joins its straights with steps in curvature)
    ref = load_reference(RoadSource(str(path), parse_route(start=1001, goal=1007), ORIGIN),
                         1.0 / R_MIN_CHASSIS)
    trace = run_closed_loop(PathTrackingController(chassis,
                                                   load_controller(controller_file, "vmpc")),
                            MultiBodyPlant(chassis), ref.scenario.path, 15 / 3.6)
    assert trace.completed, trace.outcome
    assert np.abs(trace.lateral_error).max() <= 0.10


def test_speed_profile_slows_before_the_bend():
    # straight 100 m, arc R 20 m for 40 m, straight 100 m; cap 15 m/s, a_lat 2 -> in the arc
    # sqrt(2 * 20) = 6.32 m/s; braking at 1.5 m/s^2 starts (15^2 - 40) / (2 * 1.5) = 61.7 m
    # before the arc (its first sample of curvature 1/20 is at s = 100.5 m); accelerating at 1 m/s^2
    # back to 15 m/s takes (225 - 40) / 2 = 92.5 m
    path = road_from_segments([Segment(100.0, 0.0, 0.0), Segment(40.0, 0.05, 0.05),
                               Segment(100.0, 0.0, 0.0)], spacing=0.5)
    v = curvature_speed_profile(path, SpeedLimits(15.0, 2.0, 1.0, 1.5))
    s = path.s
    arc = (s > 100.2) & (s < 139.8)
    np.testing.assert_allclose(v[arc], math.sqrt(40.0), rtol=1e-9)
    assert v[s < 100.0 - 61.7 - 0.6].min() == pytest.approx(15.0)
    d = 100.5 - s[(s > 50.0) & (s < 99.0)]
    np.testing.assert_allclose(v[(s > 50.0) & (s < 99.0)],
                               np.minimum(15.0, np.sqrt(40.0 + 2 * 1.5 * d)), rtol=1e-3)
    after = s - 140.0
    sel = (after > 1.0) & (after < 90.0)
    np.testing.assert_allclose(v[sel], np.sqrt(40.0 + 2 * 1.0 * after[sel]), rtol=1e-3)
    assert v[-1] == pytest.approx(15.0)
    # the curvature bound is met everywhere: v^2 |kappa| <= a_lat
    assert np.max(v ** 2 * np.abs(path.curvature)) <= 2.0 + 1e-9


def test_speed_profile_of_a_closed_ring_is_periodic():
    ring = road_from_segments([Segment(2 * math.pi * 15.0, 1 / 15, 1 / 15)], spacing=0.5)
    assert ring.is_closed
    v = curvature_speed_profile(ring, SpeedLimits(10.0, 1.5))
    np.testing.assert_allclose(v, math.sqrt(1.5 * 15.0), rtol=1e-9)


def test_reference_csv_round_trip(tmp_path):
    ref = load_reference(RoadSource(str(XML), parse_route(start=1001, goal=1005)))
    sc = with_speed_profile(ref.scenario, SpeedLimits(5.0))
    out = write_reference_csv(tmp_path / "r.csv", sc.path, sc.speed_profile)
    data = np.genfromtxt(out, delimiter=",", names=True)
    assert data.dtype.names == ("x", "y", "s", "kappa", "v")
    np.testing.assert_allclose(data["x"], sc.path.x, rtol=1e-8, atol=1e-6)
    np.testing.assert_allclose(data["kappa"], sc.path.curvature, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(data["v"], sc.speed_profile, rtol=1e-8)
    # read back as a CSV road as it stands, it is the same reference
    again = load_reference(RoadSource(str(out), condition=False))
    np.testing.assert_allclose(again.scenario.path.curvature, sc.path.curvature, atol=1e-8)
