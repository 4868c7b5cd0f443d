"""Reference-path geometry: a planar polyline, projection onto it and the path-tracking errors.

Frames and units follow REP-103: the path lives in `map` with x forward, y left, angles
counterclockwise positive; metres, radians, seconds. Curvature kappa is positive for a left turn.

Path representation
-------------------
Vertices (x_i, y_i), i = 0..n-1, n >= 2, joined by straight segments. Arc length is the cumulative
chord length, s_0 = 0, s_i = s_{i-1} + |P_i - P_{i-1}|. Per vertex:

* curvature (when not given): the signed Menger curvature of three consecutive vertices,

      kappa_i = 4 A_i / (a b c),   A_i = (1/2) cross(P_i - P_{i-1}, P_{i+1} - P_i),

  with a = |P_i - P_{i-1}|, b = |P_{i+1} - P_i|, c = |P_{i+1} - P_{i-1}|: the curvature of the
  circle through the three points (exact for points on a circle, whatever their spacing). The end
  vertices of an open path copy their neighbour; a 2-point path has kappa = 0.
* heading: the tangent, at P_i, of that same circle. With theta_{i-1}, theta_i the directions of
  the adjacent segments and Delta = theta_i - theta_{i-1} the turn (in (-pi, pi)), the chord of
  length a subtends a half central angle alpha_a = asin(a |kappa_i| / 2), so

      phi_i = theta_{i-1} + Delta * alpha_a / (alpha_a + alpha_b)

  (-> theta_{i-1} + Delta a / (a + b) on a straight line; the plain bisector for equal spacing).
  The end vertices of an open path take their segment's direction (an extrapolated circle
  would be exact on a sampled arc but far off after a sharp corner). On a closed path (last
  point == first point, n >= 4) the seam is treated as an interior vertex between the last and
  the first segment, for heading and geometric curvature. Headings are unwrapped: a continuous
  angle, so a path that circles twice ends near 4 pi.

Between vertices heading and curvature are linear in s (`curvature_at` is one np.interp), so the
heading error is continuous while the reference point slides along the path.

Projection
----------
The reference point (X_ref, Y_ref) is the closest point of the polyline (segments, not vertices):
for segment k, t = clip(((P - P_k) . d_k) / |d_k|^2, 0, 1), d_k = P_{k+1} - P_k, and the segment
with the smallest |P - P_k - t d_k| wins (first one on ties). s_hint and window restrict the
search to the segments overlapping [s_hint - window, s_hint + window] so that a looping or
self-crossing path cannot make the reference jump to another branch. The window does not wrap
around the seam of a closed path: a caller driving laps wraps its s_hint itself. Because
phi_ref is the interpolated heading and not the segment direction, e_y below equals the
distance times cos(phi_ref - segment direction): the same to O((h kappa)^2) on a finely sampled
smooth path (h = spacing), but lower near the sharp corners of a coarse polyline (next to a
90 degree corner by up to a factor cos 45 deg; resample such a path with method="cubic").

Tracking errors (paper eq. 3, exact; eqs. 6-7 in their exact Frenet form)
------------------------------------------------------------------------
With the vehicle centre of mass (X, Y), yaw phi, body velocities v_x (forward), v_y (left), yaw
rate r, and at the reference point phi_ref, kappa:

    e_y     = -(X - X_ref) sin(phi_ref) + (Y - Y_ref) cos(phi_ref)      (3)  > 0: vehicle LEFT
    e_phi   = wrap_to_pi(phi - phi_ref)                                 (3)
    e_y'    = v_x sin(e_phi) + v_y cos(e_phi)                           (6)  the paper's
              y' + v_x e_phi is its small-angle form (y' = v_y)
    s'      = (v_x cos(e_phi) - v_y sin(e_phi)) / (1 - kappa e_y)
    e_phi'  = r - kappa s'                                              (7)  the paper's
              phi' - v_x / R is its form for e_phi, e_y, v_y -> 0

s' is undefined when 1 - kappa e_y <= 0 (vehicle at or beyond the centre of curvature); that is
rejected with ValueError. The controller's state is [e_y, e_y', e_phi, e_phi'] (eq. 11).

Curvature bound
---------------
`from_points(..., max_abs_curvature=k)` and `check_path_curvature(path, k)` refuse a path whose
curvature exceeds k anywhere, and also a path whose own geometry does, whatever curvature it
claims: the Menger curvature of its vertices (above; the copied end values of an open path
excluded) must be within k too. A polyline with 90 degree steps that claims zero curvature is
refused at its tightest vertex, with the place (index, x, y, s) and the radius 1 / |kappa|.

This module is pure numpy/scipy and never imports rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline

from vmpc_ros.errors import VmpcError

__all__ = [
    "MIN_SEGMENT_LENGTH",
    "CURVATURE_SOURCES",
    "PathError",
    "ReferencePath",
    "Projection",
    "PathErrorState",
    "geometric_curvature",
    "check_path_curvature",
    "wrap_to_pi",
    "tracking_error",
    "resample",
]

MIN_SEGMENT_LENGTH = 1e-6
"""Consecutive path points closer than this (m) are rejected as duplicates."""

MAX_ABS_COORDINATE = 1e8
"""Path coordinates beyond +-this (m; 2.5 times the Earth's circumference, 10 times the
largest UTM northing) are not a place on a map: rejected (they overflow the geometry)."""

CURVATURE_SOURCES = ("given", "geometry", "spline")
"""Where `ReferencePath.curvature` came from: given by the caller, Menger curvature of the
vertices, or the derivatives of a cubic spline (`resample(..., method="cubic")`)."""

_TWO_PI = 2.0 * math.pi
_isfinite = math.isfinite


class PathError(VmpcError, ValueError):
    """A reference path that cannot be used; the message names the offending point or value."""


def wrap_to_pi(angle):
    """Wrap an angle (rad, scalar or array) to [-pi, pi) (pi itself only through rounding)."""
    if isinstance(angle, (float, int)):
        return (angle + math.pi) % _TWO_PI - math.pi
    return np.remainder(np.asarray(angle, dtype=float) + np.pi, _TWO_PI) - np.pi


def _as_1d(name: str, values: ArrayLike) -> np.ndarray:
    try:
        a = np.array(values, dtype=float)  # always a copy
    except (TypeError, ValueError) as exc:
        raise PathError(f"{name} is not an array of numbers: {exc}") from None
    if a.ndim != 1:
        raise PathError(f"{name} must be 1-D, got shape {a.shape}")
    return a


def _check_points(x: np.ndarray, y: np.ndarray, min_points: int) -> None:
    if x.shape != y.shape:
        raise PathError(f"x has {x.size} points but y has {y.size}")
    n = x.size
    if n < min_points:
        raise PathError(
            f"path has {n} point{'' if n == 1 else 's'}; at least {min_points} are needed")
    bad = np.flatnonzero(~(np.isfinite(x) & np.isfinite(y)))
    if bad.size:
        i = int(bad[0])
        raise PathError(f"path point {i} is not finite: x={float(x[i])!r}, y={float(y[i])!r}")
    far = np.flatnonzero(np.maximum(np.abs(x), np.abs(y)) > MAX_ABS_COORDINATE)
    if far.size:
        i = int(far[0])
        raise PathError(f"path point {i} is not a physical map coordinate: x={float(x[i])!r}, "
                        f"y={float(y[i])!r} m (|x|, |y| <= {MAX_ABS_COORDINATE:g} m)")
    d = np.hypot(np.diff(x), np.diff(y))
    dup = np.flatnonzero(d < MIN_SEGMENT_LENGTH)
    if dup.size:
        i = int(dup[0])
        raise PathError(
            f"path points {i} and {i + 1} coincide (distance {float(d[i])!r} m, "
            f"minimum {MIN_SEGMENT_LENGTH:g} m)")


def _check_curvature(curvature: np.ndarray, max_abs_curvature: Optional[float]) -> None:
    bad = np.flatnonzero(~np.isfinite(curvature))
    if bad.size:
        i = int(bad[0])
        raise PathError(f"path curvature at point {i} is not finite: {float(curvature[i])!r}")
    if max_abs_curvature is not None:
        kmax = float(max_abs_curvature)
        if not (math.isfinite(kmax) and kmax > 0.0):
            raise PathError(f"max_abs_curvature must be positive and finite, got {kmax!r} 1/m")
        over = np.flatnonzero(np.abs(curvature) > kmax)
        if over.size:
            i = int(over[0])
            raise PathError(
                f"path curvature at point {i} is {curvature[i]:.6g} 1/m, "
                f"beyond the bound +-{kmax:g} 1/m")


def _too_tight(x: np.ndarray, y: np.ndarray, k: np.ndarray, kmax: float, what: str,
               claimed: Optional[np.ndarray] = None) -> None:
    """PathError at the point of largest |k| if it exceeds kmax, with its place and radius."""
    over = np.flatnonzero(np.abs(k) > kmax)
    if not over.size:
        return
    i = int(over[np.argmax(np.abs(k[over]))])
    s = float(np.sum(np.hypot(np.diff(x[:i + 1]), np.diff(y[:i + 1]))))
    note = "" if claimed is None else f"; the curvature given there is {claimed[i]:.4g} 1/m"
    raise PathError(
        f"{what} at point {i} (x={x[i]:.3f}, y={y[i]:.3f}, s={s:.1f} m) bends with radius "
        f"{1.0 / abs(k[i]):.3g} m (curvature {k[i]:.4g} 1/m), beyond the bound +-{kmax:g} 1/m "
        f"(radius {1.0 / kmax:.3g} m){note}")


def _check_geometry(x: np.ndarray, y: np.ndarray, max_abs_curvature: float,
                    claimed: Optional[np.ndarray]) -> None:
    """Refuse vertices whose own (Menger) curvature exceeds the bound, whatever is claimed."""
    if x.size < 3:
        return
    k = _geometric_curvature(x, y)
    if not _closed(x, y):  # the end values of an open path copy their neighbours
        k = k.copy()
        k[0] = k[-1] = 0.0
    _too_tight(x, y, k, float(max_abs_curvature), "path geometry", claimed)


def check_path_curvature(path: "ReferencePath", max_abs_curvature: float) -> None:
    """Raise PathError, naming the place and the radius, unless both the path's curvature and
    its vertices' own Menger curvature are within max_abs_curvature (1/m, e.g. 1 / the
    vehicle's minimum turning radius) everywhere."""
    kmax = float(max_abs_curvature)
    if not (math.isfinite(kmax) and kmax > 0.0):
        raise PathError(f"max_abs_curvature must be positive and finite, got {kmax!r} 1/m")
    x, y = np.asarray(path.x), np.asarray(path.y)
    _too_tight(x, y, np.asarray(path.curvature), kmax, f"path curvature ({path.curvature_source})")
    _check_geometry(x, y, kmax,
                    None if path.curvature_source == "geometry" else np.asarray(path.curvature))


