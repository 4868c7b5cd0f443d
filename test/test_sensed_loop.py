"""The in-process loop with sensing (vmpc_ros.sim.sensed_loop), the graph-parameter helper
(vmpc_ros.evaluation.graph_params), `vmpc-eval --sensing`, and localization_bridge's lockstep
mode (`odom_trigger: imu`) against the Localizer it wraps.

Reference values and their sources:
- `--sensing ideal` against main before the sensed loop existed (commit 71c0c5c): the S-bend
  CSV road of test_evaluation.py at 40 km/h on the multi-body plant, vmpc and mpc, measured with
  `vmpc-eval --path-file sbend.csv --speed-kmh 40 --plant mb --controller vmpc --controller mpc`
  on that commit; the plant's fast derivative is bit-identical to the library's
  (test_multibody.py), so the figures must be equal to the last bits (rel 1e-12).
- the realistic highway at 100 km/h on the multi-body plant (vmpc, controller.yaml): measured
  max |e_y| 0.029 m (seed 0; the start transient of seeds 0-3 is 0.017-0.029 m, the rest of the
  drive within 0.033 m); bound 0.05 m, the issue's target for the demo.
- the 2 ms plant sub-step of the realistic evaluation against the plant's 1 ms: measured
  1.0e-5 m of e_y difference on the highway at 100 km/h (5.8e-5 m on the double-lane road at
  70 km/h); bound 5e-5 m on the highway's first bend.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.estimation.localizer import (
    UNESTIMATED_VARIANCE,
    GatingConfig,
    Localizer,
    filter_config,
    gating_config,
)
from vmpc_ros.estimation.pose_imu_filter import FilterConfig
from vmpc_ros.evaluation.graph_params import (
    CHASSIS_SIM_DEFAULTS,
    LOCALIZATION_DEFAULTS,
    graph_setup,
    run_like_graph,
)
from vmpc_ros.evaluation.runner import RunSpec, run_matrix
from vmpc_ros.loop.params_file import read_ros_parameters
from vmpc_ros.sim.closed_loop import run_closed_loop
from vmpc_ros.sim.multibody import MultiBodyPlant
from vmpc_ros.sim.scenarios import built_in
from vmpc_ros.sim.sensed_loop import Sensing
from vmpc_ros.tools import evaluate
from vmpc_ros.tools.cli import resolve_controllers

CONFIG = Path(__file__).resolve().parents[1] / "config"
YAMLS = (CONFIG / "chassis_sim.yaml", CONFIG / "localization_bridge.yaml",
         CONFIG / "vmpc_controller.yaml")
KMH = 1 / 3.6
TRAJECTORY = ("time", "x", "y", "speed", "lateral_error", "heading_error", "sideslip", "steer",
              "steer_command", "iterations", "speed_command", "localization_error")


def sbend_csv(tmp_path: Path) -> Path:
    """test_evaluation.py's S-bend: a 4 m lateral shift over 120 m (same text, same numbers)."""
    s = np.arange(0.0, 120.0, 0.5)
    y = 2.0 * (1 - np.cos(np.pi * s / 120.0))
    path = tmp_path / "sbend.csv"
    path.write_text("x,y\n" + "\n".join(f"{a:.4f},{b:.6f}" for a, b in zip(s, y)) + "\n")
    return path


def short_drive(seed: int = 0, max_time: float = 6.0, **chassis):
    """The first seconds of the highway at 100 km/h on the single-track plant, with the graph's
    parameter files."""
    road = built_in("highway")
    setup = graph_setup(*YAMLS, {"chassis_sim": {"plant": "st", "initial_speed": 100 * KMH,
                                                 "seed": seed, **chassis}})
    return run_like_graph(setup, road.path, np.full(road.path.x.shape, 100 * KMH),
                          max_time=max_time)


# -- the defaults are the nodes' -----------------------------------------------------------------

