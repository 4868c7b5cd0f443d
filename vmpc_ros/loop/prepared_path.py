"""A path checked for the loop, and the refusal of one (no numpy or scipy at import).

`CommandLoop.prepare_path` makes a `PreparedPath` or raises `PathRefused`;
`CommandLoop.install_path` takes one. They live apart from the loop so that the controller's
path-intake child process (`vmpc_ros.ros.path_process`), which only passes them on, starts
without importing the controller (scipy and the QP solvers).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from vmpc_ros.errors import VmpcError

if TYPE_CHECKING:
    import numpy as np

    from vmpc_ros.core.path import ReferencePath


class PathRefused(VmpcError, ValueError):
    """A path the loop does not take (the reason names the problem); the previous one is kept."""


@dataclass(frozen=True)
class PreparedPath:
    """A checked path, ready for `CommandLoop.install_path`."""
    stamp_ns: int
    path: ReferencePath
    speed: np.ndarray      # m/s, the profile speed per point
