"""path_server node (real process, real DDS): latched path + profile, validation, live changes.

Reference values: `vmpc_ros.sim.scenarios.built_in('highway')` (1680 m, the paper's Section 4
road, points every 0.5 m, curvature 1/400, -1/300, 1/250 in its arcs) and its first paper
speed 100 km/h (the node's rule for speed = 0 on a built-in road); CSV roads written here.
"""

from __future__ import annotations

import math
import pathlib
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from nav_msgs.msg import Path  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.parameter_client import AsyncParameterClient  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402

from ros_graph import NodeProcess, new_domain_id, test_node, wait_for  # noqa: E402
from vmpc_ros.core.params import config_dir  # noqa: E402
from vmpc_ros.core.path import wrap_to_pi  # noqa: E402
from vmpc_ros.ros.interfaces import (  # noqa: E402
    QOS_DEFAULT,
    QOS_LATCHED,
    path_points_from_msg,
    profile_from_msg,
    quaternion_to_yaw,
)
from vmpc_ros.sim.scenarios import built_in  # noqa: E402

CONFIG = config_dir() / "path_server.yaml"
NODE = "path_server"


def start_server(domain, log_dir, *params: str) -> NodeProcess:
    """The installed path_server (.venv/bin, `make venv`) with config/path_server.yaml."""
    ros_args = ["--params-file", str(CONFIG)]
    for p in params:
        ros_args += ["-p", p]
    return NodeProcess("path_server", domain, log_dir, *ros_args)


class Latest:
    """A subscription that keeps every message (thread-safe)."""

    def __init__(self, node, msg_type, topic, qos):
        self.msgs = []
        self._lock = threading.Lock()
        self.sub = node.create_subscription(msg_type, topic, self._on, qos)

    def _on(self, msg):
        with self._lock:
            self.msgs.append(msg)

    def all(self):
        with self._lock:
            return list(self.msgs)


def latched_pair(node, timeout=5.0):
    """A new (late-joining) subscriber pair on path / path_profile: what it receives."""
    path = Latest(node, Path, "path", QOS_LATCHED)
    profile = Latest(node, PointCloud2, "path_profile", QOS_LATCHED)
    try:
        wait_for(lambda: path.msgs and profile.msgs, timeout)
        return path.all(), profile.all()
    finally:
        node.destroy_subscription(path.sub)
        node.destroy_subscription(profile.sub)


def stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec


def set_params(client, **values):
    future = client.set_parameters([Parameter(k, value=v) for k, v in values.items()])
    assert wait_for(future.done, 10.0), f"parameter service did not answer {values}"
    return future.result().results[0]


def get_param(client, name):
    future = client.get_parameters([name])
    assert wait_for(future.done, 5.0)
    return future.result().values[0]


def write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "".join(",".join(f"{v:.17g}" for v in r) + "\n"
                                                      for r in rows))
    return path


def arc_rows(radius, n, with_v=True):
    rows = []
    for i in range(n):
        a = i * 1.0 / radius  # 1 m apart along the arc
        row = [radius * math.sin(a), radius * (1.0 - math.cos(a))]
        rows.append(row + [3.0 + 0.05 * i] if with_v else row)
    return rows


