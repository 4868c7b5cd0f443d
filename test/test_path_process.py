"""The path intake in a child process (vmpc_ros.ros.path_process), over real DDS.

The test process publishes the path topics (latched) from its own participant; the child (a
fresh interpreter, its own rclpy context and participant) takes them. Reference values: the
same bytes through the in-process PathIntake (the thread intake, checked against rclpy's
serialization in test_hardening_paths.py), the maximum of 50 000 poses, the pairing timeout of
1 s, the exit code of a process killed by SIGKILL (-9, subprocess's convention), and the
restart waits as the tests set them (first, doubled, capped; path_process's module docstring).
The children are killed by their pids (processes this test's intake or controller started).
Waits are on conditions with generous timeouts (a spawned interpreter importing rclpy and
discovering the graph takes seconds on a busy 2-core host).
"""

from __future__ import annotations

import itertools
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry, Path as PathMsg
from sensor_msgs.msg import JointState, PointCloud2

from ros_graph import NodeProcess, new_domain_id, test_node, wait_for
from vmpc_ros.conventions import NS
from vmpc_ros.loop.command_loop import CommandLoop, load_configs
from vmpc_ros.ros import interfaces as ifc, path_process
from vmpc_ros.ros.path_intake import Pairing, PathIntake, pairing_problem
from vmpc_ros.ros.path_process import PathIntakeProcess, restart_delays
from vmpc_ros.tools.path_bench import _serialized_pair, _stamped

CONFIG = Path(__file__).resolve().parents[1] / "config" / "vmpc_controller.yaml"
LATCH = re.compile(r"tracking error e_y -?3\.\d\d m")   # the loop's latched stop, 3 m off


def test_the_pairing_problem_says_what_is_missing_and_for_how_long():
    none = Pairing(None, True, True, 5, 5)
    assert pairing_problem(none, 1.0, 100.0) is None
    only_path = Pairing(10.0, True, False, 5, None)
    assert pairing_problem(only_path, 1.0, 10.9) is None            # within the timeout
    assert pairing_problem(only_path, 1.0, 11.25) == \
        "path_profile missing for 1.2 s: no path/profile pair"
    differ = Pairing(10.0, True, True, 2_000_000_001, None)          # unreadable profile stamp
    assert pairing_problem(differ, 1.0, 12.0) == (
        "path and path_profile stamps differ for 2.0 s (path 2.000000001 s, profile none): "
        "no pair to use")


def test_the_restart_waits_double_up_to_the_longest():
    assert list(itertools.islice(restart_delays(1.0, 30.0), 7)) == [1, 2, 4, 8, 16, 30, 30]
    assert list(itertools.islice(restart_delays(0.5, 0.5), 3)) == [0.5, 0.5, 0.5]
    with pytest.raises(ValueError, match="0 < restart_delay <= restart_max_delay"):
        PathIntakeProcess(lambda *a: None, lambda: None, "/p", "/q", "n", restart_delay=2.0,
                          restart_max_delay=1.0)


@pytest.fixture
def intake_args():
    """Keyword arguments of the fixture's PathIntakeProcess (a test parametrizes them)."""
    return {}


@pytest.fixture
def published(intake_args):
    """The test's publishers and a child intake on a domain of their own."""
    domain = new_domain_id()
    loop = CommandLoop(*load_configs("", "", "vmpc"))
    delivered = threading.Event()
    intake = PathIntakeProcess(loop.prepare_path, delivered.set, "/path", "/path_profile",
                               "test_path_intake", "/", domain,
                               **intake_args)
    with test_node(domain) as node:
        pub_path = node.create_publisher(PathMsg, "/path", ifc.QOS_LATCHED)
        pub_prof = node.create_publisher(PointCloud2, "/path_profile", ifc.QOS_LATCHED)
        intake.start()
        try:
            assert intake.wait_started(60.0), "the child did not start"
            assert wait_for(lambda: pub_path.get_subscription_count() > 0
                            and pub_prof.get_subscription_count() > 0, 30.0)
            yield loop, intake, delivered, pub_path, pub_prof
        finally:
            intake.stop()


