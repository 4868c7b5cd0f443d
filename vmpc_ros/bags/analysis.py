"""Tracking metrics and figures of a recorded run (pure, no rclpy): the demo's and vmpc-analyze's.

`build_trace` turns time-stamped samples of a run into the `Trace` of the evaluation
(vmpc_ros/sim/closed_loop.py), from which `TrackingMetrics` (vmpc_ros/sim/metrics.py) and the
PNG figures (vmpc_ros/evaluation/plots.py) follow, exactly as for vmpc-eval's runs:
- the vehicle's poses and body velocities (simulator ground truth, else the localization's
  odometry): lateral and heading error against the reference path (eq. 3,
  `core.path.tracking_error`, each projection searched within 30 m of the previous one),
  sideslip beta = atan2(v_y, v_x), speed |v|;
- the commanded front wheel angle and the controller's build / solve times (from its
  diagnostics), held from one sample to the next (zero-order hold) at the poses' times.

`read_run` collects those samples from a bag (BagReader): /ground_truth where recorded, else
/odom; /path with /path_profile (the last pair with equal stamps; the reference is the path's
poses with the curvature from their geometry, as the demo does; the profile gives the speed);
/command; /diagnostics of vmpc_controller (steps) and chassis_sim (a plant failure). The
run analysed is the controlled one: the poses from the first to the last command (before the
controller starts or after it stops the vehicle is not its doing).
Outcome: "plant_failure: ..." when the simulator reported one, "diverged" when |e_y| exceeded
5 m, "completed" when the vehicle came within 3 m of the path's end, else "incomplete".
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vmpc_ros.bags import decode
from vmpc_ros.core.path import PathError, ReferencePath, tracking_error
from vmpc_ros.errors import VmpcError
from vmpc_ros.sim.closed_loop import Trace

REQUIRED = ("/path", "/path_profile", "/command")
TYPES = {"/ground_truth": "nav_msgs/msg/Odometry", "/odom": "nav_msgs/msg/Odometry",
         "/path": "nav_msgs/msg/Path", "/path_profile": "sensor_msgs/msg/PointCloud2",
         "/command": "sensor_msgs/msg/JointState",
         "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
END_MARGIN = 3.0        # m: within this of the path's end the run is completed
DIVERGENCE = 5.0        # m of |e_y|: diverged
SEARCH_WINDOW = 30.0    # m around the previous projection


class AnalysisError(VmpcError, ValueError):
    """A recording that cannot be analysed; one line naming the problem."""


def build_trace(ref: ReferencePath, truth, commands, steps, outcome: str) -> Trace:
    """truth: rows (t, x, y, yaw, v_x, v_y, yaw_rate); commands: rows (t, steer, speed);
    steps: rows (t, build_time, solve_time, iterations, status). Times in s."""
    gt = np.array(truth, dtype=float)
    gt = gt[np.argsort(gt[:, 0], kind="stable")]
    t = gt[:, 0]
    e_y, e_phi, s_hint = [], [], None
    for row in gt:
        err = tracking_error(ref, *row[1:4], *row[4:7], s_hint=s_hint,
                             window=None if s_hint is None else SEARCH_WINDOW)
        s_hint = err.s
        e_y.append(err.e_y)
        e_phi.append(err.e_phi)
    cmd = np.array(commands, dtype=float) if len(commands) else np.zeros((1, 3))
    steer = _hold(cmd[:, 0], cmd[:, 1], t)
    st = np.array([s[:4] for s in steps], dtype=float) if steps else np.zeros((1, 4))
    build, solve = _hold(st[:, 0], st[:, 1], t), _hold(st[:, 0], st[:, 2], t)
    return Trace(time=t - t[0], x=gt[:, 1], y=gt[:, 2], speed=np.hypot(gt[:, 4], gt[:, 5]),
                 lateral_error=np.array(e_y), heading_error=np.array(e_phi),
                 sideslip=np.arctan2(gt[:, 5], gt[:, 4]), steer=steer, steer_command=steer,
                 build_time=build, solve_time=solve,
                 iterations=_hold(st[:, 0], st[:, 3], t).astype(int),
                 statuses=tuple(s[4] for s in steps), completed=outcome == "completed",
                 outcome=outcome, rebuilds=0)


def _hold(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Zero-order hold of (t_src, values) at times t (the first value before the first sample)."""
    order = np.argsort(t_src, kind="stable")
    t_src, values = t_src[order], values[order]
    idx = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 1)
    return values[idx]


def run_outcome(ref: ReferencePath, truth, failure: str = "") -> str:
    """The outcome of a run from its poses (module docstring)."""
    if failure:
        return f"plant_failure: {failure}"
    s_hint, reached = None, False
    for row in sorted(truth, key=lambda r: r[0]):
        err = tracking_error(ref, *row[1:4], *row[4:7], s_hint=s_hint,
                             window=None if s_hint is None else SEARCH_WINDOW)
        s_hint = err.s
        if abs(err.e_y) > DIVERGENCE:
            return "diverged"
        reached = reached or err.s >= ref.length - END_MARGIN
    return "completed" if reached else "incomplete"


