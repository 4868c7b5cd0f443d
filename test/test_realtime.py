"""SCHED_FIFO for a node's threads (vmpc_ros.ros.realtime) and the thread_priority of the
controller, the localization bridge and the CAN bridge (applied by ros.main.run).

Reference values: the Linux scheduling API (sched(7): SCHED_OTHER = 0, SCHED_FIFO = 1;
SCHED_RESET_ON_FORK makes new threads and children start with SCHED_OTHER; without
CAP_SYS_NICE and with RLIMIT_RTPRIO 0 setting SCHED_FIFO fails with EPERM) and the node's
parameter (config/vmpc_controller.yaml, localization_bridge.yaml, can_bridge.yaml:
thread_priority 50). The refused case drops
CAP_SYS_NICE from the process's bounding set with util-linux `setpriv`.
"""

import os
import resource
import shutil
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from ros_graph import BIN, NodeProcess, graph_env, new_domain_id, test_node, wait_for
from vmpc_ros.ros import realtime
from vmpc_ros.ros.realtime import Scheduling, apply_fifo, thread_policies

CONFIG = Path(__file__).resolve().parents[1] / "config" / "vmpc_controller.yaml"
OTHER, FIFO = os.SCHED_OTHER, os.SCHED_FIFO


def fifo_permitted(priority: int) -> bool:
    """Whether this process may set SCHED_FIFO at `priority` (root, or an rtprio limit)."""
    return os.geteuid() == 0 or resource.getrlimit(resource.RLIMIT_RTPRIO)[0] >= priority


