"""Helpers for tests that run real nodes in real processes over real DDS.

`make test` runs pytest inside a network namespace with only loopback and local-only discovery
(scripts/run-isolated); every test graph gets a ROS_DOMAIN_ID of its own on top of that, so
tests never see each other's topics.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor

BIN = Path(sys.executable).parent
_ids = itertools.count()


def _worker() -> tuple[int, int]:
    """(this pytest-xdist worker's index, the number of workers); (0, 1) without xdist."""
    name = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    return (int(name[2:]) if name.startswith("gw") else 0), max(1, count)


def worker_default_domain_id() -> int:
    """The ROS_DOMAIN_ID of this pytest process itself (conftest sets it): 101, 100, ... one
    per xdist worker, outside new_domain_id's range, so in-process nodes of two workers never
    meet."""
    return 101 - _worker()[0]


def new_domain_id() -> int:
    """A domain id unique to this test among the running tests, in 1..96: each xdist worker
    (of up to 4) cycles through its own residue class; ids repeat only after 24 or more graphs
    of that worker, long ended."""
    index, count = _worker()
    per_worker = 96 // max(count, 1)
    return 1 + index + count * ((os.getpid() + next(_ids)) % per_worker)


def graph_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("FASTDDS_BUILTIN_TRANSPORTS", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class NodeProcess:
    """One node (an installed executable) in its own process; output goes to a log file."""

    def __init__(self, executable: str, domain_id: int, log_dir: Path, *ros_args: str,
                 args: tuple[str, ...] = ()):
        self.name = executable
        self.log_path = log_dir / f"{executable}-{next(_ids)}.log"
        cmd = [str(BIN / executable), *args]
        if ros_args:
            cmd += ["--ros-args", *ros_args]
        self._log = self.log_path.open("w")
        self.proc = subprocess.Popen(cmd, env=graph_env(domain_id), stdout=self._log,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait(5)


@contextmanager
def test_node(domain_id: int, name: str = "test_probe"):
    """An rclpy node in the test process, spun in a background thread, on `domain_id`."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = rclpy.create_node(name, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    stop = threading.Event()

    def spin():
        from rclpy.exceptions import InvalidHandle
        while not stop.is_set() and context.ok():
            try:
                executor.spin_once(timeout_sec=0.02)
            except InvalidHandle:
                # the test's thread destroyed an entity (a service client, a subscription)
                # while this one built its wait set; the next spin builds it without
                continue

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield node
    finally:
        stop.set()
        thread.join(2.0)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


test_node.__test__ = False  # a helper, not a test (pytest collects test_* names it imports)


def wait_for(predicate, timeout: float, interval: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())


def set_double_parameters(node, target: str, **values: float):
    """Set float parameters of the node `target` through its SetParameters service; returns
    the per-parameter results (successful, reason)."""
    client = node.create_client(SetParameters, f"/{target}/set_parameters")
    assert client.wait_for_service(timeout_sec=10.0), f"no /{target}/set_parameters service"
    req = SetParameters.Request()
    for k, v in values.items():
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(v))
        req.parameters.append(Parameter(name=k, value=pv))
    future = client.call_async(req)
    assert wait_for(future.done, 10.0)
    node.destroy_client(client)
    return future.result().results


def set_parameters(node, target: str, **values):
    """Set parameters of any of the types bool, int, float, str on the node `target`; returns
    the per-parameter results (successful, reason)."""
    kinds = ((bool, ParameterType.PARAMETER_BOOL, "bool_value"),
             (int, ParameterType.PARAMETER_INTEGER, "integer_value"),
             (float, ParameterType.PARAMETER_DOUBLE, "double_value"),
             (str, ParameterType.PARAMETER_STRING, "string_value"))
    client = node.create_client(SetParameters, f"/{target}/set_parameters")
    assert client.wait_for_service(timeout_sec=10.0), f"no /{target}/set_parameters service"
    req = SetParameters.Request()
    for k, v in values.items():
        kind, field = next((t, f) for py, t, f in kinds if isinstance(v, py))
        pv = ParameterValue(type=kind, **{field: v})
        req.parameters.append(Parameter(name=k, value=pv))
    future = client.call_async(req)
    assert wait_for(future.done, 10.0)
    node.destroy_client(client)
    return future.result().results


class Lifecycle:
    """A client of a managed node's lifecycle services (`/<target>/change_state`,
    `/<target>/get_state`), waiting up to `startup` s for them to appear."""

    def __init__(self, node, target: str, startup: float):
        self.change = node.create_client(ChangeState, f"/{target}/change_state")
        self.get = node.create_client(GetState, f"/{target}/get_state")
        for c in (self.change, self.get):
            assert c.wait_for_service(timeout_sec=startup), f"no {c.srv_name}"

    @staticmethod
    def _call(client, request, timeout: float = 30.0):
        future = client.call_async(request)
        assert wait_for(future.done, timeout), f"{client.srv_name}: no answer in {timeout} s"
        return future.result()

    def state(self) -> str:
        """The node's state label: unconfigured, inactive, active, finalized."""
        return self._call(self.get, GetState.Request()).current_state.label

    def set(self, transition_id: int) -> bool:
        """Request a transition (lifecycle_msgs/Transition.TRANSITION_*); True if it
        succeeded."""
        return self._call(self.change, ChangeState.Request(
            transition=Transition(id=transition_id))).success
