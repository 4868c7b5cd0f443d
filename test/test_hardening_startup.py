"""Start-up errors of the nodes (issue 13, item 4): one line on stderr naming the file, the key
and the value, exit code 1, no traceback; an unknown key in a --params-file is warned about
with the file and the key. The nodes run as their installed executables in real processes.
Reference values: the ranges of vmpc_ros.core.params (mass in (1, 1e5] kg, a segment's count
in [1, 1000]) and of the nodes' parameters (max_decel [0.05, 10] m/s^2, min_points >= 3)."""

from __future__ import annotations

import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import rclpy

from ros_graph import BIN, graph_env, new_domain_id, wait_for
from vmpc_ros.nodes import localization_bridge, path_server, vmpc_controller
from vmpc_ros.ros.parameters import Override, ParamsFileError, applies_to, parameter_overrides

CONFIG = Path(__file__).resolve().parents[1] / "config"


def start_up(executable: str, *ros_args: str, timeout: float = 60.0):
    """Run a node that must fail at start-up: (exit code, stderr lines that are not empty)."""
    proc = subprocess.run([str(BIN / executable), "--ros-args", *ros_args],
                          env=graph_env(new_domain_id()), capture_output=True, text=True,
                          timeout=timeout, stdin=subprocess.DEVNULL)
    return proc.returncode, [line for line in proc.stderr.splitlines() if line.strip()]


def start_up_in_process(main, *ros_args: str, capfd):
    """The same through the node's main() in this process (no interpreter start-up to pay;
    an uncaught exception fails the test): (exit code, stderr lines that are not empty)."""
    capfd.readouterr()
    # a node that does start would spin until the test's timeout: shut its context down after
    # 30 s instead (main() then returns 0 and the test fails on the exit code)
    guard = threading.Timer(30.0, rclpy.try_shutdown)
    guard.start()
    try:
        code = main(["node", "--ros-args", *ros_args])
    finally:
        guard.cancel()
    return code, [line for line in capfd.readouterr().err.splitlines() if line.strip()]


def write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("startup")
    vehicle = (CONFIG / "vehicle_sedan.yaml").read_text()
    controller = (CONFIG / "controller.yaml").read_text()
    vmpc = ("  vmpc:\n    - {count: 12, dt: 0.02, hold: zoh}\n"
            "    - {count: 13, dt: 0.10, hold: foh}\n")
    assert vmpc in controller and "\nmass: 1903.0" in vehicle
    return {
        "zero_mass": write(d / "zero_mass.yaml", vehicle.replace("\nmass: 1903.0", "\nmass: 0")),
        "empty_schedule": write(d / "empty.yaml", controller.replace(vmpc, "  vmpc: []\n")),
        "zero_step": write(d / "zero_step.yaml", controller.replace(
            "{count: 12, dt: 0.02, hold: zoh}", "{count: 0, dt: 0.02, hold: zoh}", 1)),
        "malformed": write(d / "malformed.yaml", "weights: {lateral_error: 1\n  x: [\n"),
        "missing": str(d / "missing.yaml"),
        "out_of_range": write(d / "params.yaml",
                              "/**:\n  ros__parameters:\n    max_decel: 200.0\n"),
        "typo": write(d / "typo.yaml", "/**:\n  ros__parameters:\n    max_decel: 2.0\n"
                                       "    max_decell: 2.0\n"),
    }


@pytest.mark.parametrize("case, parameter, expected", [
    ("zero_mass", "vehicle_file", "{f}: mass = 0 is out of range (1, 100000] kg"),
    ("empty_schedule", "controller_file",
     "{f}: schedules.vmpc: a schedule must be a non-empty list of {{count, dt, hold}} segments, "
     "got []"),
    ("zero_step", "controller_file",
     "{f}: schedules.vmpc[0]: count = 0 is out of range [1, 1000] steps"),
    ("malformed", "controller_file",
     "{f}: not valid YAML at line 2, column 4 (expected ',' or '}}', but got ':')"),
    ("missing", "vehicle_file", "{f}: cannot read (No such file or directory)"),
])
def test_vmpc_controller_ends_a_bad_config_file_with_one_line(files, case, parameter, expected,
                                                             capfd):
    code, lines = start_up_in_process(vmpc_controller.main, "-p", f"{parameter}:={files[case]}",
                                      capfd=capfd)
    assert code == 1 and lines == ["vmpc_controller: " + expected.format(f=files[case])]


def test_vmpc_controller_without_daqp_refuses_qp_solver_daqp_naming_the_fix(capfd,
                                                                          monkeypatch):
    # daqp is pip-only (no rosdep key): a chassis install without it must say what to do
    monkeypatch.setitem(sys.modules, "daqp", None)  # `import daqp` raises ImportError
    code, lines = start_up_in_process(vmpc_controller.main, "-p", "qp_solver:=daqp",
                                      capfd=capfd)
    assert code == 1 and len(lines) == 1, lines
    assert lines[0].startswith("vmpc_controller: qp_solver daqp needs the Python package daqp (")
    assert lines[0].endswith("): pip install daqp==0.11.0 (README \"Deployment\"), or "
                             "qp_solver osqp")