def run_record(trace: Trace, scenario: str, speed_kmh, controller: str, wall_s: float) -> dict:
    """One run of metrics.json, with vmpc-eval's keys."""
    return {"scenario": scenario, "speed_kmh": speed_kmh, "controller": controller,
            **trace.metrics().as_dict(), "outcome": trace.outcome,
            "simulated_s": float(trace.time[-1] - trace.time[0]) if len(trace.time) else 0.0,
            "wall_s": wall_s}


def write_figures(trace: Trace, ref: ReferencePath, directory: Path, stem: str, title: str,
                  label: str) -> list[Path]:
    from vmpc_ros.evaluation.plots import plot_set
    return plot_set([(label, trace)], ref, directory, stem, title)


@dataclass(frozen=True)
class Recording:
    reference: ReferencePath
    path_speed: np.ndarray     # m/s per path point (the profile)
    truth: np.ndarray          # (n, 7): t, x, y, yaw, v_x, v_y, yaw_rate
    source: str                # "/ground_truth" or "/odom"
    commands: np.ndarray       # (m, 3): t, steer, speed
    steps: list                # (t, build_time, solve_time, iterations, status)
    failure: str               # a plant failure the simulator reported, or ""
    duration: float            # s of log time covered by the bag


def read_run(reader) -> Recording:
    """The samples of a recorded run (module docstring); BagError / AnalysisError naming the
    problem."""
    reader.require(REQUIRED)
    source = "/ground_truth" if reader.topics.get("/ground_truth") and \
        reader.topics["/ground_truth"].count else "/odom"
    reader.require([source])
    topics = [source, *REQUIRED] + (["/diagnostics"] if "/diagnostics" in reader.topics else [])
    for t in topics:
        if reader.topics[t].msgtype != TYPES[t]:
            raise AnalysisError(f"{reader.path}: {t} has type {reader.topics[t].msgtype}, "
                                f"expected {TYPES[t]}")
    truth, commands, steps, failures = [], [], [], []
    paths, profiles = {}, {}
    for m in reader.messages(topics):
        msg = reader.deserialize(m)
        try:
            if m.topic == source:
                o = decode.odometry(msg)
                if o is not None:
                    truth.append((o.stamp, o.x, o.y, o.yaw, o.v_x, o.v_y, o.yaw_rate))
            elif m.topic == "/path":
                paths[decode.header_ns(msg)] = decode.path_points(msg)
            elif m.topic == "/path_profile":
                profiles[decode.header_ns(msg)] = decode.profile(msg)
            elif m.topic == "/command":
                c = decode.command(msg)
                commands.append((c.stamp_ns * 1e-9, c.steer, c.speed))
            else:
                for st in decode.diagnostics(msg):
                    if st.name.startswith("chassis_sim") and "plant failed" in st.message:
                        failures.append(st.message)
                    v = st.values
                    if st.name == "vmpc_controller" and "build_time_s" in v:
                        steps.append((st.stamp_ns * 1e-9, float(v["build_time_s"]),
                                      float(v["solve_time_s"]), int(v["iterations"]),
                                      v["status"]))
        except (decode.DecodeError, KeyError, ValueError) as exc:
            raise AnalysisError(f"{reader.path}: {m.topic} at log time {m.log_time} ns: "
                                f"{exc}") from None
    paired = [s for s in paths if s in profiles]
    if not paired:
        raise AnalysisError(f"{reader.path}: no /path with a /path_profile of the same stamp")
    stamp = max(paired)
    x, y = paths[stamp]
    try:
        ref = ReferencePath.from_points(x, y)
    except PathError as exc:
        raise AnalysisError(f"{reader.path}: /path unusable: {exc}") from None
    if len(truth) < 2:
        raise AnalysisError(f"{reader.path}: {len(truth)} usable messages on {source}; at "
                            "least 2 needed")
    if not commands:
        raise AnalysisError(f"{reader.path}: no usable /command message")
    return Recording(ref, np.asarray(profiles[stamp]["speed"], float), np.array(truth), source,
                     np.array(commands), steps, failures[0] if failures else "",
                     (reader.end_time - reader.start_time) * 1e-9)


def analyze(reader, scenario: str, controller: str = "vmpc_controller"):
    """-> (Recording, Trace, metrics.json record) of a bag."""
    rec = read_run(reader)
    t_cmd = rec.commands[:, 0]
    inside = (rec.truth[:, 0] >= t_cmd.min()) & (rec.truth[:, 0] <= t_cmd.max())
    if np.count_nonzero(inside) < 2:
        raise AnalysisError(f"{reader.path}: fewer than 2 {rec.source} messages between the "
                            "first and the last /command")
    rec = dataclasses.replace(rec, truth=rec.truth[inside])
    try:
        outcome = run_outcome(rec.reference, rec.truth, rec.failure)
        trace = build_trace(rec.reference, rec.truth, rec.commands, rec.steps, outcome)
    except ValueError as exc:
        raise AnalysisError(f"{reader.path}: tracking error not computable: {exc}") from None
    top = float(np.max(rec.path_speed)) if rec.path_speed.size else float("nan")
    record = run_record(trace, scenario, round(top * 3.6, 6), controller, rec.duration)
    return rec, trace, record
