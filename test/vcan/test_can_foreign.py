"""Foreign traffic on the bus (vmpc-can-bench's measurement, small): the bridge's kernel filter
keeps 1 kHz of frames of other ids out of its Python threads.

The bridge here is vmpc-can-bench's own (it starts one), so this module runs after
test_can_bridge.py's bridge has left the bus.
"""

from __future__ import annotations

from vmpc_ros.tools.can_bench import run_bench

STARTUP = 180.0     # s: a node's start in the software-emulated VM (a wait, not a bound)


def test_foreign_traffic_does_not_delay_commands(can_interface, tmp_path):
    """1 kHz of foreign frames on the bus: the command-to-frame latency (publish -> frame on
    the wire, matched by a unique speed per command) does not grow, nor the bridge's CPU."""
    quiet, busy = run_bench(can_interface, 4.0, 1000.0, tmp_path, startup_timeout=STARTUP)
    print(f"command-to-frame latency: {quiet}\n{busy}")
    assert quiet.matched >= 0.9 * quiet.commands and busy.matched >= 0.9 * busy.commands
    assert busy.foreign_frames >= 0.8 * 4000  # 1 kHz for 4 s, less the generator's timer slack
    # no growth. The VM emulates its CPUs, so the figures are noisy: over runs the quiet
    # median was 10-13 ms and the busy one 11.6-12.4 ms, the p99s 24-34 ms with one busy p99 of
    # 91 ms. What the bounds must catch is the bridge handling every foreign frame in Python
    # (before its kernel filter): median 130 ms to 0.9 s with 1 kHz of traffic.
    assert busy.median <= 1.5 * quiet.median + 0.002
    assert busy.p99 <= quiet.p99 + 0.1
    # With two vCPUs even a bridge that reads every foreign frame in Python keeps these bounds
    # (measured: median 11.8 ms); what its kernel filter saves shows in its CPU time, which the
    # foreign traffic must not raise by more than 30 % (+0.2 s for the /proc tick resolution)
    assert busy.bridge_cpu <= 1.3 * quiet.bridge_cpu + 0.2