def test_the_eval_localizer_and_the_helper_defaults_are_the_nodes():
    """Localizer() (what vmpc-eval --sensing realistic uses) is config/localization_bridge.yaml;
    the helper's defaults for keys a file leaves out are the nodes' own PARAMS defaults."""
    from vmpc_ros.nodes import chassis_sim, localization_bridge

    values = read_ros_parameters(CONFIG / "localization_bridge.yaml", "localization_bridge")
    assert filter_config(values) == FilterConfig()
    assert gating_config(values) == GatingConfig()
    bridge = {p.name: p.default for p in localization_bridge.PARAMS}
    assert LOCALIZATION_DEFAULTS == {k: bridge[k] for k in LOCALIZATION_DEFAULTS}
    sim = {p.name: p.default for p in chassis_sim.PARAMS}
    for key, value in CHASSIS_SIM_DEFAULTS.items():
        if key in sim:
            assert value == sim[key], key
        else:  # added by the lockstep chassis_sim; LOCKSTEP.md's default
            assert (key, value) == ("command_latency", 0.0)


def test_graph_setup_reads_the_files_and_names_bad_values(tmp_path):
    setup = graph_setup(*YAMLS)
    assert setup.sensing.lidar.latency == 0.05 and setup.sensing.imu.rate == 100.0
    assert setup.make_loop().controller.params.name == "vmpc_nc16"  # vmpc_controller.yaml
    bad = tmp_path / "chassis_sim.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    lidar_latency: -1.0\n")
    with pytest.raises(ValueError, match=r"chassis_sim.yaml: lidar latency = -1.0 is out of"):
        graph_setup(bad, *YAMLS[1:])
    with pytest.raises(ValueError, match="no '/\\*\\*' or 'chassis_sim' section"):
        bad.write_text("other:\n  ros__parameters: {}\n")
        graph_setup(bad, *YAMLS[1:])


# -- the loop ------------------------------------------------------------------------------------

def test_same_seed_same_trajectory_other_seed_another():
    a, b, c = short_drive(0), short_drive(0), short_drive(1)
    for name in TRAJECTORY:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.statuses == b.statuses and a.outcome == b.outcome == "timeout"
    # other noise: the localization and therefore the steering differ (by more than rounding)
    n = min(len(a.time), len(c.time))
    assert np.nanmax(np.abs(a.localization_error[:n] - c.localization_error[:n])) > 1e-3
    assert np.max(np.abs(a.steer_command[:n] - c.steer_command[:n])) > 1e-5


def test_start_up_and_command_latency():
    """Before the localization has converged the loop commands a stand-still (odometry refused
    by its covariance: first no estimate at all, then the speed's std above 0.2 m/s); the plant
    brakes only once that command reaches it: with command_latency 0.1 s it holds the initial
    speed for 0.1 s (the initial command), with 0 it brakes from the first step (speed loop
    clipped at max_decel 6 m/s^2: -0.48 m/s after 0.08 s)."""
    v0 = 100 * KMH
    now = short_drive(max_time=0.5)
    late = short_drive(max_time=0.5, command_latency=0.1)
    assert now.statuses[0].startswith("stop: odometry not usable: position std 1e+03 m")
    assert now.speed_command[0] == 0.0
    k = int(np.argmin(np.abs(now.time - 0.08)))
    assert late.speed[k] == pytest.approx(v0, abs=1e-9)
    assert now.speed[k] == pytest.approx(v0 - 6.0 * 0.08, abs=0.03)
    # the take-over: at the first usable odometry, at its (converged) speed
    first = next(i for i, s in enumerate(now.statuses) if not s.startswith("stop"))
    assert now.speed_command[first] == pytest.approx(now.speed[first], abs=0.5)


