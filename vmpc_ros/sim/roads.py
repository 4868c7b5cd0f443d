"""Built-in roads, defined by their curvature profile.

A road is a list of `Segment(length, kappa_start, kappa_end)`: along each segment the curvature
changes linearly with arc length (a clothoid; constant curvature is an arc, zero a straight).
The centre line follows by integrating heading' = kappa(s), x' = cos(heading), y' = sin(heading)
(heading exactly: it is quadratic in s within a sub-interval; position by Simpson's rule per
sub-interval, error O(ds^5)), so the curvature of a generated road is known exactly: it is the
profile itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vmpc_ros.core.path import ReferencePath


@dataclass(frozen=True)
class Segment:
    length: float       # m
    kappa_start: float  # 1/m, positive = left turn
    kappa_end: float    # 1/m


def curvature_profile(segments: list[Segment], spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Arc length samples (m) and the curvature at each (1/m)."""
    s_parts, k_parts, s0 = [np.array([0.0])], [np.array([segments[0].kappa_start])], 0.0
    for seg in segments:
        n = max(1, int(np.ceil(seg.length / spacing)))
        s = np.linspace(0.0, seg.length, n + 1)[1:]
        s_parts.append(s0 + s)
        k_parts.append(seg.kappa_start + (seg.kappa_end - seg.kappa_start) * s / seg.length)
        s0 += seg.length
    return np.concatenate(s_parts), np.concatenate(k_parts)


def road_from_segments(segments: list[Segment], spacing: float = 0.5, x0: float = 0.0,
                       y0: float = 0.0, heading0: float = 0.0) -> ReferencePath:
    s, kappa = curvature_profile(segments, spacing)
    # heading by the trapezoid rule is exact for piecewise-linear curvature
    heading = heading0 + np.concatenate(
        ([0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s))))
    # position: Simpson's rule per interval with the midpoint heading (heading is quadratic)
    ds = np.diff(s)
    h_mid = heading[:-1] + ds * (3.0 * kappa[:-1] + kappa[1:]) / 8.0
    dx = ds / 6.0 * (np.cos(heading[:-1]) + 4.0 * np.cos(h_mid) + np.cos(heading[1:]))
    dy = ds / 6.0 * (np.sin(heading[:-1]) + 4.0 * np.sin(h_mid) + np.sin(heading[1:]))
    x = x0 + np.concatenate(([0.0], np.cumsum(dx)))
    y = y0 + np.concatenate(([0.0], np.cumsum(dy)))
    return ReferencePath.from_points(x, y, curvature=kappa)


def curved_road() -> list[Segment]:
    """The demo road (420 m): a left and a right bend joined by clothoids.

    straight 40 m; clothoid 0 -> 1/80 over 40 m; left arc R = 80 m for 60 m; clothoid back to 0
    over 40 m; straight 40 m; clothoid 0 -> -1/50 over 40 m; right arc R = 50 m for 60 m;
    clothoid back over 40 m; straight 60 m. At 50 km/h the arcs need 2.4 and 3.9 m/s^2 of
    lateral acceleration.
    """
    return [
        Segment(40.0, 0.0, 0.0),
        Segment(40.0, 0.0, 1 / 80), Segment(60.0, 1 / 80, 1 / 80), Segment(40.0, 1 / 80, 0.0),
        Segment(40.0, 0.0, 0.0),
        Segment(40.0, 0.0, -1 / 50), Segment(60.0, -1 / 50, -1 / 50), Segment(40.0, -1 / 50, 0.0),
        Segment(60.0, 0.0, 0.0),
    ]


def map_test_roads() -> dict[str, list[Segment]]:
    """Roads of known curvature as sparse maps would give them (sampled by `sparse_vertices`).

    arc: straight 30 m, clothoid 0 -> 1/25 over 30 m, arc R 25 m over 80 m, clothoid back over
    30 m, straight 30 m. clothoids: an S of clothoids 0 -> 1/40 -> -1/30 -> 0 (40, 70, 40 m)
    between 30 m straights. roundabout: approach, a right entry curve (R 12 m, 6 m), a left
    ring R 16 m over 200 deg, a right exit curve (R 12 m, 6 m), departure; 10 m clothoids join
    the curvatures.
    """
    ring = 16.0 * math.radians(200.0)
    return {
        "arc": [Segment(30.0, 0.0, 0.0), Segment(30.0, 0.0, 1 / 25), Segment(80.0, 1 / 25, 1 / 25),
                Segment(30.0, 1 / 25, 0.0), Segment(30.0, 0.0, 0.0)],
        "clothoids": [Segment(30.0, 0.0, 0.0), Segment(40.0, 0.0, 1 / 40),
                      Segment(70.0, 1 / 40, -1 / 30), Segment(40.0, -1 / 30, 0.0),
                      Segment(30.0, 0.0, 0.0)],
        "roundabout": [Segment(40.0, 0.0, 0.0), Segment(10.0, 0.0, -1 / 12),
                       Segment(6.0, -1 / 12, -1 / 12), Segment(10.0, -1 / 12, 1 / 16),
                       Segment(ring, 1 / 16, 1 / 16), Segment(10.0, 1 / 16, -1 / 12),
                       Segment(6.0, -1 / 12, -1 / 12), Segment(10.0, -1 / 12, 0.0),
                       Segment(40.0, 0.0, 0.0)],
    }


def sparse_vertices(path: ReferencePath, rng: np.random.Generator, min_spacing: float = 2.0,
                    max_spacing: float = 40.0, noise: float = 0.02,
                    max_sagitta: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Vertices of `path` (a dense, exact road) as a sparse map gives them: arc-length steps
    drawn uniformly from [min_spacing, max_spacing] m, but shortened (not below min_spacing) so
    that the chord is within max_sagitta (m) of an arc of the largest curvature k along it,
    c <= sqrt(8 max_sagitta / k) (map lanes are denser in bends: a simplified polyline keeps
    its chords close to the road), both end points kept, and independent
    Gaussian noise of standard deviation `noise` (m) on every coordinate."""
    s_v, s = [0.0], 0.0
    while True:
        step = float(rng.uniform(min_spacing, max_spacing))
        k = float(np.max(np.abs(path.curvature_at(np.linspace(s, s + step, 20)))))
        if k > 0.0:
            step = max(min_spacing, min(step, math.sqrt(8.0 * max_sagitta / k)))
        s += step
        if s >= path.length - min_spacing:
            break
        s_v.append(s)
    s_v.append(path.length)
    s_v = np.array(s_v)
    x = np.interp(s_v, path.s, path.x) + rng.normal(0.0, noise, s_v.size)
    y = np.interp(s_v, path.s, path.y) + rng.normal(0.0, noise, s_v.size)
    return x, y
