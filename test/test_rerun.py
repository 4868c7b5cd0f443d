"""vmpc-rerun on a real recorded drive: the whole graph in lockstep (chassis_sim with the
single-track plant at most 2x real time, localization_bridge, path_server, vmpc_controller with
diagnostics every tick) on the double-lane road at 50 km/h, recorded by vmpc-record over real
DDS into a real rosbag2 bag, then re-run offline through CommandLoop.

Reference values: with the same code and params file the re-run must reproduce every recorded
command bit for bit (max |diff| exactly 0); with R (weight_steer_increment) x 4 the steering
must differ (the R = 1000 vs 5000 comparison of config/vmpc_controller.yaml moves the steering
by milliradians on this road) and vmpc-rerun must exit 1.
"""

import time
from pathlib import Path

import pytest
import yaml
from rosgraph_msgs.msg import Clock

from ros_graph import NodeProcess, graph_env, new_domain_id, test_node, wait_for
from vmpc_ros.bags.reader import BagReader
from vmpc_ros.bags.rerun import read_params_file, rerun
from vmpc_ros.ros import interfaces as ifc
from vmpc_ros.tools import rerun as rerun_cli
from vmpc_ros.tools.bringup import Graph, GraphSpec

CONFIG = Path(__file__).resolve().parents[1] / "config" / "vmpc_controller.yaml"
SIM_SECONDS = 20.0


NEEDED = ("/command", "/diagnostics", "/odom", "/path", "/path_profile")


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    """A bag of ~20 s of simulated driving that starts with the controller's first tick: the
    recorder runs first, then the three nodes (on sim time, so they wait for /clock), and only
    once it records their topics the simulator, which starts the clock."""
    tmp = tmp_path_factory.mktemp("drive")
    bag = tmp / "bag"
    domain = new_domain_id()
    recorder = NodeProcess("vmpc-record", domain, tmp, args=("--out", str(bag)))
    assert wait_for(lambda: "writing" in recorder.log(), 20.0), recorder.log()
    sim_time = ["-p", "use_sim_time:=true"]
    # in lockstep (the simulator advances only once the controller has answered, at most 2x
    # real time) the drive does not depend on the host's load; the car starts at rest
    spec = GraphSpec(road="double_lane", speed=50 / 3.6, plant="st", real_time_factor=2.0,
                     lockstep=True, extra={"chassis_sim": ["-p", "initial_speed:=0.0"]})
    nodes = Graph(GraphSpec(road=spec.road, speed=spec.speed, sim=False, extra={
        "path_server": sim_time,
        "localization_bridge": sim_time + ["-p", "odom_trigger:=imu"],
        "vmpc_controller": sim_time + ["-p", "lockstep:=true", "-p", "diagnostics_every:=1"]}),
        env=graph_env(domain), log_dir=tmp / "logs")
    sim = None
    clock = [0.0]
    try:
        nodes.start()
        assert wait_for(lambda: all(f"recording {t} " in recorder.log() for t in NEEDED), 30.0), \
            recorder.log()
        time.sleep(1.0)  # let every subscription match its publisher
        sim = NodeProcess("chassis_sim", domain, tmp, *Graph(spec).ros_args("chassis_sim")[1:])
        with test_node(domain) as node:
            node.create_subscription(
                Clock, "/clock", lambda m: clock.__setitem__(0, ifc.stamp_to_seconds(m.clock)),
                ifc.QOS_DEFAULT)
            assert wait_for(lambda: nodes.dead() is None and sim.alive()
                            and clock[0] >= SIM_SECONDS, 90.0, interval=0.1), \
                (nodes.dead(), clock[0], sim.log())
    finally:
        if sim is not None:
            sim.stop()
        nodes.stop()
        code = recorder.stop()
    assert code == 0, recorder.log()
    return bag


def test_the_same_code_and_params_reproduce_every_recorded_command_exactly(drive):
    with BagReader(drive) as reader:
        assert not reader.recovered
        report = rerun(reader, read_params_file(CONFIG), str(CONFIG), tolerance=0.0)
    print("\n".join(report.lines()))
    # every tick from the first (the recorder was up before the controller ticked); the
    # controller starts ticking a few seconds into the run, and skips ticks when its process
    # lags behind the 2x clock
    assert report.first_tick == 1
    assert report.ticks >= 250
    # notes allowed: commands at the end without diagnostics (the recorder stopped between the
    # two), and lockstep answers re-sent for a re-sent odometry (the simulator repeats its
    # sensor data when an answer is late, as on a busy host)
    assert all("at the end without" in n or "re-sent answers" in n for n in report.notes), \
        report.notes
    assert report.steer.max_abs == 0.0 and report.speed.max_abs == 0.0
    assert report.first_difference is None
    assert rerun_cli.main([str(drive), "--params-file", str(CONFIG), "--tolerance", "0"]) == 0


def test_the_drive_moved_and_steered(drive):
    """The drive is no standstill: the car accelerates along the road under control."""
    with BagReader(drive) as reader:
        speeds = [reader.deserialize(m).velocity[1] for m in reader.messages(["/command"])]
        steers = [reader.deserialize(m).position[0] for m in reader.messages(["/command"])]
    assert max(speeds) > 5.0 and max(abs(s) for s in steers) > 1e-3