def test_a_real_process_prints_that_line_and_nothing_else(files):
    for executable in ("vmpc_controller", "chassis_sim"):
        code, lines = start_up(executable, "-p", f"vehicle_file:={files['zero_mass']}")
        assert code == 1
        assert lines[-1] == (f"{executable}: {files['zero_mass']}: mass = 0 is out of range "
                             "(1, 100000] kg")
        # chassis_sim logs the reason once more (FATAL) before it
        assert len(lines) == (1 if executable == "vmpc_controller" else 2), lines
    code, lines = start_up("vmpc_controller", "--params-file", files["out_of_range"])
    assert code == 1 and lines == [f"vmpc_controller: {files['out_of_range']}: max_decel = "
                                   "200.0 is out of range [0.05, 10] m/s^2"]


@pytest.mark.parametrize("executable, args, expected", [
    ("vmpc_controller", ("--params-file", "{out_of_range}"),
     "vmpc_controller: {out_of_range}: max_decel = 200.0 is out of range [0.05, 10] m/s^2"),
    ("vmpc_controller", ("--params-file", "{out_of_range}", "-p", "max_decel:=0.01"),
     "vmpc_controller: -p: max_decel = 0.01 is out of range [0.05, 10] m/s^2"),
    ("vmpc_controller", ("--params-file", "{malformed}"),
     "vmpc_controller: {malformed}: the params file is not valid YAML at line 2, column 4 "
     "(expected ',' or '}}', but got ':')"),
    ("vmpc_controller", ("--params-file", "{missing}"),
     "vmpc_controller: {missing}: cannot read the params file (No such file or directory)"),
    ("vmpc_controller", ("-p", "max_decel:=abc"),
     "vmpc_controller: -p: max_decel = 'abc' is not a number"),
    ("path_server", ("-p", "min_points:=1"),
     "path_server: -p: min_points = 1 is out of range [3, 1e+07] points"),
    ("localization_bridge", ("-p", "map_frame:=3"),
     "localization_bridge: -p: map_frame = 3 is not of the parameter's type (str)"),
])
def test_a_refused_parameter_or_params_file_is_one_line(files, executable, args, expected,
                                                        capfd):
    main = {"vmpc_controller": vmpc_controller.main, "path_server": path_server.main,
            "localization_bridge": localization_bridge.main}[executable]
    code, lines = start_up_in_process(main, *(a.format(**files) for a in args), capfd=capfd)
    assert code == 1 and lines == [expected.format(**files)]


def test_an_unknown_key_in_a_params_file_is_warned_with_the_file_and_key(files):
    proc = subprocess.Popen([str(BIN / "vmpc_controller"), "--ros-args", "--params-file",
                             files["typo"]], env=graph_env(new_domain_id()),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            stdin=subprocess.DEVNULL)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")),
                              daemon=True)
    reader.start()
    # the warning comes right after the node's start-up line ("vmpc: 25 steps ...")
    started = wait_for(lambda: any("steps over" in line for line in list(lines)), 60.0)
    wait_for(lambda: any("unknown parameter" in line for line in list(lines)), 2.0)
    proc.send_signal(signal.SIGINT)
    proc.wait(20)
    reader.join(5)
    text = "".join(lines)
    assert started, text
    assert (f"{files['typo']}: unknown parameter 'max_decell' ignored (/vmpc_controller has no "
            "such parameter)") in text
    assert "'max_decel'" not in text     # the known key next to it is not warned about
    assert proc.returncode == 0


def test_overrides_are_read_in_order_and_matched_to_node_names(tmp_path):
    f = write(tmp_path / "p.yaml", "/**:\n  ros__parameters:\n    a: 1\n    nested: {b: 2.5}\n"
                                   "path_server:\n  ros__parameters:\n    c: x\n")
    got = parameter_overrides(["prog", "--ros-args", "--params-file", f, "-p", "a:=3", "--",
                               "-p", "ignored:=1"])
    assert got == [Override(f, "/**", "a", 1), Override(f, "/**", "nested.b", 2.5),
                   Override(f, "path_server", "c", "x"), Override("-p", "", "a", 3)]
    cases = [("/**", "/vmpc_controller", True), ("vmpc_controller", "/vmpc_controller", True),
             ("/path_server", "/vmpc_controller", False),
             ("/**/vmpc_controller", "/a/b/vmpc_controller", True),
             ("/**/vmpc_controller", "/vmpc_controller", True),
             ("/*/vmpc_controller", "/a/b/vmpc_controller", False), ("", "/x", True)]
    assert [applies_to(k, n) for k, n, _ in cases] == [e for _, _, e in cases]
    with pytest.raises(ParamsFileError, match="no ros__parameters mapping"):
        parameter_overrides(["--ros-args", "--params-file",
                             write(tmp_path / "q.yaml", "a: 1\n")])