def result_of(intake, delivered, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        delivered.wait(0.05)
        delivered.clear()
        r = intake.take()
        if r is not None:
            return r
    raise AssertionError("no result from the child")


def test_the_child_prepares_refuses_and_reports_pairing(published):
    loop, intake, delivered, pub_path, pub_prof = published
    path, prof = _serialized_pair(3000)
    pub_path.publish(_stamped(path, 5))
    pub_prof.publish(_stamped(prof, 5))
    r = result_of(intake, delivered)
    # the same bytes through the thread intake of this process: the same prepared path
    want = PathIntake(loop.prepare_path, lambda: None).process(
        _stamped(path, 5), _stamped(prof, 5), (5, 5))
    assert (r.stamp_ns, r.poses, r.reason) == (5, 3000, "")
    for key in ("x", "y", "heading", "curvature", "s"):
        assert np.array_equal(getattr(r.prepared.path, key), getattr(want.prepared.path, key))
    assert np.array_equal(r.prepared.speed, want.prepared.speed)
    assert loop.install_path(r.prepared) and loop.path_stamp_ns == 5

    # above the maximum: refused from its pose count, before its profile
    big, _ = _serialized_pair(60_000)
    pub_path.publish(_stamped(big, 7))
    r = result_of(intake, delivered)
    assert r.prepared is None and r.stamp_ns == 7
    assert r.reason == "path has 60000 poses, more than the maximum 50000"
    # path 7 and profile 5 do not pair: reported once the timeout (1 s) has passed
    assert wait_for(lambda: intake.pairing_problem() is not None, 10.0)
    assert intake.pairing_problem().startswith("path and path_profile stamps differ for 1.")
    assert "(path 0.000000007 s, profile 0.000000005 s)" in intake.pairing_problem()
    assert intake.failure is None and intake.restarts == 0 and intake.restarted() is None


def kill_child(intake, delivered) -> tuple[int, str]:
    """SIGKILL the intake's child (started by this process); (its pid, the failure then)."""
    pid = intake.pid
    delivered.clear()
    os.kill(pid, signal.SIGKILL)
    assert wait_for(lambda: intake.failure is not None, 10.0)
    return pid, intake.failure


@pytest.mark.parametrize("intake_args", [dict(restart_delay=0.5, restart_max_delay=1.5,
                                              stable_run=10.0)])
def test_a_killed_child_is_restarted_with_a_backoff_and_the_same_path_changes_nothing(
        published):
    """The child killed (SIGKILL: exit code -9, subprocess's convention): the intake says why
    and when it restarts, a new child (another pid) comes up and is told of, the latched pair
    comes again with its stamp and CommandLoop.install_path refuses it (False: the loop's state
    stays), a new pair is taken. Waits: 0.5 s, doubled after each end (1.0), capped at 1.5;
    back to 0.5 after a child that was up 10 s (stable_run; the first restarted child, up while
    two pairs come through it, must stay below it: 4 s was passed once at load 4-5)."""
    loop, intake, delivered, pub_path, pub_prof = published
    path, prof = _serialized_pair(300)
    pub_path.publish(_stamped(path, 5))
    pub_prof.publish(_stamped(prof, 5))
    first = result_of(intake, delivered)
    assert loop.install_path(first.prepared) and loop.path_stamp_ns == 5
    loop.latched = "a latched stop (stands for the loop's state)"

    pid, failure = kill_child(intake, delivered)
    assert delivered.is_set()               # the control thread is told
    assert re.fullmatch(r"path intake process ended \(exit code -9\); restart 1 in "
                        r"0\.[0-5] s|.*restart 1 starting", failure), failure
    assert intake.delay == 0.5
    assert intake.wait_up(60.0, restarts=1), intake.failure
    assert intake.pid != pid and intake.failure is None and intake.restarts == 1
    note = intake.restarted()
    assert note.startswith("path intake process restarted (1 restart), up ")
    assert note.endswith(": the one before ended (exit code -9)")
    assert intake.restarted(time.monotonic() + 10.5) is None   # RESTARTED_WARN = 10 s
    # the latched pair again, from the new child: the same arrays, refused by the loop
    again = result_of(intake, delivered)
    assert (again.stamp_ns, again.poses, again.reason) == (5, 300, "")
    assert np.array_equal(again.prepared.path.x, first.prepared.path.x)
    assert not loop.install_path(again.prepared)
    assert loop.path_stamp_ns == 5 and loop.latched.startswith("a latched stop")
    # a new pair after the restart is taken (and releases the latch)
    pub_path.publish(_stamped(path, 9))
    pub_prof.publish(_stamped(prof, 9))
    r = result_of(intake, delivered)
    assert r.stamp_ns == 9 and loop.install_path(r.prepared)
    assert loop.path_stamp_ns == 9 and loop.latched is None

    # ended again right after its start: the wait doubles, then is capped
    for n, delay in ((2, 1.0), (3, 1.5)):
        pid, failure = kill_child(intake, delivered)
        assert intake.delay == delay and f"restart {n}" in failure, failure
        assert intake.wait_up(60.0, restarts=n), intake.failure
        assert intake.pid != pid
        assert intake.restarted().startswith(f"path intake process restarted ({n} restarts)")
    # a child up for stable_run (10 s): the next wait is the first one again
    up = time.monotonic()
    assert wait_for(lambda: time.monotonic() - up > 10.2, 15.0)
    kill_child(intake, delivered)
    assert intake.delay == 0.5
    assert intake.wait_up(60.0, restarts=4), intake.failure
    assert result_of(intake, delivered).stamp_ns == 9      # pair 9 re-delivered


def hanging_boot(marker: Path) -> str:
    """path_process.CHILD_BOOT for children of which the first hangs at its start: it creates
    `marker` and sleeps (its pipe unread, never "started"); a child that finds `marker` there
    starts as always."""
    m = repr(str(marker))
    return (f"import os, time\nif not os.path.exists({m}):\n    open({m}, 'w').close()\n"
            f"    time.sleep(3600)\n{path_process.CHILD_BOOT}")


def test_a_child_that_hangs_at_its_start_is_killed_at_the_start_timeout_and_replaced(
        tmp_path, monkeypatch):
    """The first child hangs at its start (a real process started by the real supervising
    thread, its command line patched to sleep first: hanging_boot): at the start timeout
    (10 s here: the next child's start, 1-3 s on a busy 2-core host, must fit in it) it is
    killed and reaped (no process with its pid afterwards), its end is a
    failure naming the timeout with the restart's wait (1.0 s, the default
    path_intake_restart_delay); during that wait `pid` is None; a new child (another pid)
    comes up and the latched pair arrives through it. Bounds: the end comes no earlier than
    the timeout after the spawn (the deadline), and within 30 s of it (the kill's wait is
    STOP_TIMEOUT, 5 s; the rest is a busy host's slack)."""
    timeout = 10.0
    marker = tmp_path / "hung"
    monkeypatch.setattr(path_process, "CHILD_BOOT", hanging_boot(marker))
    domain = new_domain_id()
    loop = CommandLoop(*load_configs("", "", "vmpc"))
    delivered = threading.Event()
    intake = PathIntakeProcess(loop.prepare_path, delivered.set, "/path", "/path_profile",
                               "test_path_intake", "/", domain, start_timeout=timeout,
                               restart_delay=5.0, restart_max_delay=5.0)
    # (a 5 s backoff: read within it on a host that stalls this process for a second)
    with test_node(domain) as node:
        pub_path = node.create_publisher(PathMsg, "/path", ifc.QOS_LATCHED)
        pub_prof = node.create_publisher(PointCloud2, "/path_profile", ifc.QOS_LATCHED)
        path, prof = _serialized_pair(300)
        pub_path.publish(_stamped(path, 5))
        pub_prof.publish(_stamped(prof, 5))
        spawned = time.monotonic()
        intake.start()
        try:
            assert wait_for(lambda: intake.pid is not None, 30.0)
            hung = intake.pid
            assert wait_for(marker.exists, 30.0)          # the hung child, sleeping
            assert Path(f"/proc/{hung}").exists()
            assert not intake.wait_started(60.0)          # ended: the start wait ends too
            ended = time.monotonic()
            failure = intake.failure
            pid_then, restarts_then = intake.pid, intake.restarts
            assert timeout <= ended - spawned < timeout + 30.0, ended - spawned
            assert re.fullmatch(r"path intake process not up within 10 s; restart 1 in "
                                r"[0-5]\.\d s", failure), failure
            assert delivered.is_set()                     # the control thread is told
            assert not Path(f"/proc/{hung}").exists()     # killed and reaped
            # read in the backoff (no restart counted yet): no child, no pid
            assert (pid_then, restarts_then) == (None, 0)
            assert intake.wait_up(60.0, restarts=1), intake.failure
            new = intake.pid
            assert new not in (None, hung) and intake.failure is None
            assert intake.restarted().endswith(": the one before not up within 10 s")
            r = result_of(intake, delivered)
            arrived = time.monotonic()
            assert (r.stamp_ns, r.poses, r.reason) == (5, 300, "")
            assert loop.install_path(r.prepared) and loop.path_stamp_ns == 5
            print(f"\nhung child killed {ended - spawned:.2f} s after its spawn (timeout 10 s); "
                  f"the path through the new child {arrived - ended:.2f} s after that, "
                  f"{arrived - spawned:.2f} s after the hung child's spawn")
        finally:
            intake.stop()
    assert intake.pid is None and not Path(f"/proc/{new}").exists()


def test_a_stop_while_the_first_child_hangs_at_its_start_kills_it_and_starts_none(
        tmp_path, monkeypatch):
    """stop() while the first child hangs before it reads anything (hanging_boot; the start
    timeout, 300 s, far away): the child cannot read "stop", so it is killed after
    STOP_TIMEOUT (5 s) and reaped (no process with its pid afterwards); the supervising thread
    ends (no restart, no failure reported, never up). stop() returns after about STOP_TIMEOUT:
    no earlier (the clean end's wait), and within STOP_TIMEOUT + 20 s (the kill's own wait is
    up to STOP_TIMEOUT more; the rest a busy host's slack)."""
    marker = tmp_path / "hung"
    monkeypatch.setattr(path_process, "CHILD_BOOT", hanging_boot(marker))
    intake = PathIntakeProcess(lambda *a: None, lambda: None, "/path", "/path_profile",
                               "test_path_intake", "/", new_domain_id(), restart_delay=0.1,
                               restart_max_delay=0.1)
    assert intake.start_timeout == path_process.CHILD_START_TIMEOUT == 300.0
    intake.start()
    try:
        assert wait_for(lambda: intake.pid is not None, 30.0)
        hung = intake.pid
        assert wait_for(marker.exists, 30.0)          # the child sleeps in its start
    except BaseException:
        intake.stop()
        raise
    began = time.monotonic()
    intake.stop()
    took = time.monotonic() - began
    assert path_process.STOP_TIMEOUT <= took < path_process.STOP_TIMEOUT + 20.0, took
    assert not Path(f"/proc/{hung}").exists()         # killed and reaped
    assert not intake._thread.is_alive()
    assert intake.pid is None and intake.restarts == 0 and intake.failure is None
    assert not intake.wait_started(0.0)               # never up


def test_a_child_the_kill_does_not_end_is_named_and_the_next_one_started(tmp_path,
                                                                          monkeypatch):
    """A child that outlives its kill (as one in an uninterruptible sleep would: `_kill`
    patched to do nothing, the child hung at its start, start timeout 1 s): its end names
    its pid and that it was not reaped after SIGKILL, with why it was killed;
    the next child is started beside it (SIGKILL ends the first one when it wakes) and comes
    up. The test kills the first child itself."""
    marker = tmp_path / "hung"
    monkeypatch.setattr(path_process, "CHILD_BOOT", hanging_boot(marker))
    monkeypatch.setattr(path_process, "_kill", lambda proc: None)
    intake = PathIntakeProcess(lambda *a: None, lambda: None, "/path", "/path_profile",
                               "test_path_intake", "/", new_domain_id(), start_timeout=1.0,
                               restart_delay=5.0, restart_max_delay=5.0)
    intake.start()
    hung = None
    try:
        assert wait_for(lambda: intake.pid is not None, 30.0)
        hung = intake.pid
        assert not intake.wait_started(60.0)
        intake.start_timeout = 60.0  # for the next child (its start takes 1-3 s on a busy
        # host), read at its spawn after the 5 s backoff
        assert re.fullmatch(rf"path intake process {hung} not reaped after SIGKILL "
                            r"\(path intake process not up within 1 s\); restart 1 in "
                            r"[0-5]\.\d s", intake.failure), intake.failure
        assert Path(f"/proc/{hung}").exists()          # still there, as the reason says
        assert intake.wait_up(60.0, restarts=1), intake.failure
        assert intake.pid not in (None, hung)
    finally:
        if hung is not None:
            os.kill(hung, signal.SIGKILL)
        monkeypatch.undo()                             # the real _kill for stop()
        intake.stop()


def test_the_start_timeout_must_be_positive():
    with pytest.raises(ValueError, match=r"start timeout 0.0 s: need > 0"):
        PathIntakeProcess(lambda *a: None, lambda: None, "/p", "/q", "n", start_timeout=0.0)
    assert PathIntakeProcess(lambda *a: None, lambda: None, "/p", "/q", "n").start_timeout \
        == path_process.CHILD_START_TIMEOUT == 300.0


class Graph:
    """The controller in its own process, odometry at 50 Hz from this one (see
    test_controller_node.py), commands and diagnostics recorded with their receipt times."""

    def __init__(self, node):
        from vmpc_ros.sim.scenarios import built_in
        self.node, self.road = node, built_in("double_lane").path
        self.commands: list[tuple[float, ifc.Command]] = []
        self.diags: list = []
        self.pub_path = node.create_publisher(PathMsg, ifc.TOPIC_PATH, ifc.QOS_LATCHED)
        self.pub_prof = node.create_publisher(PointCloud2, ifc.TOPIC_PATH_PROFILE,
                                              ifc.QOS_LATCHED)
        self.pub_odom = node.create_publisher(Odometry, ifc.TOPIC_ODOM, ifc.QOS_DEFAULT)
        node.create_subscription(JointState, ifc.TOPIC_COMMAND, lambda m: self.commands.append(
            (time.monotonic(), ifc.command_from_msg(m))), ifc.QOS_DEFAULT)
        node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                 lambda m: self.diags.append(m.status[0]), ifc.QOS_DEFAULT)
        self.offset = 0.0      # m, the odometry's position left of the road's start
        node.create_timer(0.02, self._odom)

    def _odom(self):
        msg = Odometry()
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.header.frame_id, msg.child_frame_id = ifc.MAP_FRAME, ifc.BASE_FRAME
        h = float(self.road.heading[0])
        msg.pose.pose.position.x = float(self.road.x[0]) - self.offset * np.sin(h)
        msg.pose.pose.position.y = float(self.road.y[0]) + self.offset * np.cos(h)
        msg.pose.pose.orientation = ifc.yaw_to_quaternion(float(self.road.heading[0]))
        msg.twist.twist.linear.x = 5.0
        self.pub_odom.publish(msg)

    def send_path(self, stamp_s: float):
        m, c = ifc.path_to_msgs(self.road, 5.0, ifc.seconds_to_stamp(stamp_s))
        self.pub_path.publish(m)
        self.pub_prof.publish(c)


