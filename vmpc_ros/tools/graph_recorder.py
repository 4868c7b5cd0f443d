"""Record a running graph's ground truth, commands and diagnostics; compute the run's metrics.

Used by vmpc-demo. The recorder is an rclpy node in this process; times are the messages'
stamps (sim time when the graph runs on /clock). The trace, metrics.json record and figures
are vmpc_ros.bags.analysis's, the same as vmpc-analyze computes from a bag.

So that a lockstep run gives the same metrics every time, the recorder must see the whole run
and cut it at the same point: it subscribes `ground_truth` only once its other subscriptions
(command, path, diagnostics) have their publishers, and chassis_sim's start gate waits for
that subscriber (`start_ground_truth_subscribers`); the trace ends at the first ground-truth
sample within 3 m of the path's end (not where the spinning recorder happened to notice it).
The record adds chassis_sim's `mode` and `step_timeouts` (lockstep: control periods advanced
without their command; 0 in a run whose outcome is independent of the host's load).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from vmpc_ros.bags.analysis import build_trace, run_record, write_figures
from vmpc_ros.core.path import ReferencePath, tracking_error

CONNECT_TIMEOUT = 30.0  # s of wall time for the recorder's subscriptions to find their publishers
STALL_TIMEOUT = 30.0    # s of wall time without new ground truth (a lockstep start may wait
                        # for the controller's path up to 10 s): the run has stalled
CHECK_PERIOD = 0.1      # s of wall time between checks (nodes alive, progress on the path)
END_MARGIN = 3.0        # m before the path's end: the run is complete


def cut_at_end(ref: ReferencePath, truth: list, commands: list, steps: list):
    """The samples up to the first ground truth within END_MARGIN of the path's end (all of
    them if none is): the same cut in every run of the same trajectory."""
    s_hint = None
    for i, row in enumerate(truth):
        err = tracking_error(ref, *row[1:4], *row[4:7], s_hint=s_hint,
                             window=None if s_hint is None else 30.0)
        s_hint = err.s
        if err.s >= ref.length - END_MARGIN:
            t_end = row[0]
            return (truth[:i + 1], [c for c in commands if c[0] <= t_end],
                    [st for st in steps if st[0] <= t_end])
    return truth, commands, steps


class _Recording:
    """What the recorder receives: ground truth, commands, the controller's step times, the
    path, chassis_sim's status values and plant failures (rows in the messages' stamp
    seconds)."""

    def __init__(self):
        from vmpc_ros.ros import interfaces as ifc
        self._ifc = ifc
        self.truth, self.commands, self.steps, self.failures = [], [], [], []
        self.path_holder: dict = {}
        self.sim_status: dict[str, str] = {}

    def on_truth(self, m) -> None:
        ifc = self._ifc
        p, tw = m.pose.pose, m.twist.twist
        self.truth.append((ifc.stamp_to_seconds(m.header.stamp), p.position.x, p.position.y,
                           ifc.quaternion_to_yaw(p.orientation), tw.linear.x, tw.linear.y,
                           tw.angular.z))

    def on_command(self, m) -> None:
        ifc = self._ifc
        try:
            c = ifc.command_from_msg(m)
        except ifc.MessageError:
            return
        self.commands.append((ifc.stamp_to_seconds(m.header.stamp), c.steer, c.speed))

    def on_diag(self, m) -> None:
        for st in m.status:
            if st.name.startswith("chassis_sim"):
                if "plant failed" in st.message:
                    self.failures.append(st.message)
                self.sim_status.update({kv.key: kv.value for kv in st.values})
            if st.name != "vmpc_controller":
                continue
            v = {kv.key: kv.value for kv in st.values}
            if "build_time_s" in v:
                self.steps.append((self._ifc.stamp_to_seconds(m.header.stamp),
                                   float(v["build_time_s"]), float(v["solve_time_s"]),
                                   int(v["iterations"]), v["status"]))

    def on_path(self, m) -> None:
        self.path_holder["path"] = m

    def on_profile(self, m) -> None:
        self.path_holder["profile"] = m

    def reference(self) -> ReferencePath | None:
        """The received path as a ReferencePath (None before one came)."""
        if "path" not in self.path_holder:
            return None
        x, y = self._ifc.path_points_from_msg(self.path_holder["path"])
        return ReferencePath.from_points(x, y)


def _start(node, rec: _Recording, graph) -> float:
    """Subscribe command, diagnostics, path and profile, start the graph, and subscribe
    ground_truth once those have their publishers (or CONNECT_TIMEOUT passed, or a node died):
    chassis_sim's start gate waits for the ground-truth subscriber. The wall time (monotonic)
    the graph was started."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry, Path as PathMsg
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState, PointCloud2

    from vmpc_ros.ros import interfaces as ifc

    # deep reader queues: a burst of a fast lockstep run waits there while this process is busy
    deep = QoSProfile(depth=1000, reliability=ifc.QOS_DEFAULT.reliability)
    subs = [node.create_subscription(JointState, ifc.TOPIC_COMMAND, rec.on_command, deep),
            node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, rec.on_diag, deep),
            node.create_subscription(PathMsg, ifc.TOPIC_PATH, rec.on_path, ifc.QOS_LATCHED),
            node.create_subscription(PointCloud2, ifc.TOPIC_PATH_PROFILE, rec.on_profile,
                                     ifc.QOS_LATCHED)]
    graph.start()
    t0 = time.monotonic()
    while (time.monotonic() - t0 < CONNECT_TIMEOUT and graph.dead() is None
           and not all(sub.get_publisher_count() for sub in subs)):
        rclpy.spin_once(node, timeout_sec=0.05)
    node.create_subscription(Odometry, ifc.TOPIC_GROUND_TRUTH, rec.on_truth, deep)
    return t0