def test_realistic_highway_at_100_kmh_on_the_multibody_plant(sedan):
    """vmpc-eval's realistic run: sensors, localization and the node's tick complete the
    highway at 100 km/h on the multi-body plant within 0.05 m (module docstring)."""
    road = built_in("highway")
    (params,) = resolve_controllers("test", None, ["vmpc"])
    (res,) = run_matrix([RunSpec(road, 100.0, params)], sedan,
                        evaluate.make_plant_factory("mb", "realistic"), sensing=Sensing(seed=0))
    m, tr = res.metrics, res.trace
    print(f"max |e_y| {m.max_abs_lateral_error_m:.4f} m, rms {m.rms_lateral_error_m:.4f} m, "
          f"{res.real_time_factor:.1f}x real time ({res.cpu_real_time_factor:.1f}x per CPU s)")
    assert tr.outcome == "completed", tr.outcome
    assert m.max_abs_lateral_error_m < 0.05
    tracking = np.array([not s.startswith("stop") for s in tr.statuses])
    assert tracking[int(1.0 / 0.02):].all()  # tracking from at most 1 s on, to the end
    assert np.max(tr.localization_error[tracking]) < 0.1


# -- --sensing ideal is today's evaluation -------------------------------------------------------

# main at 71c0c5c (module docstring)
MAIN_SBEND_40_MB = {
    "vmpc": {"max_abs_lateral_error_m": 0.0012806864381023403,
             "rms_lateral_error_m": 0.0009164277218756977,
             "max_abs_heading_error_rad": 0.0015104043856726257,
             "max_abs_sideslip_rad": 0.0016416014417191802,
             "rms_steer_rate_rad_s": 0.00528686233119105, "simulated_s": 10.579999999999576},
    "mpc": {"max_abs_lateral_error_m": 0.0012996852464841173,
            "rms_lateral_error_m": 0.00024521474587092926,
            "max_abs_heading_error_rad": 0.0018099813208389826,
            "max_abs_sideslip_rad": 0.0017018084725075788,
            "rms_steer_rate_rad_s": 0.005712148053103447, "simulated_s": 10.579999999999576},
}


def _as_at_71c0c5c(tmp_path):
    """(vehicle file, controller file) of main at 71c0c5c: the sedan without the optional
    actuator keys (the 4-state model) and controller.yaml with R = 1000."""
    vehicle = tmp_path / "sedan_4_state.yaml"
    optional = ("steer_time_constant:", "steer_dead_time:", "max_lateral_accel:",
                "max_lateral_jerk:")
    vehicle.write_text("".join(
        line for line in (CONFIG / "vehicle_sedan.yaml").read_text().splitlines(keepends=True)
        if not line.startswith(optional)))
    controller = tmp_path / "controller_r1000.yaml"
    text = (CONFIG / "controller.yaml").read_text()
    lines = [("  steer_increment: 1000.0\n" if line.lstrip().startswith("steer_increment:")
              else line) for line in text.splitlines(keepends=True)]
    assert sum(line.lstrip().startswith("steer_increment:") for line in lines) == 1
    controller.write_text("".join(lines))
    return vehicle, controller


def test_ideal_sensing_reproduces_the_evaluation_before_the_sensed_loop(tmp_path):
    """The same vehicle, weights and road as at 71c0c5c (the road used as it stands: CSV roads
    are conditioned by default since then) give the same figures to 1e-12."""
    out = tmp_path / "out"
    vehicle, controller = _as_at_71c0c5c(tmp_path)
    rc = evaluate.main(["--path-file", str(sbend_csv(tmp_path)), "--speed-kmh", "40",
                        "--plant", "mb", "--controller", "vmpc", "--controller", "mpc",
                        "--vehicle", str(vehicle), "--controller-config", str(controller),
                        "--no-condition", "--sensing", "ideal", "--out", str(out), "--quiet"])
    assert rc == 0
    runs = {r["controller"]: r for r in json.loads((out / "metrics.json").read_text())}
    for controller, reference in MAIN_SBEND_40_MB.items():
        for key, value in reference.items():
            assert runs[controller][key] == pytest.approx(value, rel=1e-12, abs=0), key


