"""A lifecycle manager's client of one managed node: its standard lifecycle_msgs services
(`/<node>/change_state`, `/<node>/get_state`; design.ros2.org "Managed nodes") from a process
of its own, with every wait bounded.

vmpc-bringup drives can_bridge with it (configure, activate at start; deactivate, shutdown at
the end). The client has an rclpy context of its own, with no signal handlers (the caller's own
Ctrl-C / SIGTERM handling decides when the transitions at the end are requested, and the
context must still be valid then), on the caller's ROS_DOMAIN_ID (the other DDS settings are
this process's: scripts/run-isolated gives the caller and the graph the same). It spins its
node only while it waits for an answer, in the calling thread.

The node counts as up once its services are discovered and one get_state has been answered
(idempotent, asked again every STATE_RETRY s): DDS can show this client the node's service
before the node's side has matched this client's response reader, and an answer sent then is
lost; a transition, which must not be sent twice, goes out only after that round trip.

Transitions are requested by label (configure, activate, deactivate, cleanup, shutdown), as
`ros2 lifecycle set` does; rcl maps `shutdown` to the shutdown transition of the node's current
primary state. A transition that fails raises `LifecycleError`, one line naming the node, the
transition and why:
- the service does not appear within the bound (the node did not start, or is no managed node),
  or no get_state is answered within it;
- the node refuses the transition (its reason from its own ERROR log line on /rosout, where it
  came within REASON_WAIT of the answer);
- no answer within the bound; then the node's state is asked once, and a node that reached the
  transition's goal state counts as done (the answer, not the transition, was lost).
`abort` (a callable polled every POLL s of a wait) ends a wait early with `Interrupted`: a node
of the graph died, a stop was asked for.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import rclpy
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Log
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from vmpc_ros.errors import VmpcError

# the primary state each transition (label) ends in when it succeeds
GOAL_STATE = {"configure": "inactive", "activate": "active", "deactivate": "inactive",
              "cleanup": "unconfigured", "shutdown": "finalized"}
POLL = 0.05          # s: the longest a wait goes without checking `abort` and its deadline
REASON_WAIT = 1.0    # s after a refusal: how long the node's ERROR log line is waited for
STATE_WAIT = 2.0     # s: the bound on the one get_state after an unanswered transition
STATE_RETRY = 2.0    # s between get_state requests while waiting for the node to be up
# /rosout: rcl publishes it reliable and transient local; a volatile reader sees what comes
# after it matched, which is all the reasons that matter here
ROSOUT_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
ERROR_LEVEL = 40     # rcl_interfaces/Log.ERROR (FATAL is 50)


class LifecycleError(VmpcError, RuntimeError):
    """A transition that did not happen; the message names the node, the transition, why.
    `answered`: the node answered (it refused), rather than no service or no answer."""

    def __init__(self, node: str, transition: str, reason: str, answered: bool = False):
        super().__init__(f"{node} {transition} failed: {reason}")
        self.node, self.transition, self.reason = node, transition, reason
        self.answered = answered


class Interrupted(Exception):
    """A wait ended by the caller's `abort` (not an error of the node)."""


class LifecycleClient:
    """The lifecycle services of the managed node `target` (its name, no namespace)."""

    def __init__(self, target: str, domain_id: int | None = None,
                 node_name: str = "vmpc_lifecycle_client"):
        self.target = target
        self._context = rclpy.Context()
        rclpy.init(context=self._context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        try:
            self._node = rclpy.create_node(node_name, context=self._context,
                                           start_parameter_services=False)
            self._change = self._node.create_client(ChangeState, f"/{target}/change_state")
            self._get = self._node.create_client(GetState, f"/{target}/get_state")
            self._errors: list[tuple[float, str]] = []  # (arrival, message) of target's ERRORs
            self._node.create_subscription(Log, "/rosout", self._on_log, ROSOUT_QOS)
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
        except BaseException:
            rclpy.try_shutdown(context=self._context)
            raise
        self.service_seen = False

    def _on_log(self, msg: Log) -> None:
        if msg.name == self.target and msg.level >= ERROR_LEVEL:
            self._errors.append((time.monotonic(), msg.msg))

    def _spin_until(self, done: Callable[[], bool], timeout: float,
                    abort: Callable[[], bool] | None) -> bool:
        """Spin until done() (True), `timeout` s pass (False) or abort() (Interrupted)."""
        deadline = time.monotonic() + timeout
        while not done():
            if abort is not None and abort():
                raise Interrupted
            left = deadline - time.monotonic()
            if left <= 0.0:
                return done()
            self._executor.spin_once(timeout_sec=min(POLL, left))
        return True

    def wait_for_service(self, timeout: float, transition: str = "configure",
                         abort: Callable[[], bool] | None = None) -> None:
        """Wait up to `timeout` s for the node's change_state and get_state services and one
        answered get_state (its start; module docstring); LifecycleError naming `transition`,
        the one that could not be requested."""
        deadline = time.monotonic() + timeout
        ready = lambda: self._change.service_is_ready() and self._get.service_is_ready()  # noqa: E731
        if not self._spin_until(ready, timeout, abort):
            raise LifecycleError(self.target, transition,
                                 f"no {self._change.srv_name} service within {timeout:g} s "
                                 "(the node did not start, or is not a managed node)")
        while self.state(max(0.0, min(STATE_RETRY, deadline - time.monotonic())), abort) is None:
            if time.monotonic() >= deadline:
                raise LifecycleError(self.target, transition,
                                     f"{self._get.srv_name} found but no answer within "
                                     f"{timeout:g} s")
        self.service_seen = True

    def state(self, timeout: float, abort: Callable[[], bool] | None = None) -> str | None:
        """The node's primary state label (unconfigured, inactive, active, finalized), None
        without an answer within `timeout` s."""
        future = self._get.call_async(GetState.Request())
        if not self._spin_until(future.done, timeout, abort):
            self._get.remove_pending_request(future)
            return None
        return future.result().current_state.label

    def change_state(self, transition: str, timeout: float,
                     abort: Callable[[], bool] | None = None) -> None:
        """Request `transition` (a label of GOAL_STATE) and wait up to `timeout` s for its
        answer (module docstring); returns once the node is in the goal state."""
        if transition not in GOAL_STATE:
            raise ValueError(f"unknown transition {transition!r} (one of "
                             f"{', '.join(GOAL_STATE)})")
        if not self._change.service_is_ready():
            self.wait_for_service(timeout, transition, abort)
        request = ChangeState.Request()
        request.transition.label = transition
        sent = time.monotonic()
        future = self._change.call_async(request)
        if not self._spin_until(future.done, timeout, abort):
            self._change.remove_pending_request(future)
            state = self.state(STATE_WAIT, abort)
            if state == GOAL_STATE[transition]:
                return
            raise LifecycleError(self.target, transition,
                                 f"no answer within {timeout:g} s (state "
                                 f"{state or 'unknown: get_state unanswered too'})")
        if future.result().success:
            return
        reasons = lambda: [m for t, m in self._errors if t >= sent]  # noqa: E731
        try:
            self._spin_until(lambda: bool(reasons()), REASON_WAIT, abort)
        except Interrupted:
            pass
        found = reasons()
        reason = found[-1].removeprefix(f"{transition} failed: ") if found else \
            "refused (no reason logged)"
        raise LifecycleError(self.target, transition, reason, answered=True)

    def close(self) -> None:
        """Destroy the node and end the context (idempotent)."""
        if self._context.ok():
            self._executor.shutdown()
            self._node.destroy_node()
            rclpy.try_shutdown(context=self._context)