def intake_children(pid: int) -> list[int]:
    """The process's children that run the path intake (started by any of its threads:
    /proc lists a child under the thread that started it)."""
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            children = (task / "children").read_text().split()
        except OSError:
            continue                          # the thread ended meanwhile
        for child in children:
            try:
                cmdline = Path(f"/proc/{child}/cmdline").read_bytes()
            except OSError:
                continue
            if b"vmpc_ros.ros.path_process" in cmdline:
                found.append(int(child))
    return sorted(found)


def intake_orphans(domain: int) -> list[int]:
    """Path intake children of this test's controller (by its domain id) still running."""
    found = []
    for entry in Path("/proc").iterdir():
        try:
            cmdline = (entry / "cmdline").read_bytes()
            environ = (entry / "environ").read_bytes().split(b"\0")
        except (OSError, ValueError):
            continue                          # not a process, or gone meanwhile
        if b"vmpc_ros.ros.path_process" in cmdline and \
                f"ROS_DOMAIN_ID={domain}".encode() in environ:
            found.append(int(entry.name))
    return found


def values_of(d) -> dict[str, str]:
    return {kv.key: kv.value for kv in d.values}


def first_diag(g, since: int, predicate):
    """The first diagnostics from g.diags[since:] that satisfy `predicate`, or None."""
    return next((d for d in g.diags[since:] if predicate(d, values_of(d))), None)


