"""The controller's path input under hostile load (issue 13, items 2 and 3).

A real vmpc_controller process, driven over DDS by `vmpc-path-bench`'s harness for a short
while per phase: new 3000-pose path pairs at 10 Hz, then one pair above the 50 000-pose
maximum, or one at it. Before the path handling left the control thread, 3000-pose paths at
10 Hz dropped the command rate to 28-35 Hz and a 100 000-pose path stopped the commands for 2 s
(14 s on a loaded machine; measured with this harness on a machine with a load of 26: 1.0-1.8 Hz
with gaps of 0.9-2.5 s). The bounds are relative to the idle phase of the same run, because
the load of a shared 2-core machine varies from run to run (a 50 Hz rclpy timer's p99 measured
27 ms here with both cores loaded, and the harness shares the cores): under the flood and after
the big path at least 70 % of the idle phase's commands, no gap above max(0.5 s, 3 x the idle
phase's largest); the big path is refused from its pose count, with the reason, or taken. The
decoder and the intake are checked against rclpy's own serialization in-process.
"""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import serialize_message
from std_msgs.msg import Header

from ros_graph import new_domain_id
from vmpc_ros.loop.command_loop import CommandLoop, load_configs
from vmpc_ros.ros import cdr, interfaces as ifc
from vmpc_ros.ros.path_intake import PathIntake
from vmpc_ros.tools.path_bench import _serialized_pair, _stamped, _straight, measure


@pytest.mark.parametrize("n, frames", [(0, None), (1, None), (2, None), (3, None), (3000, None),
                                       (6, ["", "m", "map", "odom", "x" * 9, "map"])])
def test_the_numpy_decoder_reads_what_rclpy_serialized(n, frames):
    path = _straight(max(n, 3))
    msg, cloud = ifc.path_to_msgs(path, 7.5, Time(sec=12, nanosec=34))
    msg.poses = msg.poses[:n]
    if frames:    # poses with frame ids of different lengths: read pose by pose
        msg.poses = [PoseStamped(header=Header(stamp=p.header.stamp, frame_id=f), pose=p.pose)
                     for p, f in zip(msg.poses, frames)]
    data = serialize_message(msg)
    head, x, y = cdr.path_points(data)
    assert (head.stamp_ns, head.frame_id, head.poses) == (12_000_000_034, "map", n)
    assert np.array_equal(x, [p.pose.position.x for p in msg.poses])
    assert np.array_equal(y, [p.pose.position.y for p in msg.poses])
    assert cdr.path_head(data) == head
    got, want = ifc.profile_from_msg(cdr.profile_cloud(serialize_message(cloud))), \
        ifc.profile_from_msg(cloud)
    assert set(got) == set(want) and all(np.array_equal(got[k], want[k]) for k in want)
    with pytest.raises(cdr.CdrError):
        cdr.path_points(data[:len(data) // 2] if n > 2 else b"\x01\x00")


def intake():
    loop = CommandLoop(*load_configs("", "", "vmpc"))
    delivered = []
    return loop, PathIntake(loop.prepare_path, lambda: delivered.append(1), max_poses=5000)


def test_the_intake_pairs_by_stamp_bounds_the_size_and_says_why():
    loop, it = intake()
    path, prof = _serialized_pair(3000)
    a, b = _stamped(path, 5), _stamped(prof, 5)
    assert it.process(a, None, (5, None)) is None             # half a pair: nothing yet
    assert it.process(a, _stamped(prof, 6), (5, 6)) is None   # stamps differ: nothing
    r = it.process(a, b, (5, 5))
    assert r.prepared is not None and r.poses == 3000 and r.reason == ""
    assert loop.install_path(r.prepared) and loop.path_stamp_ns == 5
    assert it.process(a, b, (5, 5)) is None                   # a republish: skipped
    big_path, _ = _serialized_pair(6000)
    r = it.process(_stamped(big_path, 7), None, (7, None))     # refused before its profile
    assert r.prepared is None and r.reason == "path has 6000 poses, more than the maximum 5000"
    r = it.process(b"\x00\x01\x00\x00\x01", b, (None, 5))
    assert r.prepared is None and r.reason == "path: ends at byte 5, inside a field"
    # mismatched stamps for longer than the pair timeout (1 s) are reported
    it.offer_path(_stamped(path, 8))
    it.offer_profile(_stamped(prof, 9))
    assert it.pairing_problem() is None
    import time
    problem = it.pairing_problem(time.monotonic() + 1.5)
    assert problem.startswith("path and path_profile stamps differ for 1.5 s (path "
                              "0.000000008 s, profile 0.000000009 s)"), problem
    it.offer_profile(_stamped(prof, 8))
    assert it.pairing_problem(time.monotonic() + 1.5) is None


@pytest.mark.parametrize("big", [60_000, 50_000])
def test_floods_and_a_big_path_do_not_stop_the_commands(tmp_path, monkeypatch, big):
    """A big path above the maximum (refused) and at it (taken): the controller's default
    intake, a child process, takes it."""
    monkeypatch.setenv("ROS_DOMAIN_ID", str(new_domain_id()))
    seconds = 3.0
    r = measure(seconds, poses=3000, rate=10.0, big=big, log=tmp_path / "controller.log")
    idle = r["idle"]
    assert idle["commands"] >= 0.3 * 50 * seconds, idle     # the harness itself works
    for phase in ("flood", "big"):
        f = r[phase]
        # against the same machine's idle phase (its load varies from run to run)
        assert f["commands"] >= 0.7 * idle["commands"], (phase, f, idle)
        assert f["max_gap_s"] < max(0.5, 3.0 * idle["max_gap_s"]), (phase, f, idle)
        # the controller's own figures in its diagnostics agree in kind
        assert f["controller_command_rate_hz"] >= 0.7 * idle["rate_hz"], (phase, f, idle)
        assert f["controller_command_max_gap_s"] < max(0.5, 3.0 * idle["max_gap_s"]), (phase, f)
    # the flood's paths were taken: the diagnostics name one of its last stamps
    assert int(r["flood"]["last_path_stamp_ns"]) >= int(r["flood"]["last_sent_stamp_ns"]) - 5e6
    if big > 50_000:
        assert "path refused: path has 60000 poses, more than the maximum 50000" in \
            r["big"]["messages"]
    else:   # taken: the diagnostics name its stamp
        assert r["big"]["last_path_stamp_ns"] == r["big"]["last_sent_stamp_ns"], r["big"]
