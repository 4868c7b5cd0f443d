"""The base class of the package's exceptions (pure, no rclpy).

Every exception class of vmpc_ros derives from `VmpcError` and from the built-in class it
stands for: ValueError for bad input (a file, a parameter, a message, a path, a bag's content),
RuntimeError for a set-up the code cannot run with, Exception for a bag that cannot be read.
`except VmpcError` catches every error the package raises on purpose; `except ValueError`
callers keep working.
"""

from __future__ import annotations


class VmpcError(Exception):
    """An error vmpc_ros raises on purpose; the message names the problem in one line."""