def test_a_weight_change_is_reported_as_a_difference(drive, tmp_path, capsys):
    doc = yaml.safe_load(CONFIG.read_text())
    doc["/**"]["ros__parameters"]["weight_steer_increment"] *= 4.0
    changed = tmp_path / "vmpc_controller_r4.yaml"
    changed.write_text(yaml.safe_dump(doc))
    out = tmp_path / "report.json"
    code = rerun_cli.main([str(drive), "--params-file", str(changed), "--tolerance", "1e-6",
                           "--json", str(out)])
    text = capsys.readouterr().out
    print(text)
    assert code == 1
    assert "first tick beyond 1e-06" in text
    report = yaml.safe_load(out.read_text())   # JSON is YAML
    assert report["differs"] is True
    assert report["steer"]["max_abs"] > 1e-4       # rad
    assert report["first_difference"]["tick"] >= 1
    # the same with an override instead of a file
    assert rerun_cli.main([str(drive), "--params-file", str(CONFIG), "--param",
                           "weight_steer_increment=20000.0", "--tolerance", "1e-6"]) == 1


def test_vmpc_analyze_of_the_drive_uses_the_ground_truth(drive, tmp_path):
    """The whole-graph bound of test_graph.py (max |e_y| < 0.10 m, measured 25-30 mm at
    50 km/h); here the car accelerates from rest over the first ~150 m of the road."""
    from vmpc_ros.bags.analysis import analyze
    from vmpc_ros.tools import analyze as analyze_cli
    with BagReader(drive) as reader:
        rec, trace, record = analyze(reader, "drive")
    assert rec.source == "/ground_truth"
    assert record["max_abs_lateral_error_m"] < 0.10
    assert record["simulated_s"] > 0.8 * SIM_SECONDS
    assert analyze_cli.main([str(drive), "--out", str(tmp_path / "out")]) == 0
    assert len(list((tmp_path / "out").glob("*.png"))) == 6


def test_a_repeated_odometry_stamp_is_resolved_by_the_receipt_number_across_missed_messages():
    """Pure, no bag: the bag holds /odom stamped 10, 20, 20, 25, 26, 30, 30, 40 ns (each pose
    x = its position in the bag) and the node missed the two at positions 3 and 4 (its receipt
    numbers of positions 0, 1, 2, 5, 6, 7 are 1..6), so position - odom_index is -1 before the
    miss and +1 after it. The ticks of the unique stamps 10 (first) and 40 (last) give those
    offsets; a tick of a repeated stamp has one of the two, and only one of them lands on a
    position with its stamp: stamp 20 with receipt 3 is position 2, stamp 30 with receipt 4
    position 5."""
    from types import SimpleNamespace

    from vmpc_ros.bags.rerun import _odom_offsets, _odometry_of, _Recorded
    from vmpc_ros.loop.command_loop import OdomSample
    rec = _Recorded()
    for pos, stamp in enumerate((10, 20, 20, 25, 26, 30, 30, 40)):
        rec.odom_positions[stamp].append(pos)
        rec.odoms.append(OdomSample(stamp, float(pos), 0.0, 0.0, 1.0, 0.0, 0.0))
    ticks = [SimpleNamespace(values={"odom_stamp_ns": str(s), "odom_index": str(i), "tick": str(k)})
             for k, (s, i) in enumerate(((20, 3), (10, 1), (20, 3), (30, 4), (40, 6)), 1)]
    offsets = _odom_offsets(rec, ticks)
    assert offsets == [(None, -1), (-1, -1), (-1, 1), (-1, 1), (1, 1)]
    found = [_odometry_of(rec, t.values, o, "bag") for t, o in zip(ticks, offsets)]
    assert [sample.x for sample, _ in found] == [2.0, 0.0, 2.0, 5.0, 7.0]
    assert all(exact for _, exact in found)
    # without a receipt number (or with both offsets fitting) the node's odom_key, the
    # odometry's x, y, v_x exactly, picks it
    from vmpc_ros.loop.command_loop import odom_key
    keyed = {"odom_stamp_ns": "30", "odom_key": odom_key(rec.odoms[6]), "tick": "6"}
    assert _odometry_of(rec, keyed, (None, None), "bag") == (rec.odoms[6], True)
    assert _odometry_of(rec, keyed | {"odom_key": ""}, (None, None), "bag") == (rec.odoms[6], False)


def test_a_re_sent_lockstep_answer_is_left_out_and_a_missing_diagnostic_is_not():
    """Pure, no bag: commands A(t=1), A(t=1) again (the node's re-sent answer to a repeated
    odometry: same stamp and values), B(t=2), C(t=3), with diagnostics for t = 1, 2: the repeat
    is counted and left out, C keeps None (a missing diagnostic stays visible); a command of
    the same stamp but other values is no repeat."""
    from collections import deque

    from vmpc_ros.bags.decode import Command
    from vmpc_ros.bags.rerun import pair_commands
    a, b, c = Command(1, 0.1, 5.0), Command(2, 0.2, 5.0), Command(3, 0.3, 5.0)
    paired, repeats = pair_commands([a, a, b, c], {1: deque(["d1"]), 2: deque(["d2"])})
    assert repeats == 1
    assert paired == [(a, "d1"), (b, "d2"), (c, None)]
    other = Command(1, 0.15, 5.0)
    paired, repeats = pair_commands([a, other], {1: deque(["d1"])})
    assert repeats == 0 and paired == [(a, "d1"), (other, None)]