@pytest.fixture(scope="module")
def csv_roads(tmp_path_factory):
    d = tmp_path_factory.mktemp("roads")
    dup = arc_rows(20.0, 30)
    dup.insert(10, list(dup[9]))
    return {
        "arc_v": write_csv(d / "arc_v.csv", ("x", "y", "v"), arc_rows(20.0, 40)),
        "arc_no_v": write_csv(d / "arc_no_v.csv", ("x", "y"), arc_rows(20.0, 40, False)),
        "duplicate": write_csv(d / "duplicate.csv", ("x", "y", "v"), dup),
        "tight": write_csv(d / "tight.csv", ("x", "y"), [(0.0, 0.0), (0.3, 0.05), (0.5, 0.3),
                                                         (0.55, 0.6)]),
        "short": write_csv(d / "short.csv", ("x", "y"), [(0.0, 0.0), (1.0, 0.0)]),
        "missing": d / "does_not_exist.csv",
    }


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    domain = new_domain_id()
    proc = start_server(domain, tmp_path_factory.mktemp("path_server"), "road:=highway",
                        "diagnostics_period:=0.2")
    with test_node(domain, "path_probe") as node:
        diags = Latest(node, DiagnosticArray, "diagnostics", QOS_DEFAULT)
        client = AsyncParameterClient(node, NODE)
        try:
            assert wait_for(lambda: diags.msgs, 20.0), proc.log()
            assert client.wait_for_services(5.0)
            yield proc, node, client, diags
        finally:
            node.destroy_subscription(diags.sub)
            proc.stop()


def test_highway_is_latched_and_matches_the_scenario(server):
    proc, node, client, diags = server
    ref = built_in("highway").path
    paths, profiles = latched_pair(node)  # subscribed long after the publication
    assert len(paths) == 1 and len(profiles) == 1
    path, profile = paths[0], profiles[0]
    assert path.header.frame_id == "map" and profile.header.frame_id == "map"
    assert stamp_ns(path) == stamp_ns(profile)
    x, y = path_points_from_msg(path)
    assert x.size == ref.x.size == 3361  # 1680 m at 0.5 m
    np.testing.assert_allclose(x, ref.x, atol=1e-9)
    np.testing.assert_allclose(y, ref.y, atol=1e-9)
    yaw = np.array([quaternion_to_yaw(p.pose.orientation) for p in path.poses])
    np.testing.assert_allclose(wrap_to_pi(yaw - ref.heading), 0.0, atol=1e-9)
    prof = profile_from_msg(profile)
    np.testing.assert_allclose(prof["x"], ref.x, atol=0)
    np.testing.assert_allclose(prof["s"], ref.s, atol=0)
    np.testing.assert_allclose(prof["curvature"], ref.curvature, atol=0)
    # s is the chord length: 0.5 m chords on the arcs are short by 0.5^3 / (24 R^2) each
    assert prof["s"][-1] == pytest.approx(1680.0, abs=2e-4)
    assert prof["curvature"].max() == pytest.approx(1 / 250, rel=1e-12)
    assert prof["curvature"].min() == pytest.approx(-1 / 300, rel=1e-12)
    np.testing.assert_allclose(prof["speed"], 100 / 3.6, rtol=1e-12)  # speed 0: paper's first
    # a second late joiner gets the same pair (same stamp: nothing was republished)
    again, _ = latched_pair(node)
    assert [stamp_ns(m) for m in again] == [stamp_ns(path)]
    status = diags.all()[-1].status[0]
    assert status.level == DiagnosticStatus.OK
    assert {kv.key: kv.value for kv in status.values}["points"] == "3361"


