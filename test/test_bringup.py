"""vmpc-bringup: the graph as processes; Ctrl-C stops all of them, a dying node stops the rest
and the exit code says which."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ros_graph import graph_env, new_domain_id, test_node, wait_for
from vmpc_ros.core.params import config_dir

BIN = Path(sys.executable).parent
_started: list[tuple[subprocess.Popen, dict[str, int]]] = []


@pytest.fixture(autouse=True)
def _no_graph_left_behind():
    """A failed test must not leave a graph running (one did, for an hour, using a core)."""
    yield
    while _started:
        proc, pids = _started.pop()
        for pid in [*pids.values(), proc.pid]:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        proc.wait(10)


def start(tmp_path, ignore_sigint: bool = False):
    """vmpc-bringup in a process; `ignore_sigint`: started with SIGINT ignored, as a
    background job of a non-interactive shell is."""
    err = (tmp_path / "bringup.err").open("w")
    proc = subprocess.Popen([str(BIN / "vmpc-bringup"), "--road", "double_lane", "--speed-kmh",
                             "30", "--plant", "st", "--real-time-factor", "1.0"],
                            env=graph_env(new_domain_id()), stdout=subprocess.DEVNULL,
                            stderr=err, stdin=subprocess.DEVNULL,
                            preexec_fn=(lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
                            if ignore_sigint else None)
    _started.append((proc, {}))
    text = lambda: (tmp_path / "bringup.err").read_text()  # noqa: E731
    assert wait_for(lambda: "started" in text(), 20.0), text()
    pids = {name: int(pid) for name, pid in re.findall(r"(\w+) \(pid (\d+)\)", text())}
    _started[-1] = (proc, pids)
    assert set(pids) == {"path_server", "localization_bridge", "vmpc_controller", "chassis_sim"}
    return proc, pids, text


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie is not alive
        return f.read().split()[2] != "Z"


def test_ctrl_c_stops_the_whole_graph(tmp_path):
    # also when SIGINT came in ignored (Python then raises no KeyboardInterrupt of its own)
    proc, pids, text = start(tmp_path, ignore_sigint=True)
    time.sleep(3.0)
    assert all(alive(p) for p in pids.values())
    proc.send_signal(signal.SIGINT)
    # each node gets SIGINT, then 10 s before SIGKILL (Graph.stop); nodes still starting on
    # a busy host (load 7) took more than 20 s to be gone
    assert proc.wait(45) == 0, text()
    assert "stopped" in text()
    assert wait_for(lambda: not any(alive(p) for p in pids.values()), 5.0)


def test_a_dying_node_stops_the_graph_and_is_named(tmp_path):
    proc, pids, text = start(tmp_path)
    time.sleep(2.0)
    os.kill(pids["localization_bridge"], signal.SIGKILL)
    assert proc.wait(20) == 1
    assert "localization_bridge exited with code -9" in text()
    assert wait_for(lambda: not any(alive(p) for p in pids.values()), 5.0)


def test_can_graph_arguments():
    """--can: the command goes controller -> can_bridge -> CAN -> mcu_emulator -> chassis_sim
    (whose command topic is remapped to the emulator's actuator_command)."""
    from vmpc_ros.tools.bringup import EXECUTABLES, Graph, GraphSpec
    spec = GraphSpec(road="double_lane", speed=15 / 3.6, plant="st", can_channel="vcan0")
    assert spec.nodes() == ["path_server", "localization_bridge", "vmpc_controller",
                            "chassis_sim", "can_bridge", "mcu_emulator"]
    graph = Graph(spec)
    sim = graph.ros_args("chassis_sim")
    assert sim[sim.index("-r") + 1] == "command:=actuator_command"
    bridge = graph.ros_args("can_bridge")
    assert "channel:=vcan0" in bridge and "vehicle_file:=vehicle_sedan.yaml" in bridge
    # a managed node: vmpc-bringup drives its transitions (test_lifecycle_client.py)
    assert "autostart:=false" in bridge and "autostart:=true" not in bridge
    assert "plant:=chassis_sim" in graph.ros_args("mcu_emulator")
    assert EXECUTABLES["can_bridge"] == "vmpc_can_bridge"
    on_chassis = GraphSpec(sim=False, can_channel="can0")
    assert on_chassis.nodes() == ["path_server", "localization_bridge", "vmpc_controller",
                                  "can_bridge"]
    assert "-r" not in Graph(GraphSpec()).ros_args("chassis_sim")


def test_lockstep_graph_arguments():
    """With the simulator the graph runs in lockstep: chassis_sim is the time source and waits
    (real_time_factor an upper bound, 100 for 0 = unbounded), the bridge publishes odometry
    after every IMU message, the controller ticks on it, no node at a real-time priority;
    --free-running and --can do not."""
    from vmpc_ros.tools.bringup import LOCKSTEP_UNBOUNDED, Graph, GraphSpec
    spec = GraphSpec(road="double_lane", plant="st", command_latency=0.03, gate_subscribers=2,
                     lockstep=True)
    assert spec.in_lockstep and spec.sim_time
    graph = Graph(spec)
    sim = graph.ros_args("chassis_sim")
    for p in ("publish_clock:=true", "lockstep:=true", "start_gate:=true",
              f"real_time_factor:={LOCKSTEP_UNBOUNDED}", "command_latency:=0.03",
              "start_ground_truth_subscribers:=2", "use_sim_time:=true"):
        assert p in sim, (p, sim)
    assert "lockstep:=true" in graph.ros_args("vmpc_controller")
    assert "odom_trigger:=imu" in graph.ros_args("localization_bridge")
    assert all("use_sim_time:=true" in graph.ros_args(n) for n in spec.nodes())
    # no real-time priority in lockstep; free-running, the nodes' own (their params files')
    for n in ("vmpc_controller", "localization_bridge"):
        assert "thread_priority:=0" in graph.ros_args(n)
    free = Graph(GraphSpec(lockstep=False, real_time_factor=2.0))
    assert not any("thread_priority" in a for n in spec.nodes() for a in free.ros_args(n))
    assert "lockstep:=true" not in free.ros_args("chassis_sim")
    assert "real_time_factor:=2.0" in free.ros_args("chassis_sim")
    assert "odom_trigger:=imu" not in free.ros_args("localization_bridge")
    wall = Graph(GraphSpec(lockstep=False))  # free-running at wall-clock time: no /clock
    assert "publish_clock:=false" in wall.ros_args("chassis_sim")
    assert not GraphSpec(can_channel="vcan0", lockstep=True).in_lockstep
    assert not GraphSpec(sim=False).sim_time


def test_bringup_bad_node_command_and_latency_exit_with_one_line():
    for args, words in ((["--node-command", "nosuchnode=foo"], "--node-command"),
                        (["--command-latency", "2"], "--command-latency"),
                        (["--lifecycle-timeout", "0"], "--lifecycle-timeout")):
        proc = subprocess.run([str(BIN / "vmpc-bringup"), *args], capture_output=True,
                              text=True, timeout=60, stdin=subprocess.DEVNULL)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode != 0 and len(lines) == 1 and words in lines[0], proc.stderr


# -- --can: vmpc-bringup as the bridge's lifecycle manager -------------------------------------
# the bridge is the real one on python-can's in-process virtual bus (a params dir whose
# can_bridge.yaml says so); the other nodes are stand-ins that sleep until SIGINT

STAND_IN = """\
import signal, sys, time
signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
while True:
    time.sleep(1.0)
"""


def managed_bringup(tmp_path, *extra: str, bridge_stand_in: bool = False):
    """vmpc-bringup --no-sim --can in its own process group (as a terminal's foreground job)."""
    params = tmp_path / "params"
    params.mkdir()
    for f in config_dir().glob("*.yaml"):
        text = f.read_text()
        if f.name == "can_bridge.yaml":
            text = text.replace("interface: socketcan", "interface: virtual")
            text = text.replace("diagnostics_period: 0.5", "diagnostics_period: 0.1")
        (params / f.name).write_text(text)
    stand_in = tmp_path / "stand_in.py"
    stand_in.write_text(STAND_IN)
    replaced = ["path_server", "localization_bridge", "vmpc_controller"]
    if bridge_stand_in:
        replaced.append("can_bridge")
    args = [str(BIN / "vmpc-bringup"), "--no-sim", "--can", "virtual0",
            "--params-dir", str(params), *extra]
    for node in replaced:
        args += ["--node-command", f"{node}={sys.executable} {stand_in}"]
    domain = new_domain_id()
    err = (tmp_path / "bringup.err").open("w")
    proc = subprocess.Popen(args, env=graph_env(domain), stdout=subprocess.DEVNULL, stderr=err,
                            stdin=subprocess.DEVNULL, process_group=0)
    _started.append((proc, {}))
    text = lambda: (tmp_path / "bringup.err").read_text()  # noqa: E731
    assert wait_for(lambda: "started" in text(), 20.0), text()
    pids = {name: int(pid) for name, pid in re.findall(r"(\w+) \(pid (\d+)\)", text())}
    _started[-1] = (proc, pids)
    return proc, pids, text, domain


def test_bringup_drives_the_bridge_and_deactivates_it_before_the_signal(tmp_path):
    from test_can_bridge_lifecycle import Diagnostics

    proc, pids, text, domain = managed_bringup(tmp_path)
    with test_node(domain) as node:
        diag = Diagnostics(node)
        assert wait_for(lambda: "can_bridge: activate done" in text(), 60.0), text()
        assert wait_for(lambda: diag.statuses and Diagnostics.values(
            diag.statuses[-1])["lifecycle_state"] == "active", 20.0), text()
        # a terminal's Ctrl-C: SIGINT to the foreground process group, which holds
        # vmpc-bringup only (each node has a group of its own)
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(45) == 0, text()
    out = text()
    lines = out.splitlines()
    # the bridge's own log lines come through vmpc-bringup's stderr, in order: the configure
    # and activate it was asked for, then the deactivate's stop frames, before its shutdown
    # and before any node was signalled (the stand-ins exit 0 on SIGINT)
    order = [next(i for i, line in enumerate(lines) if needle in line) for needle in (
        "can_bridge: lifecycle services up", "can_bridge]: configured:",
        "can_bridge: configure done", "can_bridge]: active: commanding",
        "can_bridge: activate done", "can_bridge]: inactive: stop frames sent",
        "can_bridge: deactivate done", "can_bridge: shutdown done", "vmpc-bringup: stopped")]
    assert order == sorted(order), out
    assert "signalling it" not in out and "error" not in out, out
    assert wait_for(lambda: not any(alive(p) for p in pids.values()), 5.0)


def test_bringup_exits_with_one_line_when_the_bridge_has_no_service(tmp_path):
    proc, pids, text, _ = managed_bringup(tmp_path, "--lifecycle-timeout", "2",
                                          bridge_stand_in=True)
    assert proc.wait(45) == 1, text()
    last = text().strip().splitlines()[-1]
    assert last == ("vmpc-bringup: error: can_bridge configure failed: no /can_bridge/change_state"
                    " service within 2 s (the node did not start, or is not a managed node); "
                    "graph stopped"), text()
    assert wait_for(lambda: not any(alive(p) for p in pids.values()), 5.0)
