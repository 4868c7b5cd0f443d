"""Reference speed from the conditioned curvature, with acceleration limits looking ahead.

At each point i of a path (arc length s_i, curvature kappa_i) the speed allowed by the lateral
acceleration limit a_lat is

    v_lat,i = min(v_max, sqrt(a_lat / |kappa_i|))          (v_max where kappa_i = 0)

and the profile is the largest v <= v_lat that accelerates by at most a_acc and brakes by at
most a_dec over arc length (constant acceleration between points, v_{i+1}^2 = v_i^2 + 2 a ds):

    forward:   v_{i+1} = min(v_lat,i+1, sqrt(v_i^2 + 2 a_acc (s_{i+1} - s_i)))
    backward:  v_i     = min(v_i,       sqrt(v_{i+1}^2 + 2 a_dec (s_{i+1} - s_i)))

The backward pass is the look-ahead: the speed falls before a bend, not in it. The start speed
is v_start (None: v_lat,0, a vehicle already rolling), the end speed v_end (None: free). A
closed path is treated as periodic: the passes run over three laps and the middle lap is
taken, so the speed at the seam is the same on both sides. Pure numpy; no rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vmpc_ros.core.path import ReferencePath

__all__ = ["SpeedLimits", "curvature_speed_profile"]


@dataclass(frozen=True)
class SpeedLimits:
    """max_speed (m/s, > 0), max_lateral_acceleration, max_acceleration, max_deceleration
    (m/s^2, > 0)."""

    max_speed: float
    max_lateral_acceleration: float = 2.0
    max_acceleration: float = 1.0
    max_deceleration: float = 1.5

    def __post_init__(self):
        for name in ("max_speed", "max_lateral_acceleration", "max_acceleration",
                     "max_deceleration"):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0.0):
                unit = "m/s" if name == "max_speed" else "m/s^2"
                raise ValueError(f"{name} must be positive and finite, got {value!r} {unit}")


def _passes(s: np.ndarray, v: np.ndarray, a_acc: float, a_dec: float,
            v_start: float | None, v_end: float | None) -> np.ndarray:
    v = v.copy()
    ds = np.diff(s)
    if v_start is not None:
        v[0] = min(v[0], v_start)
    for i in range(ds.size):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] * v[i] + 2.0 * a_acc * ds[i]))
    if v_end is not None:
        v[-1] = min(v[-1], v_end)
    for i in range(ds.size - 1, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] * v[i + 1] + 2.0 * a_dec * ds[i]))
    return v


def curvature_speed_profile(path: ReferencePath, limits: SpeedLimits,
                            v_start: float | None = None,
                            v_end: float | None = None) -> np.ndarray:
    """Speed (m/s) at each point of `path` (module docstring)."""
    kappa = np.abs(np.asarray(path.curvature, dtype=float))
    with np.errstate(divide="ignore"):
        v_lat = np.where(kappa > 0.0, np.sqrt(limits.max_lateral_acceleration
                                              / np.where(kappa > 0.0, kappa, 1.0)), np.inf)
    v_lat = np.minimum(v_lat, float(limits.max_speed))
    s = np.asarray(path.s, dtype=float)
    if path.is_closed:
        n = s.size
        laps = np.concatenate((s[:-1], s[:-1] + s[-1], s + 2.0 * s[-1]))
        v3 = _passes(laps, np.concatenate((v_lat[:-1], v_lat[:-1], v_lat)),
                     limits.max_acceleration, limits.max_deceleration, None, None)
        return v3[n - 1:2 * n - 1].copy()
    return _passes(s, v_lat, limits.max_acceleration, limits.max_deceleration, v_start, v_end)