@pytest.mark.parametrize("name, value, reason", [
    ("road", "missing", "cannot read"),
    ("road", "duplicate", "are the same point"),
    # conditioned, the 0.6 m hook bends far tighter than the sedan's minimum turning radius
    # L / tan(delta_max) = 2.7 / tan(0.5236) = 4.68 m (the bound: 1 / 4.68 = 0.2138 1/m)
    ("road", "tight", "beyond the bound +-0.213834 1/m (radius 4.68 m)"),
    ("road", "short", "at least 3 are needed"),
    ("road", "arc_no_v", "no speed column v and speed = 0"),
    ("road", "autobahn", "unknown road 'autobahn'"),
    ("max_abs_curvature", 0.001, "beyond the bound +-0.001 1/m"),   # highway reaches 1/250
])
def test_bad_road_is_rejected_and_the_old_path_stays(server, csv_roads, name, value, reason):
    proc, node, client, diags = server
    before, _ = latched_pair(node)
    if name == "road" and value in csv_roads:
        value = str(csv_roads[value])
    n_diag = len(diags.all())
    result = set_params(client, **{name: value})
    assert not result.successful
    assert reason in result.reason, result.reason
    # the parameter and the published pair are unchanged
    assert get_param(client, "road").string_value == "highway"
    assert get_param(client, "max_abs_curvature").double_value == 1.0
    after, profiles = latched_pair(node)
    assert [stamp_ns(m) for m in after] == [stamp_ns(before[0])]
    assert [stamp_ns(m) for m in profiles] == [stamp_ns(before[0])]
    assert len(after[0].poses) == 3361
    # an ERROR diagnostic with the reason; the periodic ones then WARN (old path kept)
    def error_then_warn():
        new = [m.status[0] for m in diags.all()[n_diag:]]
        levels = [s.level for s in new if reason in s.message]
        return (DiagnosticStatus.ERROR in levels
                and DiagnosticStatus.WARN in levels[levels.index(DiagnosticStatus.ERROR):])
    assert wait_for(error_then_warn, 3.0), [m.status[0] for m in diags.all()[n_diag:]]
    assert proc.alive()


def test_live_road_change_publishes_the_new_road(server, csv_roads):
    proc, node, client, diags = server
    path_sub = Latest(node, Path, "path", QOS_LATCHED)
    prof_sub = Latest(node, PointCloud2, "path_profile", QOS_LATCHED)
    try:
        assert wait_for(lambda: path_sub.msgs and prof_sub.msgs, 5.0)
        old = stamp_ns(path_sub.all()[-1])
        # as it stands (condition false): the CSV's own points
        result = set_params(client, road=str(csv_roads["arc_v"]), condition=False)
        assert result.successful, result.reason
        assert wait_for(lambda: len(path_sub.msgs) >= 2 and len(prof_sub.msgs) >= 2, 5.0)
        path, prof = path_sub.all()[-1], prof_sub.all()[-1]
        assert stamp_ns(path) == stamp_ns(prof) > old
        x, y = path_points_from_msg(path)
        ref = np.array(arc_rows(20.0, 40))
        np.testing.assert_allclose(x, ref[:, 0], atol=1e-8)
        np.testing.assert_allclose(y, ref[:, 1], atol=1e-8)
        p = profile_from_msg(prof)
        np.testing.assert_allclose(p["speed"], ref[:, 2], atol=1e-8)   # the v column wins
        # Menger curvature of points on a circle of radius 20 m is 1/20 (exact)
        np.testing.assert_allclose(p["curvature"], 1 / 20, rtol=1e-6)

        # speed > 0 overrides the v column
        assert set_params(client, speed=7.0).successful
        assert wait_for(lambda: len(prof_sub.msgs) >= 3, 5.0)
        np.testing.assert_allclose(profile_from_msg(prof_sub.all()[-1])["speed"], 7.0)
        # with speed > 0 a road without v is accepted
        assert set_params(client, road=str(csv_roads["arc_no_v"])).successful
        assert wait_for(lambda: len(prof_sub.msgs) >= 4, 5.0)
        assert wait_for(lambda: diags.all()[-1].status[0].level == DiagnosticStatus.OK, 2.0)
    finally:
        node.destroy_subscription(path_sub.sub)
        node.destroy_subscription(prof_sub.sub)
        # leave the module's server as the other tests expect it
        assert set_params(client, road="highway", speed=0.0, condition=True).successful


