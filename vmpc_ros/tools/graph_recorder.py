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


def record_run(prog: str, spec, out: Path, timeout: float, graph_class) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry, Path as PathMsg
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState, PointCloud2

    from vmpc_ros.ros import interfaces as ifc

    out.mkdir(parents=True, exist_ok=True)
    graph = graph_class(spec, log_dir=out / "logs")
    truth, commands, steps, failures = [], [], [], []
    path_holder: dict = {}
    sim_status: dict[str, str] = {}
    rclpy.init()
    node = rclpy.create_node("vmpc_demo_recorder")

    def on_truth(m: Odometry):
        p, tw = m.pose.pose, m.twist.twist
        truth.append((ifc.stamp_to_seconds(m.header.stamp), p.position.x, p.position.y,
                      ifc.quaternion_to_yaw(p.orientation), tw.linear.x, tw.linear.y,
                      tw.angular.z))

    def on_command(m: JointState):
        try:
            c = ifc.command_from_msg(m)
        except ifc.MessageError:
            return
        commands.append((ifc.stamp_to_seconds(m.header.stamp), c.steer, c.speed))

    def on_diag(m: DiagnosticArray):
        for st in m.status:
            if st.name.startswith("chassis_sim"):
                if "plant failed" in st.message:
                    failures.append(st.message)
                sim_status.update({kv.key: kv.value for kv in st.values})
            if st.name != "vmpc_controller":
                continue
            v = {kv.key: kv.value for kv in st.values}
            if "build_time_s" in v:
                steps.append((ifc.stamp_to_seconds(m.header.stamp), float(v["build_time_s"]),
                              float(v["solve_time_s"]), int(v["iterations"]), v["status"]))

    def on_path(m: PathMsg):
        path_holder["path"] = m

    def on_profile(m: PointCloud2):
        path_holder["profile"] = m

    # deep reader queues: a burst of a fast lockstep run waits there while this process is busy
    deep = QoSProfile(depth=1000, reliability=ifc.QOS_DEFAULT.reliability)
    subs = [node.create_subscription(JointState, ifc.TOPIC_COMMAND, on_command, deep),
            node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, on_diag, deep),
            node.create_subscription(PathMsg, ifc.TOPIC_PATH, on_path, ifc.QOS_LATCHED),
            node.create_subscription(PointCloud2, ifc.TOPIC_PATH_PROFILE, on_profile,
                                     ifc.QOS_LATCHED)]
    graph.start()
    t0 = time.monotonic()
    while (time.monotonic() - t0 < CONNECT_TIMEOUT and graph.dead() is None
           and not all(sub.get_publisher_count() for sub in subs)):
        rclpy.spin_once(node, timeout_sec=0.05)
    node.create_subscription(Odometry, ifc.TOPIC_GROUND_TRUTH, on_truth, deep)
    outcome, ref = "timeout", None
    last_report = last_truth = t0
    last_check, s_hint = -math.inf, None
    n_truth = 0
    try:
        while time.monotonic() - t0 < timeout:
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() - last_check < CHECK_PERIOD:
                continue  # messages first: the checks below every CHECK_PERIOD
            last_check = time.monotonic()
            dead = graph.dead()
            if dead is not None:
                outcome = f"node_failure: {dead[0]} exited with code {dead[1]}"
                break
            if ref is None and "path" in path_holder:
                x, y = ifc.path_points_from_msg(path_holder["path"])
                ref = ReferencePath.from_points(x, y)
            if failures:
                outcome = f"plant_failure: {failures[0]}"
                break
            if truth and len(truth) == n_truth:
                if time.monotonic() - last_truth > STALL_TIMEOUT:
                    outcome = (f"stalled: no new ground truth for {STALL_TIMEOUT:g} s (see "
                               "logs/chassis_sim.log)")
                    break
            elif truth:
                n_truth, last_truth = len(truth), time.monotonic()
            if ref is not None and truth:
                err = tracking_error(ref, *truth[-1][1:4], *truth[-1][4:7], s_hint=s_hint,
                                     window=None if s_hint is None else 200.0)
                s_hint = err.s
                if time.monotonic() - last_report > 5.0:
                    last_report = time.monotonic()
                    print(f"{prog}: {truth[-1][0]:.1f} s simulated, {err.s:.0f} / "
                          f"{ref.length:.0f} m", flush=True)
                if err.s >= ref.length - END_MARGIN:
                    outcome = "completed"
                    break
                if abs(err.e_y) > 5.0:
                    outcome = "diverged"
                    break
    except KeyboardInterrupt:
        outcome = "interrupted"
    finally:
        graph.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    wall = time.monotonic() - t0
    if ref is None or len(truth) < 10:
        print(f"{prog}: error: no path or no ground truth recorded ({outcome}); logs in "
              f"{out / 'logs'}")
        return 1
    truth.sort(key=lambda row: row[0])
    if outcome == "completed":
        truth, commands, steps = cut_at_end(ref, truth, commands, steps)
    trace = build_trace(ref, truth, commands, steps, outcome)
    metrics = trace.metrics()
    controller = spec.schedule or "vmpc_controller"
    record = run_record(trace, spec.road, round(spec.speed * 3.6, 6), controller, wall)
    record["mode"] = sim_status.get("mode", "")
    record["step_timeouts"] = int(sim_status.get("step_timeouts", "0") or 0)
    record["command_latency_s"] = float(spec.command_latency)
    (out / "metrics.json").write_text(json.dumps([record], indent=2) + "\n")
    write_figures(trace, ref, out, f"{spec.road}_{spec.speed * 3.6:g}kmh",
                  f"graph demo: {spec.road}, {spec.speed * 3.6:g} km/h", controller)
    m = metrics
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
    return 0 if outcome == "completed" else 1