def run_python(code: str, prefix: tuple[str, ...] = ()) -> str:
    """`code` in a fresh interpreter (so that this test process keeps its policy)."""
    out = subprocess.run([*prefix, sys.executable, "-c", textwrap.dedent(code)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_priority_zero_changes_nothing():
    before = thread_policies()
    assert apply_fifo(0) == Scheduling(0, 0, "")
    assert thread_policies() == before


@pytest.mark.parametrize("priority", [-1, 100])
def test_priority_out_of_range_is_refused(priority):
    with pytest.raises(ValueError, match=r"out of range \[0, 99\]"):
        apply_fifo(priority)


def test_every_thread_goes_fifo_and_what_starts_later_does_not():
    """Three threads (main + 2 waiting) all at SCHED_FIFO 10; a thread started afterwards and
    a forked child start with SCHED_OTHER (SCHED_RESET_ON_FORK)."""
    if not fifo_permitted(10):
        pytest.skip("this user may not set SCHED_FIFO (no CAP_SYS_NICE, rtprio < 10): the "
                    "refusal is tested by test_a_refusal_changes_nothing")
    out = run_python("""
        import os, threading
        from vmpc_ros.ros.realtime import apply_fifo, thread_policies
        stop = threading.Event()
        for _ in range(2):
            threading.Thread(target=stop.wait, daemon=True).start()
        result = apply_fifo(10)
        later = threading.Thread(target=stop.wait, daemon=True)
        later.start()
        pid = os.fork()
        if pid == 0:
            os._exit(os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK)
        _, status = os.waitpid(pid, 0)
        policies = thread_policies()
        print(result.priority, result.threads, result.refusal == "")
        print(sorted(v for t, v in policies.items() if t != later.native_id))
        print(policies[later.native_id], os.waitstatus_to_exitcode(status))
        stop.set()
    """)
    lines = out.splitlines()
    assert lines[0] == "10 3 True"
    assert lines[1] == str([(FIFO, 10)] * 3)
    assert lines[2] == f"{(OTHER, 0)} {OTHER}"


def test_a_refusal_changes_nothing():
    """Without CAP_SYS_NICE (and RLIMIT_RTPRIO 0): EPERM, named; the threads keep SCHED_OTHER."""
    if shutil.which("setpriv") is None:
        pytest.skip("util-linux setpriv is not installed")
    out = run_python("""
        import resource
        from vmpc_ros.ros.realtime import apply_fifo, thread_policies
        resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
        result = apply_fifo(50)
        print(result.priority, result.threads)
        print(result.refusal)
        print(sorted(set(thread_policies().values())))
    """, prefix=("setpriv", "--bounding-set", "-sys_nice"))
    lines = out.splitlines()
    assert lines[0] == "0 0"
    assert lines[1] == "SCHED_FIFO priority 50 refused: Operation not permitted"
    assert lines[2] == str([(OTHER, 0)])


@pytest.fixture
def two_threads(tmp_path):
    """(a task directory with this thread and one other waiting thread of this process, their
    ids in order); the other thread ends after the test."""
    own = threading.get_native_id()
    stop = threading.Event()
    other = threading.Thread(target=stop.wait, daemon=True)
    other.start()
    tasks = tmp_path / "task"
    tasks.mkdir()
    (tasks / str(own)).mkdir()
    (tasks / str(other.native_id)).mkdir()
    yield tasks, sorted((own, other.native_id))
    stop.set()


RESET = os.SCHED_RESET_ON_FORK


def test_a_refusal_midway_restores_the_threads_already_set(monkeypatch, two_threads):
    """The second of two threads refused: the first gets its old policy back, with
    SCHED_RESET_ON_FORK still set (the kernel refuses to clear it without CAP_SYS_NICE: the
    fake refuses that too). Recorded calls; nothing really changes in this process."""
    tasks, (first, second) = two_threads
    calls = []

    def fake_set(tid, policy, param):
        calls.append((tid, policy, param.sched_priority))
        if tid == second and policy & ~RESET == FIFO:
            raise PermissionError(1, "Operation not permitted")
        if not policy & RESET:  # clearing the flag: EPERM as sched(7) says
            raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", fake_set)
    result = apply_fifo(20, tasks)
    assert result == Scheduling(0, 0, "SCHED_FIFO priority 20 refused: Operation not permitted")
    assert calls == [(first, FIFO | RESET, 20), (second, FIFO | RESET, 20),
                     (first, OTHER | RESET, 0)]


def test_a_thread_that_cannot_go_back_is_named(monkeypatch, two_threads):
    """The second thread refused and the first refused its way back too: the result says the
    first stays at the priority (1 thread, its id in the refusal)."""
    tasks, (first, second) = two_threads

    def fake_set(tid, policy, param):
        if tid == second or policy & ~RESET == OTHER:
            raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", fake_set)
    result = apply_fifo(20, tasks)
    assert result.priority == 20 and result.threads == 1
    assert result.refusal == ("SCHED_FIFO priority 20 refused: Operation not permitted; 1 "
                              "thread(s) already set could not be put back and stay at "
                              f"SCHED_FIFO 20 (ids {first})")


def test_excluded_threads_keep_their_policy():
    """exclude: a background thread's id is passed over (it stays SCHED_OTHER), the others go
    FIFO 10."""
    if not fifo_permitted(10):
        pytest.skip("this user may not set SCHED_FIFO (no CAP_SYS_NICE, rtprio < 10)")
    out = run_python("""
        import threading
        from vmpc_ros.ros.realtime import apply_fifo, thread_policies
        stop = threading.Event()
        background = threading.Thread(target=stop.wait, daemon=True)
        background.start()
        r = apply_fifo(10, exclude=frozenset({background.native_id}))
        p = thread_policies()
        print(r.priority, r.threads, p.pop(background.native_id), sorted(set(p.values())))
        stop.set()
    """)
    assert out.strip() == f"10 1 {(OTHER, 0)} {[(FIFO, 10)]}"


def test_a_node_built_in_another_program_leaves_its_scheduling_alone():
    """thread_priority is applied by the node's main (ros.main.run) only: a localization_bridge
    built in a program (here a fresh interpreter, as in a test) leaves that program's threads
    SCHED_OTHER, its `scheduling` 0."""
    out = run_python("""
        import rclpy
        from vmpc_ros.nodes.localization_bridge import LocalizationBridge
        from vmpc_ros.ros.realtime import thread_policies
        rclpy.init()
        node = LocalizationBridge()
        print(node.get_parameter("thread_priority").value, node.scheduling.priority,
              sorted(set(thread_policies().values())))
        node.destroy_node()
        rclpy.shutdown()
    """)
    assert out.strip().splitlines()[-1] == f"50 0 {[(OTHER, 0)]}"


def test_a_thread_that_ends_meanwhile_is_passed_over(tmp_path):
    """A task id without a thread (ended between the listing and the call) is skipped."""
    if not fifo_permitted(5):
        pytest.skip("this user may not set SCHED_FIFO: the refusal is tested above")
    out = run_python(f"""
        import threading
        from pathlib import Path
        from vmpc_ros.ros.realtime import apply_fifo
        tasks = Path({str(tmp_path)!r})
        (tasks / str(threading.get_native_id())).mkdir()
        (tasks / "999999999").mkdir()   # beyond pid_max: no such thread
        r = apply_fifo(5, tasks)
        print(r.priority, r.threads, repr(r.refusal))
    """)
    assert out.strip() == "5 1 ''"


def diagnostics_value(node, key: str, timeout: float = 30.0) -> str | None:
    """The first value of `key` in the controller's diagnostics."""
    from diagnostic_msgs.msg import DiagnosticArray

    from vmpc_ros.ros import interfaces as ifc
    seen = []
    node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                             lambda m: seen.extend(m.status), ifc.QOS_DEFAULT)

    def found():
        return next((kv.value for st in list(seen) for kv in st.values if kv.key == key), None)

    wait_for(lambda: found() is not None, timeout)
    return found()


def children(pid: int) -> list[int]:
    return [int(c) for p in Path(f"/proc/{pid}/task").iterdir()
            for c in (p / "children").read_text().split()]


@pytest.mark.parametrize("priority", [None, 0])
def test_controller_threads_run_at_the_parameter(tmp_path, priority):
    """The controller with config/vmpc_controller.yaml (thread_priority 50): every thread of its
    process SCHED_FIFO 50 but one, the path intake's (background work: SCHED_OTHER), its
    path-intake child SCHED_OTHER, and so is the child the intake starts after that one was
    killed (another pid); the diagnostics say 50. `thread_priority:=0`: every thread
    SCHED_OTHER, the diagnostics say 0."""
    if priority is None and not fifo_permitted(50):
        pytest.skip("this user may not set SCHED_FIFO 50: the refusal is tested below")
    import signal
    domain = new_domain_id()
    extra = () if priority is None else ("-p", f"thread_priority:={priority}")
    proc = NodeProcess("vmpc_controller", domain, tmp_path, "--params-file", str(CONFIG),
                       "-p", "path_intake_restart_delay:=0.1", *extra)
    try:
        with test_node(domain) as node:
            value = diagnostics_value(node, "thread_priority")
            assert value is not None, proc.log()
            policies = thread_policies(proc.proc.pid)
            kids = children(proc.proc.pid)
            assert len(kids) == 1, kids   # the path intake's child process
            child = set(thread_policies(kids[0]).values())
            os.kill(kids[0], signal.SIGKILL)
            assert wait_for(lambda: children(proc.proc.pid) not in ([], kids), 60.0), \
                proc.log()
            (restarted,) = children(proc.proc.pid)
            restarted_child = set(thread_policies(restarted).values())
        expected = 50 if priority is None else 0
        assert value == str(expected)
        values = sorted(policies.values())
        assert len(values) >= 3   # the executor's thread and the DDS middleware's
        if expected:
            assert values.count((OTHER, 0)) == 1, values  # the path intake's thread
            assert set(values) == {(OTHER, 0), (FIFO, 50)}
        else:
            assert set(values) == {(OTHER, 0)}
        assert child == restarted_child == {(OTHER, 0)}
        assert restarted != kids[0]
    finally:
        assert proc.stop() == 0, proc.log()


def test_controller_refused_the_priority_warns_and_keeps_commanding(tmp_path):
    """Without CAP_SYS_NICE: one WARN naming thread_priority and the refusal, the diagnostics
    say 0, the threads keep SCHED_OTHER, and the node still answers odometry with commands
    (no path: stand-still commands)."""
    if shutil.which("setpriv") is None:
        pytest.skip("util-linux setpriv is not installed")
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState

    from vmpc_ros.ros import interfaces as ifc
    domain = new_domain_id()
    log_path = tmp_path / "controller.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            ["setpriv", "--bounding-set", "-sys_nice", "prlimit", "--rtprio=0:0",
             str(BIN / "vmpc_controller"), "--ros-args", "--params-file", str(CONFIG)],
            env=graph_env(domain), stdout=log, stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL)
        try:
            with test_node(domain) as node:
                commands = []
                node.create_subscription(JointState, ifc.TOPIC_COMMAND, commands.append,
                                         ifc.QOS_DEFAULT)
                pub = node.create_publisher(Odometry, ifc.TOPIC_ODOM, ifc.QOS_DEFAULT)

                def odom():
                    msg = Odometry()
                    msg.header.stamp = node.get_clock().now().to_msg()
                    msg.header.frame_id, msg.child_frame_id = ifc.MAP_FRAME, ifc.BASE_FRAME
                    msg.pose.pose.orientation.w = 1.0
                    pub.publish(msg)

                node.create_timer(0.02, odom)
                value = diagnostics_value(node, "thread_priority")
                assert value == "0", log_path.read_text()
                n = len(commands)
                assert wait_for(lambda: len(commands) >= n + 20, 20.0), log_path.read_text()
                # prlimit execs the controller: the process is the controller itself
                assert set(thread_policies(proc.pid).values()) == {(OTHER, 0)}
        finally:
            proc.send_signal(2)
            code = proc.wait(20)
    text = log_path.read_text()
    warns = [line for line in text.splitlines()
             if "thread_priority 50: SCHED_FIFO priority 50 refused: Operation not permitted"
             in line]
    assert len(warns) == 1 and "WARN" in warns[0], text
    assert code == 0, text


