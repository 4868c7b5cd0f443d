"""vmpc_ros.ros.lifecycle_client against a real can_bridge process (autostart false, python-can's
in-process `virtual` bus: frames are counted by the bridge's own `frames_sent` diagnostics, as in
test_can_bridge_lifecycle.py, whose in-process test checks the stop frames' bytes; the real
vcan's are test/vcan/'s), and vmpc-bringup's Graph driving the bridge through it.

The client: configure refused with the bridge's own reason (a broken DBC, the reason read off
/rosout), configure once the file is mended, activate (frames go out), deactivate (at least the
two stop frames, then the count stands still), shutdown (finalized), a transition refused in
that state; no service within the bound, one line naming the transition, after the bound and
not much later; an abort ends a wait at once.

The Graph (bringup's, the other nodes replaced by stand-ins that sleep until SIGINT): the
bridge started unconfigured is brought to active by start(); stop() deactivates it (its log
says the stop frames went out) and shuts it down before the SIGINT; a bridge that no longer
answers (SIGSTOP) is given the transition bound, then the signal.
"""

from __future__ import annotations

import os
import signal
import sys
import time

import pytest
from test_can_bridge_lifecycle import Diagnostics, virtual_bridge

from ros_graph import new_domain_id, test_node, wait_for
from vmpc_ros.core.params import config_dir
from vmpc_ros.ros.lifecycle_client import Interrupted, LifecycleClient, LifecycleError
from vmpc_ros.tools.bringup import Graph, GraphError, GraphSpec

STARTUP = 60.0  # s: a wait for a node's start (not a bound)
# a bound's overrun allowed for this process's scheduling: spin_once returns within POLL
# (0.05 s) of the deadline on an idle host; 2 s covers a loaded one (load 8 seen here)
OVERRUN = 2.0

STAND_IN = """\
import signal, sys, time
signal.signal(signal.SIGINT, lambda *_: sys.exit(0))
while True:
    time.sleep(1.0)
"""


@pytest.fixture
def client_factory():
    made = []

    def make(target: str, domain: int) -> LifecycleClient:
        made.append(LifecycleClient(target, domain))
        return made[-1]

    yield make
    for c in made:
        c.close()


def frames_sent(status) -> int:
    return int(Diagnostics.values(status)["frames_sent"])


def test_client_drives_a_bridge_process(tmp_path, client_factory):
    domain = new_domain_id()
    dbc = tmp_path / "mcu.dbc"
    dbc.write_text("BO_ 1 X: 8 Y\n")  # a DBC without the bridge's messages
    bridge = virtual_bridge(domain, tmp_path, "-p", "autostart:=false", "-p", f"dbc_file:={dbc}")
    try:
        client = client_factory("can_bridge", domain)
        client.wait_for_service(STARTUP)
        assert client.service_seen
        assert client.state(10.0) == "unconfigured"
        with test_node(domain) as node:
            diag = Diagnostics(node)
            # refused, with the bridge's own one-line reason (its ERROR log line on /rosout)
            with pytest.raises(LifecycleError) as refused:
                client.change_state("configure", 10.0)
            assert refused.value.answered
            assert str(refused.value) == (f"can_bridge configure failed: {dbc}: no message "
                                          "'VMPC_COMMAND' (has: X)")
            assert client.state(10.0) == "unconfigured"

            dbc.write_text((config_dir() / "mcu_chassis.dbc").read_text())
            client.change_state("configure", 10.0)
            assert client.state(10.0) == "inactive"
            assert all(frames_sent(s) == 0 for s in diag.after(3))

            client.change_state("activate", 10.0)
            assert client.state(10.0) == "active"
            # a command frame every 20 ms (the DBC's period): 20 within the wait's bound
            assert wait_for(lambda: frames_sent(diag.statuses[-1]) >= 20, 20.0)

            active_sent = frames_sent(diag.after(1)[0])
            client.change_state("deactivate", 10.0)
            assert client.state(10.0) == "inactive"
            after = diag.after(5)
            counts = {frames_sent(s) for s in after}
            assert len(counts) == 1, counts           # nothing more while inactive
            assert counts.pop() >= active_sent + 2    # the two stop frames, at least
            assert "inactive: stop frames sent" in bridge.log()

            client.change_state("shutdown", 10.0)
            assert client.state(10.0) == "finalized"
            with pytest.raises(LifecycleError) as invalid:
                client.change_state("activate", 10.0)
            assert invalid.value.answered
            assert str(invalid.value) == "can_bridge activate failed: refused (no reason logged)"
        assert bridge.alive()
    finally:
        assert bridge.stop() == 0, bridge.log()