def test_a_controller_whose_intake_dies_restarts_it_and_keeps_its_path_and_commands(tmp_path):
    """Its child killed, the controller keeps its path and its commands, says ERROR why and
    when the restart comes, starts a new child (another pid), says it restarted (value
    path_intake_restarts, a note for 10 s); the latched path comes again to the new child
    (paths_processed 1 -> 2) and changes nothing (a latched stop stays latched: only a new
    path releases it, CommandLoop.install_path); a new path published afterwards is taken;
    SIGINT still ends it with exit code 0 and no child left. The latch: odometry 3 m off the
    path, beyond max_lateral_error (2 m, config/vmpc_controller.yaml). Bounds: no gap above
    0.75 s between two commands from the kill on, as the controller's diagnostics measure it
    (50 Hz nominal, up to 0.1 s seen at host load 4; a tick that waited for a child's start
    would wait its restart delay of 1 s plus the start's seconds), at least 25 commands a
    second received on average (see test_controller_node.py)."""
    domain = new_domain_id()
    proc = NodeProcess("vmpc_controller", domain, tmp_path, "--params-file", str(CONFIG))
    try:
        with test_node(domain) as node:
            g = Graph(node)
            assert wait_for(lambda: g.pub_path.get_subscription_count() > 0, 60.0), proc.log()
            g.send_path(100.0)
            assert wait_for(lambda: any(d.message == "tracking" for d in g.diags), 30.0), \
                proc.log()
            # a latched stop: 3 m off the path, then back on it (the latch stays)
            g.offset = 3.0
            assert wait_for(lambda: any(LATCH.match(d.message) for d in g.diags), 10.0), \
                g.diags[-1].message
            g.offset = 0.0
            n = len(g.diags)
            on_path = f"{float(g.road.x[0])!r} {float(g.road.y[0])!r} 5.0"

            def latched(d, v):    # on the path again, the stop still latched
                return (d.level == DiagnosticStatus.ERROR and LATCH.match(d.message)
                        and v["odom_key"] == on_path)
            assert wait_for(lambda: first_diag(g, n, latched), 10.0), g.diags[-1].message
            assert values_of(g.diags[-1])["paths_processed"] == "1"
            assert values_of(g.diags[-1])["path_intake_restarts"] == "0"

            assert wait_for(lambda: intake_children(proc.proc.pid), 10.0)
            (child,) = intake_children(proc.proc.pid)
            n, n_cmd, killed = len(g.diags), len(g.commands), time.monotonic()
            n_kill = n
            os.kill(child, signal.SIGKILL)       # the controller's own child: started here
            ended = "path intake process ended (exit code -9); restart 1 "

            def down(d, v):
                return v.get("path_intake", "").startswith(ended)
            assert wait_for(lambda: first_diag(g, n, down), 10.0), g.diags[-1].message
            d = first_diag(g, n, down)
            v = values_of(d)
            assert d.level == DiagnosticStatus.ERROR and f"; {ended}" in d.message
            assert re.fullmatch(re.escape(ended) + r"(in [01]\.\d s|starting)",
                                v["path_intake"]), v["path_intake"]
            assert v["path_intake_restarts"] == "0" and v["path_stamp_ns"] == str(100 * NS)

            # a new child, and the pair it takes again changes nothing
            assert wait_for(lambda: intake_children(proc.proc.pid) not in ([], [child]),
                            60.0), proc.log()
            (new_child,) = intake_children(proc.proc.pid)

            def again(d, v):
                return v["paths_processed"] == "2"
            assert wait_for(lambda: first_diag(g, n, again), 60.0), g.diags[-1].message
            m = g.diags.index(first_diag(g, n, again))
            assert wait_for(lambda: len(g.diags) >= m + 5, 10.0)
            for d in g.diags[m:m + 5]:     # this one and the next four: still latched
                v = values_of(d)
                assert d.level == DiagnosticStatus.ERROR and LATCH.match(d.message), d.message
                assert v["odom_key"] == on_path
                assert v["path_stamp_ns"] == str(100 * NS) and v["path_intake_restarts"] == "1"
            assert intake_children(proc.proc.pid) == [new_child]

            # a new path is taken: the latch released
            n = len(g.diags)
            g.send_path(200.0)

            def taken(d, v):
                return v["path_stamp_ns"] == str(200 * NS) and d.message.startswith("tracking")
            assert wait_for(lambda: first_diag(g, n, taken), 30.0), g.diags[-1].message
            # the restart was reported (for 10 s after the new child came up)
            note = "path intake process restarted (1 restart), up "
            noted = [d for d in g.diags if note in values_of(d).get("path_intake", "")]
            assert noted and all(note in d.message for d in noted), g.diags[-1].message
            assert values_of(noted[0])["path_intake"].endswith(
                ": the one before ended (exit code -9)")
            assert values_of(g.diags[-1])["path_intake_restarts"] == "1"

            # commands throughout: the controller's own largest gap (its diagnostics, over
            # 5 s windows: this process's receipt may stall on a busy host) and the count
            # received here
            gaps = [float(values_of(d)["command_max_gap_s"]) for d in g.diags[n_kill:]
                    if "command_max_gap_s" in values_of(d)]
            assert gaps and max(gaps) < 0.75, max(gaps)
            times = [t for t, _ in g.commands[n_cmd:]]
            span = times[-1] - killed
            assert len(times) >= 25 * span, (len(times), span)
            assert all(np.isfinite([c.steer, c.speed]).all() for _, c in g.commands[n_cmd:])
            assert proc.alive()
        assert proc.stop() == 0, proc.log()
        assert wait_for(lambda: not intake_orphans(domain), 10.0), intake_orphans(domain)
    finally:
        proc.stop()