def test_bad_road_at_start_up_publishes_nothing_and_can_be_fixed(tmp_path, csv_roads):
    domain = new_domain_id()
    proc = start_server(domain, tmp_path, f"road:={csv_roads['duplicate']}",
                        "diagnostics_period:=0.2")
    try:
        with test_node(domain, "path_probe_startup") as node:
            path = Latest(node, Path, "path", QOS_LATCHED)
            profile = Latest(node, PointCloud2, "path_profile", QOS_LATCHED)
            diags = Latest(node, DiagnosticArray, "diagnostics", QOS_DEFAULT)
            client = AsyncParameterClient(node, NODE)
            assert wait_for(lambda: len(diags.msgs) >= 3, 20.0), proc.log()
            time.sleep(0.5)
            assert proc.alive(), proc.log()
            assert not path.msgs and not profile.msgs
            status = diags.all()[-1].status[0]
            assert status.level == DiagnosticStatus.ERROR
            assert "are the same point" in status.message
            assert "are the same point" in proc.log()
            # a later parameter set fixes it
            assert client.wait_for_services(5.0)
            assert set_params(client, road="double_lane").successful
            assert wait_for(lambda: path.msgs and profile.msgs, 5.0)
            assert len(path.msgs[0].poses) == built_in("double_lane").path.x.size
            np.testing.assert_allclose(profile_from_msg(profile.msgs[0])["speed"], 15 / 3.6)
    finally:
        assert proc.stop() == 0


def test_publish_period_republishes_the_same_pair(server):
    proc, node, client, diags = server
    path_sub = Latest(node, Path, "path", QOS_LATCHED)
    try:
        assert wait_for(lambda: path_sub.msgs, 5.0)
        assert set_params(client, publish_period=0.1).successful
        assert wait_for(lambda: len(path_sub.msgs) >= 6, 10.0)
        assert len({stamp_ns(m) for m in path_sub.all()}) == 1  # same path, same stamp
        assert set_params(client, publish_period=0.0).successful
        # 0: latched only. Waited for as 0.6 s (six periods) without a message: a busy host
        # can still deliver a republish sent just before the change (load 12-13)
        seen = [len(path_sub.all()), time.monotonic()]

        def quiet() -> bool:
            n = len(path_sub.all())
            if n != seen[0]:
                seen[:] = [n, time.monotonic()]
            return time.monotonic() - seen[1] >= 0.6
        assert wait_for(quiet, 5.0), seen
    finally:
        node.destroy_subscription(path_sub.sub)


