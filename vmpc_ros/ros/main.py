"""The Jazzy-shaped main() of every node: init, spin, clean shutdown on Ctrl-C or SIGTERM.

A bad start-up ends with one line on stderr and exit code 1, never a traceback: ROS arguments
rcl refuses (a missing or malformed params file), a parameter value its declaration refuses
(named with the params file or `-p` it came from, the key, the value and the range), a
configuration file the node reads (`ConfigError`: file, key, value, range), an osqp the
controller cannot drive (`OsqpEngineError`), a QP solver that is not installed
(`QpEngineError`) and the node's own `setup_errors`. A node with a `thread_priority`
parameter gets its threads that SCHED_FIFO priority once built (`apply_thread_priority`). A
params file key that is no parameter of the node is warned about, with the file and the key,
and the node starts. A signal that ends the context while a callback runs ends the node
cleanly too (exit code 0).
"""

from __future__ import annotations

import gc
import sys
import threading

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from vmpc_ros.core.osqp_engine import OsqpEngineError
from vmpc_ros.core.params import ConfigError
from vmpc_ros.core.qp_engines import QpEngineError
from vmpc_ros.ros.parameters import (
    ParameterError,
    ParamsFileError,
    describe_refusal,
    parameter_overrides,
    unknown_overrides,
)
from vmpc_ros.ros.realtime import apply_fifo, log_scheduling


def rcl_message(exc: Exception) -> str:
    """rcl's error text without its source locations (", at /project/src/...c:415")."""
    return " ".join(str(exc).split(", at /")[0].split())


def apply_thread_priority(node) -> None:
    """The node's `thread_priority` for every thread of this process (`ros.realtime`), in
    `node.scheduling`, with its one log line: in the process's main only, so that a node built
    inside another program (a test) leaves that program's scheduling alone. New threads and
    processes keep the normal policy unless the node's `new_threads_inherit_priority`; the
    threads named in its `background_threads` (Python thread names) keep theirs."""
    asked = node.get_parameter("thread_priority").value
    background = getattr(node, "background_threads", ())  # Python thread names
    exclude = frozenset(t.native_id for t in threading.enumerate()
                        if t.name in background and t.native_id is not None)
    node.scheduling = apply_fifo(
        asked, reset_on_fork=not getattr(node, "new_threads_inherit_priority", False),
        exclude=exclude)
    log_scheduling(node.get_logger(), node.scheduling, asked)


def run(node_class, args=None, setup_errors: tuple[type[Exception], ...] = (),
        name: str = "", freeze_gc: bool = False) -> int:
    """Spin node_class until Ctrl-C / SIGTERM (exit code 0). A bad start-up (module
    docstring) ends it with one line `name: reason` on stderr and exit code 1. `freeze_gc`:
    once the node is built, move every object the start-up left to the garbage collector's
    permanent generation (`gc.freeze`), so that no full collection ever walks them in a
    callback (in the controller's process, about 61 000 objects: a full collection took
    54 ms at host load 5)."""
    label = name or node_class.__name__
    try:
        overrides = parameter_overrides(sys.argv if args is None else args)
        rclpy.init(args=args)
    except (ParamsFileError, _rclpy.RCLError) as exc:
        print(f"{label}: {rcl_message(exc)}", file=sys.stderr)
        return 1
    node = None
    try:
        node = node_class()
        if node.has_parameter("thread_priority"):
            apply_thread_priority(node)
        if freeze_gc:
            gc.collect()
            gc.freeze()
        fqn = node.get_fully_qualified_name()
        for o in unknown_overrides(overrides, fqn, node.has_parameter):
            node.get_logger().warning(
                f"{o.origin}: unknown parameter {o.name!r} ignored ({fqn} has no such "
                "parameter)")
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except _rclpy.RCLError:
        # Ctrl-C / SIGTERM shut the context down while a callback was publishing: that
        # callback's "context is invalid" is the shutdown, not an error
        if rclpy.ok():
            raise
    except ParameterError as exc:
        print(f"{label}: {describe_refusal(exc, overrides)}", file=sys.stderr)
        return 1
    except (ConfigError, OsqpEngineError, QpEngineError, *setup_errors) as exc:
        print(f"{label}: {exc}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
