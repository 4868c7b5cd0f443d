"""can_bridge as a real process where there is no CAN bus to be had (no such interface, or a
kernel without CAN as on this CI machine): it keeps running, keeps retrying with backoff and
says so in its diagnostics; a bad DBC ends it at start with a one-line reason. The bus itself
is exercised in test/vcan/ (make test-vcan)."""

import subprocess
import sys
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from ros_graph import NodeProcess, graph_env, new_domain_id, test_node, wait_for
from vmpc_ros.ros import interfaces as ifc

BIN = Path(sys.executable).parent
ERROR = DiagnosticStatus.ERROR  # b"\x02": a byte field, as received


def test_no_bus_keeps_running_and_reports(tmp_path):
    domain = new_domain_id()
    bridge = NodeProcess("vmpc_can_bridge", domain, tmp_path, "-p", "channel:=nosuchcan0",
                         "-p", "diagnostics_period:=0.1", "-p", "reconnect_backoff_max:=0.4")
    seen = []
    try:
        with test_node(domain) as node:
            node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS,
                                     lambda m: seen.extend(m.status), ifc.QOS_DEFAULT)
            assert wait_for(lambda: len(seen) >= 20, 30.0), bridge.log()
        last = seen[-1]
        values = {kv.key: kv.value for kv in last.values}
        assert last.level == ERROR
        assert last.message.startswith("CAN bus down: open socketcan:nosuchcan0")
        # backoff 0.1, 0.2, 0.4, 0.4 ... s: in the >= 2 s seen, at least 4 attempts
        assert int(values["link_failures"]) >= 4
        assert values["link_up"] == "False" and values["frames_sent"] == "0"
        assert bridge.alive()
    finally:
        assert bridge.stop() == 0, bridge.log()


def test_bad_dbc_exits_with_reason(tmp_path):
    bad = tmp_path / "broken.dbc"
    bad.write_text("BO_ 1 X: 8 Y\n")  # cantools reads it: a DBC without our messages
    out = subprocess.run([str(BIN / "vmpc_can_bridge"), "--ros-args", "-p",
                          f"dbc_file:={bad}"], env=graph_env(new_domain_id()),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    lines = [ln for ln in out.stderr.splitlines() if ln.startswith("can_bridge:")]
    assert len(lines) == 1 and f"{bad}: no message 'VMPC_COMMAND' (has: X)" in lines[0], out.stderr