def test_a_controller_stopped_while_its_intake_waits_to_restart_ends_cleanly(tmp_path):
    """The child killed with a restart 600 s away: ERROR says so, no child is started, and
    SIGINT ends the controller at once (exit code 0, within NodeProcess.stop's 10 s: the
    backoff does not hold the shutdown) with no child left behind."""
    domain = new_domain_id()
    proc = NodeProcess("vmpc_controller", domain, tmp_path, "--params-file", str(CONFIG),
                       "-p", "path_intake_restart_delay:=600.0",
                       "-p", "path_intake_restart_max_delay:=600.0")
    try:
        with test_node(domain) as node:
            g = Graph(node)
            assert wait_for(lambda: g.pub_path.get_subscription_count() > 0, 60.0), proc.log()
            assert wait_for(lambda: intake_children(proc.proc.pid), 10.0)
            (child,) = intake_children(proc.proc.pid)
            n = len(g.diags)
            os.kill(child, signal.SIGKILL)
            waiting = "path intake process ended (exit code -9); restart 1 in 5"

            def down(d, v):
                return d.level == DiagnosticStatus.ERROR and \
                    v.get("path_intake", "").startswith(waiting)
            assert wait_for(lambda: first_diag(g, n, down), 10.0), g.diags[-1].message
            assert intake_children(proc.proc.pid) == []
            stopped = time.monotonic()
            assert proc.stop() == 0, proc.log()
            assert time.monotonic() - stopped < 10.0
        log = proc.log_path.read_text()
        assert "Traceback" not in log, log
        assert intake_orphans(domain) == []
    finally:
        proc.stop()


