"""vmpc-analyze on synthetic bags written with rosbags' Writer (real rosbag2 files, no DDS).

The bag: a straight 200 m path along +x (profile speed 10 m/s), 10 s of odometry at 50 Hz of
a vehicle driving along it 0.30 m to its left with a heading error of 0.05 rad and a lateral
body velocity of 0.5 m/s, commands with a steer of 0.02 rad, controller diagnostics with a
build time of 0.1 ms and a solve time of 0.2 ms. Reference values are those construction values
(e_y = +0.30 m, e_phi = 0.05 rad, beta = atan2(0.5, 10)); the path is straight and its poses
are 1 m apart, so the projection is exact to rounding.
"""

import json
import math

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from vmpc_ros.bags.analysis import analyze
from vmpc_ros.bags.reader import BagError, BagReader
from vmpc_ros.tools import analyze as analyze_cli

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
NS = 1_000_000_000
OFFSET, HEADING, V, V_Y, STEER = 0.30, 0.05, 10.0, 0.5, 0.02


def header(t_ns, frame="map"):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
        sec=t_ns // NS, nanosec=t_ns % NS), frame_id=frame)


def pose(x, y, yaw):
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                      w=math.cos(yaw / 2)))


def odometry(t_ns, x, y, yaw):
    v3 = T["geometry_msgs/msg/Vector3"]
    return T["nav_msgs/msg/Odometry"](
        header=header(t_ns), child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(x, y, yaw),
                                                       covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=T["geometry_msgs/msg/Twist"](linear=v3(x=V, y=V_Y, z=0.0),
                                               angular=v3(x=0.0, y=0.0, z=0.0)),
            covariance=np.zeros(36)))


def path_messages(t_ns):
    xs = np.arange(0.0, 201.0)
    path = T["nav_msgs/msg/Path"](header=header(t_ns), poses=[
        T["geometry_msgs/msg/PoseStamped"](header=header(t_ns), pose=pose(float(x), 0.0, 0.0))
        for x in xs])
    fields = [T["sensor_msgs/msg/PointField"](name=n, offset=8 * i, datatype=8, count=1)
              for i, n in enumerate(("x", "y", "s", "curvature", "speed"))]
    data = np.column_stack((xs, 0 * xs, xs, 0 * xs, 0 * xs + V)).astype("<f8").tobytes()
    cloud = T["sensor_msgs/msg/PointCloud2"](
        header=header(t_ns), height=1, width=len(xs), fields=fields, is_bigendian=False,
        point_step=40, row_step=40 * len(xs), data=np.frombuffer(data, np.uint8),
        is_dense=True)
    return path, cloud


def command(t_ns):
    return T["sensor_msgs/msg/JointState"](
        header=header(t_ns, "base_link"), name=["front_wheel_angle", "drive"],
        position=np.array([STEER, 0.0]), velocity=np.array([0.0, V]), effort=np.zeros(0))


def diagnostics(t_ns):
    kv = T["diagnostic_msgs/msg/KeyValue"]
    values = [kv(key="build_time_s", value="0.000100"), kv(key="solve_time_s", value="0.000200"),
              kv(key="iterations", value="20"), kv(key="status", value="solved")]
    return T["diagnostic_msgs/msg/DiagnosticArray"](header=header(t_ns, ""), status=[
        T["diagnostic_msgs/msg/DiagnosticStatus"](level=0, name="vmpc_controller",
                                                  message="tracking", hardware_id="vmpc_ros",
                                                  values=values)])


def write_bag(path, *, truth_offset=None, skip=(), odom_type="nav_msgs/msg/Odometry",
              storage=StoragePlugin.MCAP):
    """The module docstring's bag; `truth_offset`: also a /ground_truth at that offset."""
    with Writer(path, version=9, storage_plugin=storage) as w:
        conns = {}

        def write(topic, msgtype, t_ns, msg):
            if topic in skip:
                return
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=TS)
            w.write(conns[topic], t_ns, TS.serialize_cdr(msg, msgtype))

        t0 = 5 * NS
        p, c = path_messages(t0)
        write("/path", "nav_msgs/msg/Path", t0, p)
        write("/path_profile", "sensor_msgs/msg/PointCloud2", t0, c)
        for k in range(501):
            t = t0 + k * 20_000_000
            x = 5.0 + V * k * 0.02
            if odom_type == "nav_msgs/msg/Odometry":
                write("/odom", odom_type, t, odometry(t, x, OFFSET, HEADING))
            else:
                write("/odom", odom_type, t, T[odom_type](data="not odometry"))
            if truth_offset is not None:
                write("/ground_truth", "nav_msgs/msg/Odometry", t,
                      odometry(t, x, truth_offset, HEADING))
            write("/command", "sensor_msgs/msg/JointState", t, command(t))
            if k % 5 == 0:
                write("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", t, diagnostics(t))
    return path