def test_a_republish_period_below_the_minimum_is_refused(tmp_path):
    # path_server.MIN_PUBLISH_PERIOD = 0.1 s: a whole path per period; 0 = latched only
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    domain = new_domain_id()
    server = start_server(domain, tmp_path)
    try:
        with test_node(domain) as node:
            client = node.create_client(SetParameters, "/path_server/set_parameters")
            assert client.wait_for_service(timeout_sec=20.0), server.log()
            results = []
            for value in (1e-6, 0.5):
                req = SetParameters.Request(parameters=[Parameter(
                    name="publish_period",
                    value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
                fut = client.call_async(req)
                assert wait_for(fut.done, 10.0)
                results.append(fut.result().results[0])
            assert not results[0].successful and "at least 0.1 s" in results[0].reason
            assert results[1].successful
    finally:
        server.stop()


# -- map roads through the node ---------------------------------------------------------------

MAPS = pathlib.Path(__file__).resolve().parent / "maps"
MAP_PARAMS = {"road": str(MAPS / "test_network.osm"), "route": "", "route_start": 1001,
              "route_goal": 1007, "map_origin": "49.0,8.4", "vehicle_file": "vehicle_chassis.yaml",
              "speed": 15 / 3.6, "speed_profile": "curvature"}


def set_atomically(client, **values):
    future = client.set_parameters_atomically([Parameter(k, value=v) for k, v in values.items()])
    assert wait_for(future.done, 10.0), f"parameter service did not answer {values}"
    return future.result().result


def test_map_road_is_routed_conditioned_published_and_driven(tmp_path, chassis, controller_file):
    from vmpc_ros.core.controller import PathTrackingController
    from vmpc_ros.core.params import load_controller
    from vmpc_ros.core.path import ReferencePath
    from vmpc_ros.nodes.path_server import PARAMS, load_road
    from vmpc_ros.sim.closed_loop import run_closed_loop
    from vmpc_ros.sim.multibody import MultiBodyPlant

    domain = new_domain_id()
    proc = start_server(domain, tmp_path, *(f"{k}:={v}" for k, v in MAP_PARAMS.items()
                                            if v != ""), "diagnostics_period:=0.2")
    try:
        with test_node(domain, "path_probe_map") as node:
            diags = Latest(node, DiagnosticArray, "diagnostics", QOS_DEFAULT)
            client = AsyncParameterClient(node, NODE)
            paths, profiles = latched_pair(node, timeout=30.0)
            x, y = path_points_from_msg(paths[-1])
            prof = profile_from_msg(profiles[-1])
            # the same loader without ROS gives the same reference (it is what vmpc-eval uses)
            expected = load_road({**{p.name: p.default for p in PARAMS}, **MAP_PARAMS})
            np.testing.assert_allclose(x, expected.path.x, atol=1e-9)
            np.testing.assert_allclose(y, expected.path.y, atol=1e-9)
            np.testing.assert_allclose(prof["curvature"], expected.path.curvature, atol=1e-12)
            np.testing.assert_allclose(prof["speed"], expected.speed, atol=1e-12)
            # curvature profile: 15 km/h on the straights, sqrt(2 m/s^2 * 12 m) = 4.9 m/s would
            # allow more, so the cap holds everywhere on this network at a_lat = 2
            assert prof["speed"].max() == pytest.approx(15 / 3.6)
            assert wait_for(lambda: diags.msgs, 5.0)
            status = diags.all()[-1].status[0]
            values = {kv.key: kv.value for kv in status.values}
            assert status.level == DiagnosticStatus.OK, status.message
            assert values["lanelets"] == "1001,1002,1003,1006,1007"
            assert float(values["max_vertex_deviation_m"]) <= 0.10
            assert float(values["min_turning_radius_m"]) == pytest.approx(1.6 / math.tan(0.45),
                                                                          abs=1e-3)
            # driven: the chassis on the multi-body plant tracks the received path
            ref = ReferencePath.from_points(x, y, curvature=prof["curvature"], min_points=3,
                                            max_abs_curvature=1.0)
            speed = lambda s: float(np.interp(s, prof["s"], prof["speed"]))  # noqa: E731
            trace = run_closed_loop(
                PathTrackingController(chassis, load_controller(controller_file, "vmpc")),
                MultiBodyPlant(chassis), ref, speed(0.0), speed_profile=speed)
            assert trace.completed and np.abs(trace.lateral_error).max() <= 0.10

            # live: the CommonRoad scenario with an explicit route (one atomic set)
            assert client.wait_for_services(5.0)
            result = set_atomically(client, road=str(MAPS / "test_network.xml"),
                                    route="1001,1002,1003,1004,1005", route_start=0, route_goal=0)
            assert result.successful, result.reason
            assert wait_for(lambda: diags.all()[-1].status[0].level == DiagnosticStatus.OK
                            and {kv.key: kv.value for kv in diags.all()[-1].status[0].values}
                            .get("lanelets") == "1001,1002,1003,1004,1005", 5.0)
            xml_paths, _ = latched_pair(node)
            assert stamp_ns(xml_paths[-1]) > stamp_ns(paths[-1])
            # an impossible route is refused with its reason; the CommonRoad path stays
            result = set_atomically(client, route="", route_start=1005, route_goal=1001)
            assert not result.successful
            assert "no route from lanelet 1005 to 1001" in result.reason, result.reason
            kept, _ = latched_pair(node)
            assert [stamp_ns(m) for m in kept] == [stamp_ns(xml_paths[-1])]
            # a missing map is refused the same way
            result = set_atomically(client, road=str(tmp_path / "missing.osm"), route="1001")
            assert not result.successful and "no such map file" in result.reason
            node.destroy_subscription(diags.sub)
        assert proc.alive(), proc.log()
    finally:
        assert proc.stop() == 0