class _Watch:
    """The run's checks every CHECK_PERIOD: a node died, the plant failed, no new ground truth
    for STALL_TIMEOUT, the end of the path reached, |e_y| above 5 m; a progress line every 5 s."""

    def __init__(self, prog: str, rec: _Recording, graph, t0: float):
        self.prog, self.rec, self.graph = prog, rec, graph
        self.ref: ReferencePath | None = None
        self.last_report = self.last_truth = t0
        self.s_hint: float | None = None
        self.n_truth = 0

    def check(self) -> str | None:
        """The run's outcome once it has ended, else None."""
        rec = self.rec
        dead = self.graph.dead()
        if dead is not None:
            return f"node_failure: {dead[0]} exited with code {dead[1]}"
        if self.ref is None:
            self.ref = rec.reference()
        if rec.failures:
            return f"plant_failure: {rec.failures[0]}"
        truth = rec.truth
        if truth and len(truth) == self.n_truth:
            if time.monotonic() - self.last_truth > STALL_TIMEOUT:
                return (f"stalled: no new ground truth for {STALL_TIMEOUT:g} s (see "
                        "logs/chassis_sim.log)")
        elif truth:
            self.n_truth, self.last_truth = len(truth), time.monotonic()
        ref = self.ref
        if ref is not None and truth:
            err = tracking_error(ref, *truth[-1][1:4], *truth[-1][4:7], s_hint=self.s_hint,
                                 window=None if self.s_hint is None else 200.0)
            self.s_hint = err.s
            if time.monotonic() - self.last_report > 5.0:
                self.last_report = time.monotonic()
                print(f"{self.prog}: {truth[-1][0]:.1f} s simulated, {err.s:.0f} / "
                      f"{ref.length:.0f} m", flush=True)
            if err.s >= ref.length - END_MARGIN:
                return "completed"
            if abs(err.e_y) > 5.0:
                return "diverged"
        return None