def test_client_without_the_service_fails_after_the_bound(client_factory):
    client = client_factory("no_such_node", new_domain_id())
    for call, transition in ((lambda: client.wait_for_service(1.0, "configure"), "configure"),
                             (lambda: client.change_state("activate", 1.0), "activate")):
        t0 = time.monotonic()
        with pytest.raises(LifecycleError) as failed:
            call()
        waited = time.monotonic() - t0
        assert 1.0 <= waited <= 1.0 + OVERRUN, waited
        message = str(failed.value)
        assert message == (f"no_such_node {transition} failed: no /no_such_node/change_state "
                           "service within 1 s (the node did not start, or is not a managed "
                           "node)")
        assert "\n" not in message and not failed.value.answered
    assert not client.service_seen
    # an abort ends the wait at its first poll, long before the bound
    t0 = time.monotonic()
    with pytest.raises(Interrupted):
        client.wait_for_service(30.0, abort=lambda: True)
    assert time.monotonic() - t0 < OVERRUN
    with pytest.raises(ValueError, match="unknown transition 'start'"):
        client.change_state("start", 1.0)


# -- bringup's Graph as the bridge's lifecycle manager -----------------------------------------

def graph_with_a_bridge(tmp_path, domain, transition_timeout=10.0) -> Graph:
    """The chassis graph of `vmpc-bringup --no-sim --can` with the bridge on a virtual bus and
    the three other nodes as stand-ins, logging into a list."""
    stand_in = tmp_path / "stand_in.py"
    stand_in.write_text(STAND_IN)
    spec = GraphSpec(sim=False, can_channel=f"graph{domain}", transition_timeout=transition_timeout,
                     lifecycle_timeout=STARTUP,
                     commands={n: [sys.executable, str(stand_in)]
                               for n in ("path_server", "localization_bridge", "vmpc_controller")},
                     extra={"can_bridge": ["-p", "interface:=virtual",
                                           "-p", "diagnostics_period:=0.1"]})
    from ros_graph import graph_env
    lines: list[str] = []
    graph = Graph(spec, env=graph_env(domain), log_dir=tmp_path / "logs", log=lines.append)
    graph.lines = lines
    return graph


def test_graph_brings_the_bridge_up_and_down(tmp_path):
    domain = new_domain_id()
    graph = graph_with_a_bridge(tmp_path, domain)
    log = tmp_path / "logs" / "can_bridge.log"
    try:
        with test_node(domain) as node:
            diag = Diagnostics(node)
            graph.start()
            assert [t.transition for t in graph.transitions] == ["configure", "activate"]
            assert all(not t.error for t in graph.transitions)
            assert wait_for(lambda: diag.statuses and Diagnostics.values(
                diag.statuses[-1])["lifecycle_state"] == "active", 20.0)
            assert "autostart:=false" in graph.ros_args("can_bridge")
            graph.stop()
    finally:
        graph.stop()
    assert [t.transition for t in graph.transitions] == [
        "configure", "activate", "deactivate", "shutdown"], graph.lines
    assert all(not t.error for t in graph.transitions), graph.transitions
    assert graph.procs["can_bridge"].returncode == 0
    text = log.read_text()
    # the deactivate's stop frames, then the shutdown, both before the SIGINT ended the node
    assert "inactive: stop frames sent" in text, text
    assert any(line.startswith("can_bridge: deactivate done") for line in graph.lines)
    assert all(p.returncode == 0 for p in graph.procs.values())


def test_graph_signals_a_bridge_that_does_not_answer(tmp_path):
    domain = new_domain_id()
    graph = graph_with_a_bridge(tmp_path, domain, transition_timeout=1.0)
    try:
        graph.start()
        bridge = graph.procs["can_bridge"]
        os.kill(bridge.pid, signal.SIGSTOP)  # alive, answering nothing
        t0 = time.monotonic()
        graph.stop(timeout=2.0)
        waited = time.monotonic() - t0
    finally:
        graph.stop()
    # the deactivate's bound (1 s), the one get_state after it (STATE_WAIT, 2 s), the signals'
    # wait (2 s), then SIGKILL
    assert waited <= 1.0 + 2.0 + 2.0 + OVERRUN + 5.0, waited
    failed = graph.transitions[-1]
    assert failed.transition == "deactivate"
    assert failed.error == ("can_bridge deactivate failed: no answer within 1 s (state unknown: "
                            "get_state unanswered too)")
    assert f"{failed.error}; signalling it" in graph.lines
    assert bridge.returncode == -signal.SIGKILL


def test_graph_start_fails_with_one_line_when_the_bridge_has_no_service(tmp_path):
    domain = new_domain_id()
    graph = graph_with_a_bridge(tmp_path, domain)
    graph.spec.commands["can_bridge"] = graph.spec.commands["path_server"]  # no managed node
    graph.spec.lifecycle_timeout = 1.0
    t0 = time.monotonic()
    with pytest.raises(GraphError) as failed:
        graph.start()
    assert time.monotonic() - t0 <= 1.0 + OVERRUN + 10.0  # the bound, then the stop's wait
    assert str(failed.value) == ("can_bridge configure failed: no /can_bridge/change_state "
                                 "service within 1 s (the node did not start, or is not a "
                                 "managed node)")
    assert all(p.poll() is not None for p in graph.procs.values())  # the graph stopped