def test_restart_delays_the_wrong_way_round_are_refused_at_start_up(capfd):
    """A longest wait below the first: one line on stderr, exit code 1 (vmpc_ros.ros.main);
    each value alone is inside its range [0.1, 3600] s."""
    from vmpc_ros.nodes import vmpc_controller
    capfd.readouterr()
    code = vmpc_controller.main(["node", "--ros-args", "-p", "path_intake_restart_delay:=10.0",
                                 "-p", "path_intake_restart_max_delay:=5.0"])
    err = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert code == 1
    assert err == ["vmpc_controller: path_intake_restart_max_delay = 5 s is below "
                   "path_intake_restart_delay = 10 s"]


def test_a_stop_during_the_childs_start_leaves_no_child():
    """stop() right after start(), while the child imports rclpy: no restart, the child
    stopped and reaped (no process with its pid afterwards), no failure reported (the child
    may have come up meanwhile: its "started" is read)."""
    delivered = threading.Event()
    intake = PathIntakeProcess(lambda *a: None, delivered.set, "/path", "/path_profile",
                               "test_path_intake", "/", new_domain_id(), restart_delay=0.1,
                               restart_max_delay=0.1)
    intake.start()
    assert wait_for(lambda: intake.pid is not None, 30.0)
    pid = intake.pid
    intake.stop()
    assert not Path(f"/proc/{pid}").exists()
    assert intake.restarts == 0 and intake.failure is None