def _menger(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Interior Menger curvature (n-2) and the adjacent chord lengths a (n-2), b (n-2)."""
    dx, dy = np.diff(x), np.diff(y)
    seg = np.hypot(dx, dy)
    a, b = seg[:-1], seg[1:]
    c = np.hypot(x[2:] - x[:-2], y[2:] - y[:-2])
    cusp = np.flatnonzero(c < MIN_SEGMENT_LENGTH)
    if cusp.size:
        i = int(cusp[0]) + 1
        raise PathError(
            f"path reverses direction at point {i}: points {i - 1} and {i + 1} coincide "
            f"(distance {float(c[i - 1])!r} m)")
    cross = dx[:-1] * dy[1:] - dy[:-1] * dx[1:]  # = 2 * signed area
    return 2.0 * cross / (a * b * c), a, b


def geometric_curvature(x: ArrayLike, y: ArrayLike) -> np.ndarray:
    """Signed Menger curvature (1/m) per vertex; ends copy their neighbour, 2 points give 0."""
    x, y = _as_1d("x", x), _as_1d("y", y)
    _check_points(x, y, 2)
    return _geometric_curvature(x, y)


def _closed(x: np.ndarray, y: np.ndarray) -> bool:
    """Last point on the first one, with enough points for the seam to be a real vertex."""
    # (a path that returns onto its start along its first segment is open: its seam is a cusp)
    return (x.size >= 4 and math.hypot(x[-1] - x[0], y[-1] - y[0]) < MIN_SEGMENT_LENGTH
            and math.hypot(x[-2] - x[1], y[-2] - y[1]) >= MIN_SEGMENT_LENGTH)


def _seam(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The triple (P_{n-2}, P_0, P_1) around the seam vertex of a closed path."""
    return np.array([x[-2], x[0], x[1]]), np.array([y[-2], y[0], y[1]])


def _geometric_curvature(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    if x.size == 2:
        return np.zeros(2)
    k, _, _ = _menger(x, y)
    if _closed(x, y):
        k_seam = float(_menger(*_seam(x, y))[0][0])
        return np.concatenate(([k_seam], k, [k_seam]))
    return np.concatenate(([k[0]], k, [k[-1]]))


def _tangent_weight(k: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Fraction of the turn between the chords a and b at which the circle's tangent lies."""
    alpha_a = np.arcsin(np.minimum(1.0, 0.5 * a * np.abs(k)))
    alpha_b = np.arcsin(np.minimum(1.0, 0.5 * b * np.abs(k)))
    total = alpha_a + alpha_b
    return np.where(total > 0.0, alpha_a / np.where(total > 0.0, total, 1.0), a / (a + b))


def _vertex_headings(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Unwrapped tangent of the circle through each vertex and its neighbours (module doc)."""
    theta = np.unwrap(np.arctan2(np.diff(y), np.diff(x)))
    if x.size == 2:
        return np.array([theta[0], theta[0]])
    k, a, b = _menger(x, y)
    interior = theta[:-1] + _tangent_weight(k, a, b) * np.diff(theta)
    if _closed(x, y):
        # the seam is an interior vertex between the last and the first segment
        ks, as_, bs = _menger(*_seam(x, y))
        turn = wrap_to_pi(float(theta[0] - theta[-1]))
        w = float(_tangent_weight(ks, as_, bs)[0])
        return np.concatenate(([theta[0] - (1.0 - w) * turn], interior, [theta[-1] + w * turn]))
    return np.concatenate(([theta[0]], interior, [theta[-1]]))


def _readonly(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class ReferencePath:
    """A validated planar polyline with arc length, heading (rad, unwrapped) and curvature (1/m).

    Build it with `ReferencePath.from_points`. The arrays are copies and read-only. Equality is
    identity (comparing arrays element-wise is not what `==` on a path should do).
    """

    x: np.ndarray
    y: np.ndarray
    s: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    curvature_source: str = "geometry"
    # Per-segment caches for `project`, computed once.
    _dx: np.ndarray = field(init=False, repr=False)
    _dy: np.ndarray = field(init=False, repr=False)
    _inv_len2: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        arrays = {}
        for name in ("x", "y", "s", "heading", "curvature"):
            a = _as_1d(name, getattr(self, name))
            if a.shape != np.shape(self.x):
                raise PathError(f"{name} has {a.size} values but x has {np.size(self.x)}")
            arrays[name] = a
        x, y = arrays["x"], arrays["y"]
        _check_points(x, y, 2)
        for name in ("s", "heading"):
            bad = np.flatnonzero(~np.isfinite(arrays[name]))
            if bad.size:
                i = int(bad[0])
                raise PathError(
                    f"path {name} at point {i} is not finite: {float(arrays[name][i])!r}")
        _check_curvature(arrays["curvature"], None)
        ds = np.diff(arrays["s"])
        if arrays["s"][0] != 0.0 or np.any(ds <= 0.0):
            raise PathError("path arc length s must start at 0 and increase strictly")
        if self.curvature_source not in CURVATURE_SOURCES:
            raise PathError(f"curvature_source must be one of {CURVATURE_SOURCES}, "
                            f"got {self.curvature_source!r}")
        for name, a in arrays.items():
            object.__setattr__(self, name, _readonly(a))
        dx, dy = np.diff(x), np.diff(y)
        object.__setattr__(self, "_dx", _readonly(dx))
        object.__setattr__(self, "_dy", _readonly(dy))
        object.__setattr__(self, "_inv_len2", _readonly(1.0 / (dx * dx + dy * dy)))

    @classmethod
    def from_points(cls, x: ArrayLike, y: ArrayLike, curvature: Optional[ArrayLike] = None, *,
                    min_points: int = 2,
                    max_abs_curvature: Optional[float] = None) -> "ReferencePath":
        """Validate the vertices and derive s, heading and (if not given) curvature.

        x, y: vertex coordinates (m), same length >= min_points, finite and within
        +-MAX_ABS_COORDINATE, no two consecutive points closer than MIN_SEGMENT_LENGTH, no
        immediate reversal (P_{i-1} == P_{i+1}).
        curvature: per-vertex curvature (1/m), e.g. from a planner; None computes it from the
        geometry. max_abs_curvature (1/m): if given, |curvature| above it is rejected (applies
        to given and to computed curvature) and, when curvature is given, also to the
        vertices' own Menger curvature: a polyline bending tighter than the bound is refused
        whatever curvature it claims. Raises PathError naming the offending index.
        """
        if int(min_points) < 2:
            raise PathError(f"min_points must be at least 2, got {min_points!r}")
        x, y = _as_1d("x", x), _as_1d("y", y)
        _check_points(x, y, int(min_points))
        heading = _vertex_headings(x, y)
        if curvature is None:
            kappa, source = _geometric_curvature(x, y), "geometry"
        else:
            kappa, source = _as_1d("curvature", curvature), "given"
            if kappa.shape != x.shape:
                raise PathError(
                    f"curvature has {kappa.size} values but the path has {x.size} points")
        _check_curvature(kappa, max_abs_curvature)
        if max_abs_curvature is not None and source == "given":
            _check_geometry(x, y, max_abs_curvature, kappa)
        s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))))
        return cls(x=x, y=y, s=s, heading=heading, curvature=kappa, curvature_source=source)

    @property
    def length(self) -> float:
        """Arc length (m) of the polyline."""
        return float(self.s[-1])

    @property
    def is_closed(self) -> bool:
        """True if the last point coincides with the first (within MIN_SEGMENT_LENGTH), n >= 4."""
        return _closed(self.x, self.y)

    def curvature_at(self, s: ArrayLike):
        """Curvature (1/m) at arc length(s) s (m), linear between vertices, clamped outside."""
        return np.interp(s, self.s, self.curvature)

    def project(self, x: float, y: float, s_hint: Optional[float] = None,
                window: Optional[float] = None) -> "Projection":
        """Closest point of the polyline to (x, y) (m, `map`).

        With s_hint and window (m, both or neither) only segments overlapping
        [s_hint - window, s_hint + window] are searched; if none does (hint off the path by more
        than the window) the whole path is searched.
        """
        x, y = float(x), float(y)
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"cannot project a non-finite point: x={x!r}, y={y!r}")
        n_seg = self._dx.size
        lo_k, hi_k = 0, n_seg
        if s_hint is not None or window is not None:
            if s_hint is None or window is None:
                raise ValueError("s_hint and window must be given together")
            s_hint, window = float(s_hint), float(window)
            if not math.isfinite(s_hint):
                raise ValueError(f"s_hint is not finite: {s_hint!r}")
            if not (math.isfinite(window) and window >= 0.0):
                raise ValueError(f"window must be finite and >= 0, got {window!r} m")
            # segment k spans [s_k, s_{k+1}]; it overlaps [lo, hi] iff s_{k+1} >= lo and s_k <= hi
            a = int(self.s.searchsorted(s_hint - window, "left")) - 1
            b = int(self.s.searchsorted(s_hint + window, "right"))
            a, b = max(a, 0), min(b, n_seg)
            if a < b:
                lo_k, hi_k = a, b
        px = x - self.x[lo_k:hi_k]
        py = y - self.y[lo_k:hi_k]
        dx = self._dx[lo_k:hi_k]
        dy = self._dy[lo_k:hi_k]
        t = (px * dx + py * dy) * self._inv_len2[lo_k:hi_k]
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)  # np.clip's result, fewer calls
        ex = px - t * dx
        ey = py - t * dy
        d2 = ex * ex + ey * ey
        i = int(d2.argmin())
        k = lo_k + i
        tk = t.item(i)
        s, heading, curvature = self.s, self.heading, self.curvature
        s0, h0, k0 = s.item(k), heading.item(k), curvature.item(k)
        return Projection(
            s=s0 + tk * (s.item(k + 1) - s0),
            x=self.x.item(k) + tk * dx.item(i),
            y=self.y.item(k) + tk * dy.item(i),
            heading=h0 + tk * (heading.item(k + 1) - h0),
            curvature=k0 + tk * (curvature.item(k + 1) - k0),
            segment_index=k,
            distance=math.sqrt(d2.item(i)),
        )


@dataclass(frozen=True, slots=True)
class Projection:
    """Closest point of a path: arc length s (m), position x, y (m), heading (rad, unwrapped, as
    the path's), curvature (1/m), the segment [segment_index, segment_index + 1] it lies on and
    the distance (m, >= 0) from the projected point."""

    s: float
    x: float
    y: float
    heading: float
    curvature: float
    segment_index: int
    distance: float


@dataclass(frozen=True, slots=True)
class PathErrorState:
    """The vehicle's state relative to the path: the path-tracking errors (module doc, eqs. 3, 6,
    7) at the reference point (a record, not an exception; `PathError` is the exception).

    s (m), e_y (m, > 0 left of the path), e_y_dot (m/s), e_phi (rad, in [-pi, pi)),
    e_phi_dot (rad/s), curvature at the reference point (1/m), s_dot (m/s).
    """

    s: float
    e_y: float
    e_y_dot: float
    e_phi: float
    e_phi_dot: float
    curvature: float
    s_dot: float

    def state_vector(self) -> np.ndarray:
        """[e_y, e_y_dot, e_phi, e_phi_dot], the controller's state ordering (eq. 11)."""
        return np.array([self.e_y, self.e_y_dot, self.e_phi, self.e_phi_dot])


def tracking_error(path: ReferencePath, x: float, y: float, yaw: float, v_x: float, v_y: float,
                   yaw_rate: float, s_hint: Optional[float] = None,
                   window: Optional[float] = None) -> PathErrorState:
    """Errors of the vehicle centre of mass (x, y in m and yaw in rad, in the path's frame; body
    velocities v_x forward, v_y left in m/s, yaw_rate counterclockwise in rad/s) against `path`.

    s_hint, window (m): see `ReferencePath.project`. Raises ValueError naming a non-finite
    argument, or when 1 - kappa e_y <= 0 (s_dot undefined).
    """
    x, y, yaw = float(x), float(y), float(yaw)
    v_x, v_y, yaw_rate = float(v_x), float(v_y), float(yaw_rate)
    if not (_isfinite(x) and _isfinite(y) and _isfinite(yaw) and _isfinite(v_x)
            and _isfinite(v_y) and _isfinite(yaw_rate)):
        values = {"x": x, "y": y, "yaw": yaw, "v_x": v_x, "v_y": v_y, "yaw_rate": yaw_rate}
        name, value = next((k, v) for k, v in values.items() if not math.isfinite(v))
        raise ValueError(f"{name} is not finite: {value!r}")
    p = path.project(x, y, s_hint, window)
    sin_ref, cos_ref = math.sin(p.heading), math.cos(p.heading)
    e_y = -(x - p.x) * sin_ref + (y - p.y) * cos_ref
    e_phi = wrap_to_pi(yaw - p.heading)
    sin_e, cos_e = math.sin(e_phi), math.cos(e_phi)
    e_y_dot = v_x * sin_e + v_y * cos_e
    denom = 1.0 - p.curvature * e_y
    if not denom > 0.0:
        raise ValueError(
            f"vehicle is at or beyond the centre of path curvature at s={p.s:.3f} m "
            f"(e_y={e_y:.3f} m, kappa={p.curvature:.4g} 1/m, 1 - kappa*e_y={denom:.3g})")
    s_dot = (v_x * cos_e - v_y * sin_e) / denom
    return PathErrorState(s=p.s, e_y=e_y, e_y_dot=e_y_dot, e_phi=e_phi,
                         e_phi_dot=yaw_rate - p.curvature * s_dot, curvature=p.curvature,
                         s_dot=s_dot)


def resample(path: ReferencePath, spacing: float, method: str = "linear", *,
             max_abs_curvature: Optional[float] = None,
             max_points: int = 1_000_000) -> ReferencePath:
    """Resample `path` at arc lengths 0, spacing, 2 spacing, ..., length (m).

    The last sample is the path's end (the last interval is shorter, merged into the previous
    one if it would be shorter than spacing/1000).

    method="linear": x, y linearly interpolated in s (points stay on the polyline); curvature
    linearly interpolated from the source path (whether given or geometric; recomputing it from
    the new, partly collinear points would give 0 on segments and spikes at old vertices),
    curvature_source kept; heading recomputed from the new points.
    method="cubic": scipy CubicSpline of x(s), y(s) on the source vertices ("periodic" for a
    closed path, else "not-a-knot"); heading atan2(y', x') and curvature
    (x' y'' - y' x'') / (x'^2 + y'^2)^1.5 from the spline derivatives, curvature_source "spline".
    The new s is the chord length of the new points, so spacing is uniform up to the chord error.
    """
    spacing = float(spacing)
    if not (math.isfinite(spacing) and spacing > 0.0):
        raise ValueError(f"spacing must be positive and finite, got {spacing!r} m")
    if method not in ("linear", "cubic"):
        raise ValueError(f"method must be 'linear' or 'cubic', got {method!r}")
    length = path.length
    n_full = math.floor(length / spacing)
    if n_full + 2 > max_points:
        raise ValueError(
            f"spacing {spacing:g} m on a {length:.3f} m path gives {n_full + 2} points, "
            f"more than max_points={max_points}")
    s_new = np.arange(n_full + 1, dtype=float) * spacing
    if s_new.size > 1 and length - s_new[-1] < 1e-3 * spacing:
        s_new[-1] = length
    else:
        s_new = np.append(s_new, length)

    if method == "linear":
        x_new = np.interp(s_new, path.s, path.x)
        y_new = np.interp(s_new, path.s, path.y)
        k_new = np.interp(s_new, path.s, path.curvature)
        _check_points(x_new, y_new, 2)
        _check_curvature(k_new, max_abs_curvature)
        heading = _vertex_headings(x_new, y_new)
        source = path.curvature_source
    else:
        xs, ys = np.array(path.x), np.array(path.y)
        bc = "not-a-knot"
        if path.is_closed:
            xs[-1], ys[-1] = xs[0], ys[0]
            bc = "periodic"
        cx, cy = CubicSpline(path.s, xs, bc_type=bc), CubicSpline(path.s, ys, bc_type=bc)
        x_new, y_new = cx(s_new), cy(s_new)
        x1, y1, x2, y2 = cx(s_new, 1), cy(s_new, 1), cx(s_new, 2), cy(s_new, 2)
        speed2 = x1 * x1 + y1 * y1
        stall = np.flatnonzero(speed2 < 1e-12)
        if stall.size:
            raise PathError(
                f"cubic spline of the path is stationary at s={s_new[stall[0]]:.3f} m; "
                "use method='linear' or a finer source path")
        k_new = (x1 * y2 - y1 * x2) / speed2 ** 1.5
        _check_points(x_new, y_new, 2)
        _check_curvature(k_new, max_abs_curvature)
        heading = np.unwrap(np.arctan2(y1, x1))
        # keep the continuous heading in the same turn as the source path's
        heading += _TWO_PI * round((path.heading[0] - heading[0]) / _TWO_PI)
        source = "spline"
    s = np.concatenate(([0.0], np.cumsum(np.hypot(np.diff(x_new), np.diff(y_new)))))
    return ReferencePath(x=x_new, y=y_new, s=s, heading=heading, curvature=k_new,
                         curvature_source=source)
