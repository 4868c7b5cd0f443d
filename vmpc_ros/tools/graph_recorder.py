"""Record a running graph's ground truth, commands and diagnostics; compute the run's metrics.

Used by vmpc-demo. The recorder is an rclpy node in this process; times are the messages'
stamps (sim time when the graph runs on /clock). The trace, metrics.json record and figures
are vmpc_ros.bags.analysis's, the same as vmpc-analyze computes from a bag.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from vmpc_ros.bags.analysis import build_trace, run_record, write_figures
from vmpc_ros.core.path import ReferencePath, tracking_error


def record_run(prog: str, spec, out: Path, timeout: float, graph_class) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry, Path as PathMsg
    from sensor_msgs.msg import JointState, PointCloud2

    from vmpc_ros.ros import interfaces as ifc

    out.mkdir(parents=True, exist_ok=True)
    graph = graph_class(spec, log_dir=out / "logs")
    truth, commands, steps, failures = [], [], [], []
    path_holder: dict = {}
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
            if st.name.startswith("chassis_sim") and "plant failed" in st.message:
                failures.append(st.message)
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

    node.create_subscription(Odometry, ifc.TOPIC_GROUND_TRUTH, on_truth, ifc.QOS_DEFAULT)
    node.create_subscription(JointState, ifc.TOPIC_COMMAND, on_command, ifc.QOS_DEFAULT)
    node.create_subscription(DiagnosticArray, ifc.TOPIC_DIAGNOSTICS, on_diag, ifc.QOS_DEFAULT)
    node.create_subscription(PathMsg, ifc.TOPIC_PATH, on_path, ifc.QOS_LATCHED)
    node.create_subscription(PointCloud2, ifc.TOPIC_PATH_PROFILE, on_profile, ifc.QOS_LATCHED)

    graph.start()
    t0 = time.monotonic()
    outcome, ref = "timeout", None
    last_report = last_truth = t0
    n_truth = 0
    try:
        while time.monotonic() - t0 < timeout:
            rclpy.spin_once(node, timeout_sec=0.05)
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
                if time.monotonic() - last_truth > 5.0:
                    outcome = "stalled: no new ground truth for 5 s (see logs/chassis_sim.log)"
                    break
            elif truth:
                n_truth, last_truth = len(truth), time.monotonic()
            if ref is not None and truth:
                err = tracking_error(ref, *truth[-1][1:4], *truth[-1][4:7])
                if time.monotonic() - last_report > 5.0:
                    last_report = time.monotonic()
                    print(f"{prog}: {truth[-1][0]:.1f} s simulated, {err.s:.0f} / "
                          f"{ref.length:.0f} m", flush=True)
                if err.s >= ref.length - 3.0:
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
    trace = build_trace(ref, truth, commands, steps, outcome)
    metrics = trace.metrics()
    controller = spec.schedule or "vmpc_controller"
    record = run_record(trace, spec.road, round(spec.speed * 3.6, 6), controller, wall)
    (out / "metrics.json").write_text(json.dumps([record], indent=2) + "\n")
    write_figures(trace, ref, out, f"{spec.road}_{spec.speed * 3.6:g}kmh",
                  f"graph demo: {spec.road}, {spec.speed * 3.6:g} km/h", controller)
    m = metrics
    print(f"{prog}: {outcome}: {record['simulated_s']:.1f} s simulated in {wall:.1f} s wall "
          f"({record['simulated_s'] / wall:.1f}x real time)")
    print(f"{prog}: max|e_y| {m.max_abs_lateral_error_m:.4f} m, rms e_y {m.rms_lateral_error_m:.4f} m, "
          f"max|e_phi| {m.max_abs_heading_error_rad:.4f} rad, max|beta| {m.max_abs_sideslip_rad:.4f} rad, "
          f"steer {m.steer_min_rad:.4f}..{m.steer_max_rad:.4f} rad, "
          f"rms steer rate {m.rms_steer_rate_rad_s:.4f} rad/s, "
          f"step mean {1e3 * m.solve_time_mean_s:.3f} ms, p99 {1e3 * m.solve_time_p99_s:.3f} ms")
    print(f"{prog}: wrote {out / 'metrics.json'} and 6 figures")
    return 0 if outcome == "completed" else 1