def _watch(node, watch: _Watch, t0: float, timeout: float) -> str:
    """Spin the recorder until the run ends (`_Watch.check`), `timeout` s of wall time after t0
    pass ("timeout") or Ctrl-C ("interrupted"); the outcome."""
    import rclpy
    last_check = -math.inf
    try:
        while time.monotonic() - t0 < timeout:
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() - last_check < CHECK_PERIOD:
                continue  # messages first: the checks every CHECK_PERIOD
            last_check = time.monotonic()
            outcome = watch.check()
            if outcome is not None:
                return outcome
    except KeyboardInterrupt:
        return "interrupted"
    return "timeout"


def _write_results(prog: str, spec, out: Path, rec: _Recording, ref: ReferencePath,
                   outcome: str, wall: float) -> None:
    """metrics.json, the figures and the summary lines of a recorded run."""
    truth, commands, steps = rec.truth, rec.commands, rec.steps
    truth.sort(key=lambda row: row[0])
    if outcome == "completed":
        truth, commands, steps = cut_at_end(ref, truth, commands, steps)
    trace = build_trace(ref, truth, commands, steps, outcome)
    m = trace.metrics()
    controller = spec.schedule or "vmpc_controller"
    record = run_record(trace, spec.road, round(spec.speed * 3.6, 6), controller, wall)
    record["mode"] = rec.sim_status.get("mode", "")
    record["step_timeouts"] = int(rec.sim_status.get("step_timeouts", "0") or 0)
    record["command_latency_s"] = float(spec.command_latency)
    (out / "metrics.json").write_text(json.dumps([record], indent=2) + "\n")
    write_figures(trace, ref, out, f"{spec.road}_{spec.speed * 3.6:g}kmh",
                  f"graph demo: {spec.road}, {spec.speed * 3.6:g} km/h", controller)
    print(f"{prog}: {outcome}: {record['simulated_s']:.1f} s simulated in {wall:.1f} s wall "
          f"({record['simulated_s'] / wall:.1f}x real time), {record['mode'] or 'unknown mode'}, "
          f"{record['step_timeouts']} lockstep step timeout(s)")
    print(f"{prog}: max|e_y| {m.max_abs_lateral_error_m:.4f} m, "
          f"rms e_y {m.rms_lateral_error_m:.4f} m, "
          f"max|e_phi| {m.max_abs_heading_error_rad:.4f} rad, "
          f"max|beta| {m.max_abs_sideslip_rad:.4f} rad, "
          f"steer {m.steer_min_rad:.4f}..{m.steer_max_rad:.4f} rad, "
          f"rms steer rate {m.rms_steer_rate_rad_s:.4f} rad/s, "
          f"step mean {1e3 * m.solve_time_mean_s:.3f} ms, p99 {1e3 * m.solve_time_p99_s:.3f} ms")
    print(f"{prog}: wrote {out / 'metrics.json'} and 6 figures")


def record_run(prog: str, spec, out: Path, timeout: float, graph_class) -> int:
    """Start the graph of `spec`, record it until the run ends, write the results to `out`;
    0 for a completed run."""
    import rclpy

    out.mkdir(parents=True, exist_ok=True)
    graph = graph_class(spec, log_dir=out / "logs")
    rec = _Recording()
    rclpy.init()
    node = rclpy.create_node("vmpc_demo_recorder")
    from vmpc_ros.tools.bringup import GraphError
    try:
        t0 = _start(node, rec, graph)
    except GraphError as exc:  # the graph is stopped already (a node exited, the bridge failed)
        node.destroy_node()
        rclpy.try_shutdown()
        print(f"{prog}: error: {exc}; logs in {out / 'logs'}", file=sys.stderr)
        return 1
    watch = _Watch(prog, rec, graph, t0)
    try:
        outcome = _watch(node, watch, t0, timeout)
    finally:
        graph.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    wall = time.monotonic() - t0
    if watch.ref is None or len(rec.truth) < 10:
        print(f"{prog}: error: no path or no ground truth recorded ({outcome}); logs in "
              f"{out / 'logs'}")
        return 1
    _write_results(prog, spec, out, rec, watch.ref, outcome, wall)
    return 0 if outcome == "completed" else 1