def test_a_stop_before_the_child_is_spawned_stops_it_before_its_arguments(monkeypatch):
    """stop() while the supervising thread is in Popen (held there until stop has begun): the
    thread sees the stop once the child exists and stops it itself; the child reads "stop"
    where its arguments belong and returns (exit code 0, child_main; a kill would be -9); it
    is reaped, never comes up, no restart, no failure."""
    real_popen = subprocess.Popen
    spawning, go, spawned = threading.Event(), threading.Event(), []

    def held_popen(*args, **kwargs):
        spawning.set()
        go.wait(30.0)
        spawned.append(real_popen(*args, **kwargs))
        return spawned[-1]
    monkeypatch.setattr(path_process.subprocess, "Popen", held_popen)
    intake = PathIntakeProcess(lambda *a: None, lambda: None, "/path", "/path_profile",
                               "test_path_intake", "/", new_domain_id(), restart_delay=0.1,
                               restart_max_delay=0.1)
    intake.start()
    assert spawning.wait(30.0)
    stopper = threading.Thread(target=intake.stop)
    stopper.start()
    assert wait_for(lambda: intake._stopping, 10.0)   # stop() has begun, saw no child
    go.set()
    stopper.join(30.0)
    assert not stopper.is_alive()
    (child,) = spawned
    assert child.returncode == 0
    assert not Path(f"/proc/{child.pid}").exists()
    assert intake.restarts == 0 and intake.failure is None
    assert not intake.wait_started(0.0)               # never up


def test_a_deliver_that_raises_ends_the_child_which_is_reaped_and_restarted():
    """`deliver` raising when the first child is up (its "started"), then again when told of
    that child's end: the error is the child's reason of its end, the old child is reaped
    (no process with its pid afterwards: not a zombie, not running beside the new one), the
    supervising thread lives on (the second error kept in deliver_error) and restarts a new
    child after the wait (0.2 s), which is up and told of."""
    calls, first_pid = [], []
    intake: PathIntakeProcess

    def deliver():
        calls.append(1)
        if len(calls) == 1:
            first_pid.append(intake.pid)
        if len(calls) <= 2:
            raise RuntimeError(f"deliver failed ({len(calls)})")
    intake = PathIntakeProcess(lambda *a: None, deliver, "/path", "/path_profile",
                               "test_path_intake", "/", new_domain_id(), restart_delay=0.2,
                               restart_max_delay=0.2)
    intake.start()
    try:
        assert intake.wait_up(60.0, restarts=1), intake.failure
        (pid,) = first_pid
        assert intake.pid != pid and not Path(f"/proc/{pid}").exists()
        assert intake.restarts == 1 and intake.failure is None and intake.delay == 0.2
        assert intake.restarted().endswith(
            ": the one before path intake: RuntimeError: deliver failed (1)"), \
            intake.restarted()
        assert intake.deliver_error == "RuntimeError: deliver failed (2)"
        assert len(calls) == 3                          # the new child's "started" told
        last = intake.pid
    finally:
        intake.stop()
    assert intake.pid is None and not Path(f"/proc/{last}").exists()


