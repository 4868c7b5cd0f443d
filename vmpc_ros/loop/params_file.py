"""A node's parameters from a ROS 2 params file (pure, no rclpy).

The file is YAML with one section per node: `/**:` (every node), `<node>:` or `/<node>:`, each
holding `ros__parameters:`; the sections that apply are merged in file order, as `--ros-args
--params-file` does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml


def read_ros_parameters(path: str | Path, node: str) -> dict[str, Any]:
    """The parameters of `node` in a ROS params file (ValueError naming the file)."""
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise ValueError(f"{path}: cannot read: {exc.strerror}") from None
    except yaml.YAMLError:
        raise ValueError(f"{path}: not valid YAML") from None
    values: dict[str, Any] = {}
    found = False
    if isinstance(doc, dict):
        for key, section in doc.items():
            if key in ("/**", node, f"/{node}") and isinstance(section, dict) \
                    and isinstance(section.get("ros__parameters"), dict):
                values.update(section["ros__parameters"])
                found = True
    if not found:
        raise ValueError(f"{path}: no '/**' or '{node}' section with ros__parameters")
    return values
