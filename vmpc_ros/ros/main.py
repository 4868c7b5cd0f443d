"""The Jazzy-shaped main() of every node: init, spin, clean shutdown on Ctrl-C or SIGTERM."""

from __future__ import annotations

import rclpy
from rclpy.executors import ExternalShutdownException


def run(node_class, args=None) -> int:
    rclpy.init(args=args)
    node = None
    try:
        node = node_class()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