def test_localization_bridge_threads_run_at_the_parameter(tmp_path):
    """localization_bridge with config/localization_bridge.yaml (thread_priority 50): every
    thread SCHED_FIFO 50, its diagnostics say 50."""
    if not fifo_permitted(50):
        pytest.skip("this user may not set SCHED_FIFO 50: the refusal is tested above")
    domain = new_domain_id()
    config = CONFIG.parent / "localization_bridge.yaml"
    proc = NodeProcess("localization_bridge", domain, tmp_path, "--params-file", str(config),
                       "-p", "diagnostics_period:=0.1")
    try:
        with test_node(domain) as node:
            value = diagnostics_value(node, "thread_priority")
            policies = thread_policies(proc.proc.pid)
        assert value == "50", proc.log()
        assert len(policies) >= 3 and set(policies.values()) == {(FIFO, 50)}
    finally:
        assert proc.stop() == 0, proc.log()


def test_can_bridge_threads_started_by_its_transitions_run_at_the_priority(tmp_path):
    """can_bridge managed (autostart false) on a virtual bus: at start every thread FIFO 50;
    configure and activate start its receive and send threads, which inherit it (after them
    the process has more threads, all FIFO 50); the diagnostics say 50."""
    if not fifo_permitted(50):
        pytest.skip("this user may not set SCHED_FIFO 50: the refusal is tested above")
    from lifecycle_msgs.msg import Transition

    from ros_graph import Lifecycle
    domain = new_domain_id()
    proc = NodeProcess("vmpc_can_bridge", domain, tmp_path, "-p", "interface:=virtual",
                       "-p", f"channel:=realtime{domain}", "-p", "diagnostics_period:=0.1",
                       "-p", "autostart:=false")
    try:
        with test_node(domain) as node:
            life = Lifecycle(node, "can_bridge", 60.0)
            assert diagnostics_value(node, "thread_priority") == "50", proc.log()
            before = thread_policies(proc.proc.pid)
            assert life.set(Transition.TRANSITION_CONFIGURE), proc.log()
            assert life.set(Transition.TRANSITION_ACTIVATE), proc.log()
            after = thread_policies(proc.proc.pid)
        assert set(before.values()) == {(FIFO, 50)}
        assert len(after) >= len(before) + 2   # can_recv and can_send at least
        assert set(after.values()) == {(FIFO, 50)}
    finally:
        assert proc.stop() == 0, proc.log()