def test_a_controller_whose_first_child_hangs_logs_it_once_and_takes_the_path_through_the_next(
        tmp_path, monkeypatch, capfd):
    """vmpc_controller in this process (its intake a real child process), the first child
    hanging at its start (hanging_boot) and path_intake_start_timeout 10 s (the next child's
    start, 1-3 s on a busy 2-core host, must fit in it): the node's start
    wait ends with that child's kill (before START_TIMEOUT, 30 s), the ERROR naming the
    timeout is logged once (not again when the intake's notification is served), the next
    child comes up ("up again" logged) and the latched path published here is installed
    through it. Bounds: the start no shorter than the timeout; within 30 s (START_TIMEOUT)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from vmpc_ros.nodes.vmpc_controller import VmpcControllerNode
    marker = tmp_path / "hung"
    monkeypatch.setattr(path_process, "CHILD_BOOT", hanging_boot(marker))
    rclpy.init(args=["--ros-args", "--params-file", str(CONFIG), "-p", "trigger:=timer",
                     "-p", "path_intake_start_timeout:=10.0", "-p",
                     "path_intake_restart_delay:=5.0"], domain_id=new_domain_id())
    node = pub = executor = None
    try:
        t0 = time.monotonic()
        node = VmpcControllerNode()
        built = time.monotonic() - t0
        assert marker.exists() and node._intake.start_timeout == 10.0
        assert 10.0 <= built < path_process.START_TIMEOUT, built
        pub = rclpy.create_node("test_path_publisher")
        from vmpc_ros.sim.scenarios import built_in
        road = built_in("double_lane").path
        m, c = ifc.path_to_msgs(road, 5.0, ifc.seconds_to_stamp(100.0))
        pub.create_publisher(PathMsg, ifc.TOPIC_PATH, ifc.QOS_LATCHED).publish(m)
        pub.create_publisher(PointCloud2, ifc.TOPIC_PATH_PROFILE, ifc.QOS_LATCHED).publish(c)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.add_node(pub)
        deadline = time.monotonic() + 60.0
        while node.loop.path_stamp_ns != 100 * NS and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert node.loop.path_stamp_ns == 100 * NS, node._intake.failure
        assert node._intake.restarts == 1 and node._intake.failure is None
        err = capfd.readouterr().err
        said = [line for line in err.splitlines() if "not up within 10 s" in line]
        assert len(said) == 1, err
        assert "[ERROR]" in said[0] and re.search(
            r"path intake process not up within 10 s; restart 1 in [0-5]\.\d s: no new path "
            r"can arrive until then; no path yet$", said[0]), said[0]
        assert "path intake process up again (restart 1): new paths are taken again" in err
    finally:
        if executor is not None:
            executor.shutdown()
        for n in (pub, node):
            if n is not None:
                n.destroy_node()
        rclpy.try_shutdown()


def test_a_start_timeout_out_of_range_is_refused_at_start_up(capfd):
    """path_intake_start_timeout below its range [1, 3600] s: one line on stderr naming the
    key, value and range, exit code 1 (vmpc_ros.ros.main), like the restart delays."""
    from vmpc_ros.nodes import vmpc_controller
    capfd.readouterr()
    code = vmpc_controller.main(["node", "--ros-args", "-p", "path_intake_start_timeout:=0.5"])
    err = [line for line in capfd.readouterr().err.splitlines() if line.strip()]
    assert code == 1
    assert err == ["vmpc_controller: -p: path_intake_start_timeout = 0.5 is out of range "
                   "[1, 3600] s"]


def test_the_childs_imports_leave_out_the_controller_and_scipy():
    """The child imports what CHILD_BOOT imports: path_process with the intake and the message
    decoding, not the controller (scipy, the QP solvers): 1.5 of its 2.9 s of imports at load 7
    (python -X importtime), which a software-emulated VM multiplies."""
    import sys
    probe = ("import sys; from vmpc_ros.ros.path_process import child_main; "
             "print(sorted(m for m in ('scipy', 'osqp', 'vmpc_ros.core.controller', "
             "'vmpc_ros.loop.command_loop') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    assert out.strip() == "[]"
