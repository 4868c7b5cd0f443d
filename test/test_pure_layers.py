"""The pure layers never import rclpy (the nodes are thin adapters around them).

Every module of each pure sub-package, and the modules `vmpc_ros.conventions` and
`vmpc_ros.errors`, is imported in a fresh interpreter, which then reports whether `rclpy` (or
any `rclpy.*` module) was loaded. A fresh process is needed: this test process may already have
rclpy from other tests.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

PURE = ("core", "loop", "sim", "estimation", "evaluation", "can", "bags", "identification", "maps",
        "conventions", "errors")

_PROBE = r"""
import importlib, json, pkgutil, sys
import vmpc_ros
name = sys.argv[1]
package = importlib.import_module("vmpc_ros." + name)
modules = [package.__name__] + [m.name for m in pkgutil.walk_packages(
    getattr(package, "__path__", []), package.__name__ + ".")]  # a module has no __path__
for m in modules:
    importlib.import_module(m)
print(json.dumps({"modules": modules,
                  "rclpy": sorted(k for k in sys.modules
                                  if k == "rclpy" or k.startswith("rclpy."))}))
"""


@pytest.mark.parametrize("package", PURE)
def test_pure_package_imports_no_rclpy(package):
    out = subprocess.run([sys.executable, "-c", _PROBE, package], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["modules"], f"vmpc_ros.{package} has no modules"
    assert report["rclpy"] == [], (f"importing vmpc_ros.{package} loaded {report['rclpy'][:5]} "
                                   f"(modules: {report['modules']})")


def test_the_probe_sees_rclpy_where_it_is_imported():
    """The probe itself can fail: the ros package imports rclpy."""
    out = subprocess.run([sys.executable, "-c", _PROBE, "ros"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert "rclpy" in report["rclpy"]