def test_known_errors_are_returned_from_the_odometry(tmp_path):
    bag = write_bag(tmp_path / "run")
    out = tmp_path / "out"
    assert analyze_cli.main([str(bag), "--out", str(out)]) == 0
    (record,) = json.loads((out / "metrics.json").read_text())
    assert record["max_abs_lateral_error_m"] == pytest.approx(OFFSET, abs=1e-9)
    assert record["rms_lateral_error_m"] == pytest.approx(OFFSET, abs=1e-9)
    assert record["max_abs_heading_error_rad"] == pytest.approx(HEADING, abs=1e-12)
    assert record["rms_heading_error_rad"] == pytest.approx(HEADING, abs=1e-12)
    assert record["max_abs_sideslip_rad"] == pytest.approx(math.atan2(V_Y, V), abs=1e-12)
    assert record["steer_min_rad"] == record["steer_max_rad"] == pytest.approx(STEER)
    assert record["rms_steer_rate_rad_s"] == pytest.approx(0.0, abs=1e-12)
    assert record["solve_time_mean_s"] == pytest.approx(3e-4, abs=1e-12)
    assert record["simulated_s"] == pytest.approx(10.0, abs=1e-9)
    assert record["speed_kmh"] == pytest.approx(36.0)
    # 5 m .. 55 m of a 200 m path: not completed
    assert record["outcome"] == "incomplete" and record["completed"] is False
    # vmpc-eval's keys (vmpc_ros/evaluation/runner.py RunResult.record)
    assert list(record)[:3] == ["scenario", "speed_kmh", "controller"]
    assert {"outcome", "simulated_s", "wall_s", "solve_time_p99_s"} <= set(record)
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert len(pngs) == 6 and "run_lateral_error.png" in pngs
    assert not any(p.name.startswith(".") for p in out.iterdir())  # staging removed


def test_ground_truth_is_preferred_when_recorded(tmp_path):
    bag = write_bag(tmp_path / "sim", truth_offset=-0.10, storage=StoragePlugin.SQLITE3)
    with BagReader(bag) as reader:
        rec, trace, record = analyze(reader, "sim")
    assert rec.source == "/ground_truth"
    assert record["max_abs_lateral_error_m"] == pytest.approx(0.10, abs=1e-9)
    assert np.all(trace.lateral_error < 0)  # right of the path


@pytest.mark.parametrize("kind, expected", [
    ("missing", "bag not found"),
    ("no_command", "topic not in the bag: /command"),
    ("wrong_type", "/odom has type std_msgs/msg/String, expected nav_msgs/msg/Odometry"),
    ("corrupt", "not a rosbag2 bag"),
])
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys, kind, expected):
    bag = tmp_path / "bag"
    if kind == "no_command":
        write_bag(bag, skip=("/command",))
    elif kind == "wrong_type":
        write_bag(bag, odom_type="std_msgs/msg/String")
    elif kind == "corrupt":
        bag.mkdir()
        (bag / "junk.txt").write_text("no bag here")
    with pytest.raises(SystemExit) as exc:
        analyze_cli.main([str(bag), "--out", str(tmp_path / "out")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("vmpc-analyze: error: ") and expected in err
    assert not (tmp_path / "out").exists()


def test_a_bag_without_odometry_or_ground_truth_is_refused(tmp_path):
    bag = write_bag(tmp_path / "b", skip=("/odom",))
    with BagReader(bag) as reader, pytest.raises(BagError, match="topic not in the bag: /odom"):
        analyze(reader, "b")
