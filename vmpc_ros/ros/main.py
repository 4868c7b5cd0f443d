"""The Jazzy-shaped main() of every node: init, spin, clean shutdown on Ctrl-C or SIGTERM."""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException


def run(node_class, args=None, setup_errors: tuple[type[Exception], ...] = (),
        name: str = "") -> int:
    """Spin node_class until Ctrl-C / SIGTERM (exit code 0). An exception of `setup_errors`
    (a bad parameter or file at start-up) ends it with one line `name: reason` on stderr and
    exit code 1."""
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except setup_errors as exc:
        print(f"{name or node_class.__name__}: {exc}", file=sys.stderr)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