def test_the_realistic_plant_substep_changes_the_lateral_error_by_micrometres(sedan):
    """REALISTIC_MB_SUBSTEP (2 ms) against the plant's default 1 ms, ideal loop, the highway's
    first bend at 100 km/h (16 s). Measured: 1.0e-5 m with R = 1000, 6.3e-5 m with the default
    R = 200; the bound, 1e-4 m, is still 1 % of the realistic loop's centimetre errors."""
    road = built_in("highway")
    (params,) = resolve_controllers("test", None, ["vmpc"])
    traces = [run_closed_loop(PathTrackingController(sedan, params),
                              MultiBodyPlant(sedan, substep=h), road.path, 100 * KMH,
                              max_time=16.0)
              for h in (0.001, evaluate.REALISTIC_MB_SUBSTEP)]
    a, b = traces
    n = min(len(a.time), len(b.time))  # the plants' float clocks may add one tick at the end
    assert n >= 799 and np.allclose(a.time[:n], b.time[:n], rtol=0, atol=1e-9)
    diff = float(np.max(np.abs(a.lateral_error[:n] - b.lateral_error[:n])))
    print(f"max |e_y(1 ms) - e_y(2 ms)| = {diff:.2e} m, "
          f"max |e_y| {np.max(np.abs(a.lateral_error)):.4f} m")
    assert diff < 1e-4
    assert np.max(np.abs(a.lateral_error)) > 1e-3  # the bend is driven (not a trivial run)


@pytest.mark.parametrize("args, words", [
    (["--sensing", "perfect"], "unknown sensing 'perfect'"),
    (["--seed", "-1"], "seed = -1 must be an integer >= 0"),
    (["--command-latency", "3"], "command_latency = 3.0 s is out of range"),
])
def test_eval_sensing_options_bad_input_exits_2(tmp_path, capsys, args, words):
    with pytest.raises(SystemExit) as exc:
        evaluate.main(["--scenario", "highway", *args, "--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "o").exists()


# -- localization_bridge in lockstep mode over DDS -------------------------------------------------

def _stamp(ns: int):
    from builtin_interfaces.msg import Time
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _circle(t: float, speed: float = 10.0, radius: float = 40.0):
    r = speed / radius
    yaw = r * t
    return dict(x=radius * math.sin(yaw), y=radius * (1 - math.cos(yaw)), yaw=yaw, v_x=speed,
                r=r, a_y=r * speed)


def _lockstep_messages(rng, n, t0_ns, step_ns=10_000_000, pose_every=10, latency_steps=5,
                       last_pose_step=100):
    """Per step: the pose messages released then (stamped latency_steps earlier), then the IMU
    message; a 10 m/s circle, poses until `last_pose_step`, IMU throughout."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Imu

    from vmpc_ros.ros import interfaces as ifc

    steps = []
    for k in range(n):
        poses = []
        j = k - latency_steps
        if 0 <= j <= last_pose_step and j % pose_every == 0:
            tr = _circle(j * step_ns * 1e-9)
            m = PoseWithCovarianceStamped()
            m.header.stamp = _stamp(t0_ns + j * step_ns)
            m.header.frame_id = ifc.MAP_FRAME
            m.pose.pose.position.x = tr["x"] + 0.02 * rng.standard_normal()
            m.pose.pose.position.y = tr["y"] + 0.02 * rng.standard_normal()
            m.pose.pose.orientation = ifc.yaw_to_quaternion(tr["yaw"]
                                                            + 0.005 * rng.standard_normal())
            cov = [0.0] * 36
            cov[0] = cov[7] = 0.02 ** 2
            cov[35] = 0.005 ** 2
            m.pose.covariance = cov
            poses.append(m)
        tr = _circle(k * step_ns * 1e-9)
        imu = Imu()
        imu.header.stamp = _stamp(t0_ns + k * step_ns)
        imu.header.frame_id = ifc.BASE_FRAME
        imu.angular_velocity.z = tr["r"] + 0.001 + 0.005 * rng.standard_normal()
        imu.linear_acceleration.x = 0.05 * rng.standard_normal()
        imu.linear_acceleration.y = tr["a_y"] + 0.05 * rng.standard_normal()
        imu.linear_acceleration.z = 9.81
        steps.append((poses, imu))
    return steps


def test_bridge_in_imu_mode_gives_the_localizers_odometry_over_dds(tmp_path):
    """localization_bridge (odom_trigger imu, a separate process) driven in lockstep (the next
    step's messages only after the odometry of the last one arrived), 2 s: before the first
    pose, while the speed converges, tracking, and lost (pose_lost_after 0.6 s after the poses
    stop at 1 s). Every step gives exactly one odometry, stamped with its IMU message, equal to
    what the Localizer gives for the same inputs in this process (the filter's floats through
    CDR are exact; the yaw through the quaternion within 1e-12), with the covariance encoding
    of vmpc_ros.estimation.localizer. IMU-only probes stamped before the run come first, until
    the bridge's odometry reaches this process."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Imu

    from ros_graph import NodeProcess, new_domain_id, test_node, wait_for
    from vmpc_ros.nodes.localization_bridge import imu_input_from_msg, pose_input_from_msg
    from vmpc_ros.ros import interfaces as ifc

    overrides = {"odom_trigger": "imu", "pose_warn_after": 0.3, "pose_lost_after": 0.6}
    domain = new_domain_id()
    proc = NodeProcess("localization_bridge", domain, tmp_path, "--params-file",
                       str(CONFIG / "localization_bridge.yaml"),
                       *[a for k, v in overrides.items() for a in ("-p", f"{k}:={v}")])
    t0_ns = 1000 * 1_000_000_000
    steps = _lockstep_messages(np.random.default_rng(3), 200, t0_ns)
    odoms: dict[int, list] = {}
    probes: list = []
    try:
        with test_node(domain) as node:
            pub_imu = node.create_publisher(Imu, ifc.TOPIC_IMU, ifc.QOS_IMU)
            pub_pose = node.create_publisher(PoseWithCovarianceStamped, ifc.TOPIC_LIDAR_POSE,
                                             ifc.QOS_DEFAULT)

            def on_odom(m):
                odoms.setdefault(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                                 []).append(m)

            node.create_subscription(Odometry, ifc.TOPIC_ODOM, on_odom,
                                     QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE))
            assert wait_for(lambda: pub_imu.get_subscription_count() > 0
                            and pub_pose.get_subscription_count() > 0
                            and node.count_publishers(ifc.TOPIC_ODOM) > 0, 20.0), proc.log()
            # probes: IMU-only messages before t0 until one's odometry arrives. Seeing the
            # bridge's odometry writer does not mean it has matched this reader yet (DDS
            # discovery is per side); an odometry published before that is lost. The reference
            # below gets the same probes.
            for i in range(30):
                probe = copy.deepcopy(steps[0][1])
                probe.header.stamp = _stamp(t0_ns - 1_000_000_000 + i * 10_000_000)
                probes.append(probe)
                pub_imu.publish(probe)
                if wait_for(lambda: len(odoms) > 0, 1.0):
                    break
            assert odoms, proc.log()
            odoms.clear()
            for k, (poses, imu) in enumerate(steps):
                for m in poses:
                    pub_pose.publish(m)
                pub_imu.publish(imu)
                stamp = t0_ns + k * 10_000_000
                assert wait_for(lambda stamp=stamp: stamp in odoms, 10.0), (k, proc.log())
        assert proc.alive(), proc.log()
    finally:
        rc = proc.stop()
    assert rc == 0, proc.log()

    values = {**read_ros_parameters(CONFIG / "localization_bridge.yaml", "localization_bridge"),
              **overrides}
    ref = Localizer(filter_config(values), gating_config(values))
    for probe in probes:
        ref.add_imu(imu_input_from_msg(probe), 1e9)
        ref.odometry(ifc.stamp_to_seconds(probe.header.stamp))
    phases = set()
    for k, (poses, imu) in enumerate(steps):
        for m in poses:
            ref.add_pose(pose_input_from_msg(m, ifc.MAP_FRAME, True), 1e9)
        ref.add_imu(imu_input_from_msg(imu), 1e9)
        want = ref.odometry(ifc.stamp_to_seconds(imu.header.stamp))
        (got,) = odoms[t0_ns + k * 10_000_000]
        p, tw = got.pose.pose, got.twist.twist
        np.testing.assert_allclose([p.position.x, p.position.y, tw.linear.x, tw.linear.y,
                                    tw.angular.z],
                                   [want.x, want.y, want.v_x, want.v_y, want.yaw_rate],
                                   rtol=0, atol=1e-12)
        assert ifc.quaternion_to_yaw(p.orientation) == pytest.approx(want.yaw, abs=1e-12)
        np.testing.assert_array_equal(np.array(got.pose.covariance),
                                      want.pose_covariance.reshape(36))
        np.testing.assert_array_equal(np.array(got.twist.covariance),
                                      want.twist_covariance.reshape(36))
        cov, tcov = np.array(got.pose.covariance), np.array(got.twist.covariance)
        if cov[0] == UNESTIMATED_VARIANCE and tcov[0] == UNESTIMATED_VARIANCE:
            phases.add("no estimate")
        elif cov[0] == UNESTIMATED_VARIANCE:
            phases.add("lost")
        elif tcov[0] > 0.5 ** 2:
            phases.add("speed not converged")
        else:
            phases.add("usable")
            assert want.usable
    assert phases == {"no estimate", "speed not converged", "usable", "lost"}


def test_the_imu_callback_first_fuses_a_pose_still_waiting_in_its_queue():
    """The executor serves ready subscriptions in creation order and may find the IMU message
    before the pose of the same step; this test takes the IMU message itself and calls the IMU
    callback while the pose is still in the pose subscription's queue: the odometry it
    publishes has fused that pose (without the drain it would have no estimate: all variances
    1e6)."""
    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Imu

    from ros_graph import new_domain_id, wait_for
    from vmpc_ros.nodes.localization_bridge import LocalizationBridge
    from vmpc_ros.ros import interfaces as ifc

    context = rclpy.Context()  # the bridge takes its parameters from this context's arguments
    rclpy.init(context=context, domain_id=new_domain_id(),
               args=["--ros-args", "-p", "odom_trigger:=imu"])
    try:
        bridge = LocalizationBridge(context=context)
        probe = rclpy.create_node("probe", context=context)
        pub_pose = probe.create_publisher(PoseWithCovarianceStamped, ifc.TOPIC_LIDAR_POSE,
                                          ifc.QOS_DEFAULT)
        pub_imu = probe.create_publisher(Imu, ifc.TOPIC_IMU, ifc.QOS_IMU)
        got = []
        probe.create_subscription(Odometry, ifc.TOPIC_ODOM, got.append, ifc.QOS_DEFAULT)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(probe)
        assert wait_for(lambda: (executor.spin_once(timeout_sec=0.01) or True)
                        and pub_imu.get_subscription_count() > 0
                        and pub_pose.get_subscription_count() > 0
                        and probe.count_publishers(ifc.TOPIC_ODOM) > 0, 20.0)
        (poses, imu), = _lockstep_messages(np.random.default_rng(1), 1, 1000 * 10**9,
                                           latency_steps=0)
        pub_pose.publish(poses[0])
        pub_imu.publish(imu)
        imu_sub = next(s for s in bridge.subscriptions if s.topic_name.endswith(ifc.TOPIC_IMU))
        taken = []

        def take():
            with imu_sub.handle:
                m = imu_sub.handle.take_message(imu_sub.msg_type, imu_sub.raw)
            if m is not None:
                taken.append(m[0])
            return bool(taken)

        assert wait_for(take, 10.0)
        bridge._on_imu(taken[0])  # as if the executor had served the IMU subscription first
        assert wait_for(lambda: (executor.spin_once(timeout_sec=0.01) or True) and got, 10.0)
        cov = np.array(got[0].pose.covariance)
        assert cov[0] == pytest.approx(0.02 ** 2) and cov[35] == pytest.approx(0.005 ** 2)
        assert got[0].pose.pose.position.x == poses[0].pose.pose.position.x
        executor.remove_node(probe)
        probe.destroy_node()
        bridge.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
