"""Path conditioning: a sparse polyline (map lane, CSV) -> a smooth reference with continuous
curvature.

Map lanes are polylines with vertices 0.1-200 m apart and heading kinks at the vertices; their
vertex-angle curvature is unusable. `condition` fits a cubic smoothing spline to the vertices
and samples it densely.

1. Parameter: the vertices P_i = (x_i, y_i) get parameters u_i, first their chord lengths, then
   the arc length of the first fit at its u_i, so that u is close to arc length.
2. Fit (Reinsch's algorithm, as in Green & Silverman, *Nonparametric Regression and Generalized
   Linear Models*, section 2.3): the natural cubic spline g(u) minimising

       sum_i w_i |P_i - g(u_i)|^2 + lam * int |g''(u)|^2 du,     w_i = (u_{i+1} - u_{i-1}) / 2

   (w_i makes the sum an integral over arc length, so lam (m^4) means the same whatever the
   vertex spacing). With h_i = u_{i+1} - u_i, the tridiagonal Q (n x n-2) and R (n-2 x n-2),

       Q_{j-1,j} = 1/h_{j-1},  Q_{j,j} = -1/h_{j-1} - 1/h_j,  Q_{j+1,j} = 1/h_j,
       R_{j,j} = (h_{j-1} + h_j)/3,  R_{j,j+1} = R_{j+1,j} = h_j/6,

   the second derivatives gamma at the inner knots solve the banded system
   (R + lam Q^T W^-1 Q) gamma = Q^T P and the fitted values are g = P - lam W^-1 Q gamma; g is
   the natural cubic spline through (u_i, g_i). x and y share lam (the fit does not depend on
   the map's orientation).
3. Smoothing: lam is the largest (bisection on log10 lam over [-4, 12]) for which every vertex
   is within `tolerance`, |P_i - g(u_i)| <= tolerance, and the systematic part of the
   deviation, the residual vectors P_j - g(u_j) averaged over the vertices j with
   |u_j - u_i| <= 5 m, is at most `tolerance / 2` at every vertex i: as smooth as that allows,
   with the other half of the tolerance left for noise on the vertices (the averaging lets
   noise on densely drawn vertices cancel while a smoothing bias, which has one sign along a
   bend, does not). If no lam > 1e-4 m^4 meets it (a kink), the hard bound alone decides, else
   the interpolating spline (lam = 0) is used. |P_i - g(u_i)| bounds the distance from P_i to
   the curve, so every vertex is within `tolerance`. lam is one value for the whole road: the
   tightest bend limits the smoothing everywhere.
4. Closed loops (last vertex == first vertex, at least 4 vertices): the vertices are repeated
   (one lap before and after), the middle lap is taken, and its sampled end point is set onto its
   start point: the loop stays closed, heading and curvature continuous across the seam up to
   the (exponentially decaying) influence of the padding.
5. Sampling: u = 0, spacing, ..., U (the last interval shorter); heading = atan2(y', x') and
   the curvature from the spline's derivatives, never from vertex angles:

       kappa = (x' y'' - y' x'') / (x'^2 + y'^2)^(3/2).

   The result is a `ReferencePath` (curvature_source "spline"). With max_abs_curvature
   (1 / the vehicle's minimum turning radius), a result tighter than that, by its spline
   curvature or by the Menger curvature of its points, is refused (PathError) with its place
   and radius.

Reported (`Conditioned`): the largest vertex deviation and its vertex, the largest |curvature|
and where, lam. Pure numpy/scipy; no rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline
from scipy.linalg import solveh_banded

from vmpc_ros.core.path import MIN_SEGMENT_LENGTH, PathError, ReferencePath, check_path_curvature

__all__ = ["DEFAULT_TOLERANCE", "DEFAULT_SPACING", "Conditioned", "condition",
           "min_turning_radius"]

DEFAULT_TOLERANCE = 0.10  # m: largest distance of an input vertex from the conditioned path
DEFAULT_SPACING = 0.5     # m: parameter step between the conditioned path's points
MAX_POINTS = 2_000_000    # points of a conditioned path (a 1000 km road at 0.5 m)
_LOG_LAM = (-4.0, 12.0)   # log10 of the lam range searched (m^4)
_BISECTIONS = 14          # -> lam to within a factor 10^(16 / 2^14)
_TARGET = 0.5            # fraction of the tolerance the smoothing aims at (step 3)
_WINDOW = 5.0            # m: arc length on each side averaged for the systematic deviation


@dataclass(frozen=True)
class Conditioned:
    """A conditioned reference and its report.

    path: the smooth reference (curvature_source "spline"), closed when the input was.
    max_deviation (m): max_i |P_i - g(u_i)| over the input vertices, at `max_deviation_vertex`;
    tolerance (m): the bound it is held to. max_abs_curvature (1/m): the largest |kappa| of the
    result, at arc length `max_curvature_s` (m). vertices: input vertex count. lam (m^4): the
    smoothing factor (0 = interpolation). closed: whether the input was a closed loop.
    """

    path: ReferencePath
    max_deviation: float
    max_deviation_vertex: int
    tolerance: float
    max_abs_curvature: float
    max_curvature_s: float
    vertices: int
    lam: float
    closed: bool

    def summary(self) -> str:
        k = self.max_abs_curvature
        radius = f"{1.0 / k:.1f} m" if k > 0.0 else "inf"
        return (f"{self.vertices} vertices -> {self.path.x.size} points, "
                f"{self.path.length:.1f} m{' (closed)' if self.closed else ''}; largest vertex "
                f"deviation {self.max_deviation:.3f} m (vertex {self.max_deviation_vertex}, "
                f"tolerance {self.tolerance:g} m); largest |curvature| {k:.4g} 1/m "
                f"(radius {radius}) at s = {self.max_curvature_s:.1f} m")


def min_turning_radius(wheelbase: float, max_steer_angle: float) -> float:
    """Kinematic minimum turning radius (m) of the rear axle: L / tan(delta_max)."""
    wheelbase, max_steer_angle = float(wheelbase), float(max_steer_angle)
    if not (wheelbase > 0.0 and 0.0 < max_steer_angle < 0.5 * math.pi):
        raise ValueError(f"wheelbase {wheelbase!r} m and max_steer_angle {max_steer_angle!r} rad "
                         "must be positive (the angle below pi/2)")
    return wheelbase / math.tan(max_steer_angle)


def _vertices(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, bool]:
    try:
        p = np.column_stack((np.asarray(x, dtype=float).ravel(),
                             np.asarray(y, dtype=float).ravel()))
    except (TypeError, ValueError) as exc:
        raise PathError(f"vertices are not numbers or x and y differ in length: {exc}") from None
    bad = np.flatnonzero(~np.isfinite(p).all(axis=1))
    if bad.size:
        i = int(bad[0])
        raise PathError(f"vertex {i} is not finite: x={p[i, 0]!r}, y={p[i, 1]!r}")
    if len(p) < 2:
        raise PathError(f"{len(p)} vertices; at least 2 are needed")
    step = np.hypot(*np.diff(p, axis=0).T)
    dup = np.flatnonzero(step < MIN_SEGMENT_LENGTH)
    if dup.size:
        i = int(dup[0])
        raise PathError(f"vertices {i} and {i + 1} coincide at ({p[i, 0]:.3f}, {p[i, 1]:.3f})")
    closed = len(p) >= 4 and math.hypot(*(p[-1] - p[0])) < 1e-3
    if closed:
        p[-1] = p[0]
    return p, closed


class _Reinsch:
    """The banded system of step 2 for fixed knots u and weights w; `fit(lam)` -> g."""

    def __init__(self, u: np.ndarray, p: np.ndarray):
        h = np.diff(u)
        w = np.empty_like(u)
        w[1:-1] = 0.5 * (u[2:] - u[:-2])
        w[0], w[-1] = 0.5 * h[0], 0.5 * h[-1]
        self.p, self.w, m = p, w, u.size - 2
        # Q's three non-zero entries per column j (rows j, j+1, j+2 in 0-based terms)
        self.q0, self.q2 = 1.0 / h[:-1], 1.0 / h[1:]
        self.q1 = -self.q0 - self.q2
        r_diag, r_off = (h[:-1] + h[1:]) / 3.0, h[1:-1] / 6.0
        # Q^T W^-1 Q: pentadiagonal, symmetric (upper bands for solveh_banded)
        wi = 1.0 / w
        q0, q1, q2 = self.q0, self.q1, self.q2
        d0 = q0 * q0 * wi[:-2] + q1 * q1 * wi[1:-1] + q2 * q2 * wi[2:]
        d1 = q1[:-1] * q0[1:] * wi[1:-2] + q2[:-1] * q1[1:] * wi[2:-1]
        d2 = q2[:-2] * q0[2:] * wi[2:-2]
        self.m, self.r_diag, self.r_off, self.d = m, r_diag, r_off, (d0, d1, d2)
        # Q^T P
        self.qtp = q0[:, None] * p[:-2] + q1[:, None] * p[1:-1] + q2[:, None] * p[2:]

    def fit(self, lam: float) -> np.ndarray:
        if lam == 0.0:
            return self.p.copy()
        m, (d0, d1, d2) = self.m, self.d
        ab = np.zeros((3, m))
        ab[2] = self.r_diag + lam * d0
        ab[1, 1:] = self.r_off + lam * d1
        ab[0, 2:] = lam * d2
        gamma = solveh_banded(ab, self.qtp, check_finite=False)
        qg = np.zeros_like(self.p)
        qg[:-2] += self.q0[:, None] * gamma
        qg[1:-1] += self.q1[:, None] * gamma
        qg[2:] += self.q2[:, None] * gamma
        return self.p - lam * qg / self.w[:, None]


def _smooth(u: np.ndarray, p: np.ndarray, tolerance: float,
            core: slice) -> tuple[np.ndarray, float]:
    """Fitted values g (n x 2) and lam (step 3); deviations are measured on `core` vertices."""
    if u.size < 3:
        return p.copy(), 0.0
    system = _Reinsch(u, p)

    uc = u[core]
    lo_i = np.searchsorted(uc, uc - _WINDOW, "left")
    hi_i = np.searchsorted(uc, uc + _WINDOW, "right")
    count = (hi_i - lo_i)[:, None]

    def within(lam: float, target: float) -> tuple[bool, np.ndarray]:
        g = system.fit(lam)
        r = g[core] - p[core]
        if np.max(np.hypot(*r.T)) > tolerance:
            return False, g
        if target >= tolerance:
            return True, g
        # the systematic part of the deviation: residual vectors averaged over the vertices
        # within _WINDOW of arc length (noise averages out, the smoothing's bias does not)
        c = np.vstack((np.zeros((1, 2)), np.cumsum(r, axis=0)))
        mean = (c[hi_i] - c[lo_i]) / count
        return bool(np.max(np.hypot(*mean.T)) <= target), g

    def largest(target: float) -> tuple[float, np.ndarray] | None:
        lo, hi = _LOG_LAM
        ok, g = within(10.0 ** hi, target)
        if ok:
            return 10.0 ** hi, g
        ok, g_lo = within(10.0 ** lo, target)
        if not ok:
            return None
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            ok, g = within(10.0 ** mid, target)
            if ok:
                lo, g_lo = mid, g
            else:
                hi = mid
        return 10.0 ** lo, g_lo

    found = largest(_TARGET * tolerance) or largest(tolerance)
    if found is None:
        return p.copy(), 0.0
    lam, g = found
    return g, lam


def _arc_length(spline: CubicSpline, u: np.ndarray, order: int = 5) -> np.ndarray:
    """Arc length of the 2-D spline from u[0] to each u_i (Gauss-Legendre per interval)."""
    nodes, weights = np.polynomial.legendre.leggauss(order)
    a, b = u[:-1, None], u[1:, None]
    t = 0.5 * (b - a) * nodes[None, :] + 0.5 * (a + b)
    d = spline(t.ravel(), 1)
    speed = np.hypot(d[:, 0], d[:, 1]).reshape(t.shape)
    seg = 0.5 * (b[:, 0] - a[:, 0]) * (speed @ weights)
    return np.concatenate(([0.0], np.cumsum(seg)))


def condition(x: ArrayLike, y: ArrayLike, *, tolerance: float = DEFAULT_TOLERANCE,
              spacing: float = DEFAULT_SPACING,
              max_abs_curvature: float | None = None) -> Conditioned:
    """The smooth reference of the polyline (x, y) (m); see the module docstring.

    tolerance (m, > 0): every vertex stays within it. spacing (m, > 0): step of the samples.
    max_abs_curvature (1/m): refuse a result bending tighter (PathError with the place and the
    radius). Raises PathError for unusable vertices (non-finite, fewer than 2, coincident
    neighbours) or a reference too tight.
    """
    tolerance, spacing = float(tolerance), float(spacing)
    if not (math.isfinite(tolerance) and tolerance > 0.0):
        raise PathError(f"tolerance must be positive and finite, got {tolerance!r} m")
    if not (math.isfinite(spacing) and spacing > 0.0):
        raise PathError(f"spacing must be positive and finite, got {spacing!r} m")
    p, closed = _vertices(x, y)
    n = len(p)
    if closed:  # one lap of padding on each side; the middle lap is the loop
        ring = p[:-1]
        p_fit = np.vstack((ring, ring, ring, ring[:1]))
        core = slice(n - 1, 2 * (n - 1) + 1)
    else:
        p_fit, core = p, slice(None)
    u = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(p_fit, axis=0).T))))
    for final in (False, True):
        g, lam = _smooth(u, p_fit, tolerance, core)
        spline = CubicSpline(u, g, bc_type="natural" if u.size >= 3 else "not-a-knot")
        if not final:
            u = _arc_length(spline, u)
            spline = None
    u0, u1 = float(u[core][0]), float(u[core][-1])
    count = math.floor((u1 - u0) / spacing)
    if count + 2 > MAX_POINTS:
        raise PathError(f"a {u1 - u0:.0f} m road at spacing {spacing:g} m gives more than "
                        f"{MAX_POINTS} points")
    s = u0 + np.arange(count + 1) * spacing
    if u1 - s[-1] < 1e-3 * spacing:
        s[-1] = u1
    else:
        s = np.append(s, u1)
    xy, d1, d2 = spline(s), spline(s, 1), spline(s, 2)
    speed2 = d1[:, 0] ** 2 + d1[:, 1] ** 2
    if np.any(speed2 < 1e-12):
        i = int(np.flatnonzero(speed2 < 1e-12)[0])
        raise PathError(f"the smoothed road stops at ({xy[i, 0]:.3f}, {xy[i, 1]:.3f}) "
                        "(it reverses there)")
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / speed2 ** 1.5
    heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
    if closed:  # the seam: the end sample is the start point, its tangent and curvature
        xy[-1], kappa[-1] = xy[0], kappa[0]
        heading[-1] = heading[-2] + float(
            (heading[0] - heading[-2] + math.pi) % (2.0 * math.pi) - math.pi)
    chord = np.hypot(*np.diff(xy, axis=0).T)
    if np.any(chord < MIN_SEGMENT_LENGTH):  # a merged last sample on a closed loop
        keep = np.concatenate(([True], chord >= MIN_SEGMENT_LENGTH))
        keep[-1] = True
        keep[-2] = keep[-2] and chord[-1] >= MIN_SEGMENT_LENGTH
        xy, kappa, heading = xy[keep], kappa[keep], heading[keep]
    path = ReferencePath(x=xy[:, 0], y=xy[:, 1],
                         s=np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T)))),
                         heading=heading, curvature=kappa, curvature_source="spline")
    dev = np.hypot(*(g[core] - p_fit[core]).T)
    if max_abs_curvature is not None:
        check_path_curvature(path, float(max_abs_curvature))
    k_abs = np.abs(path.curvature)
    i_k = int(np.argmax(k_abs))
    i_d = int(np.argmax(dev))
    return Conditioned(path=path, max_deviation=float(dev[i_d]),
                       max_deviation_vertex=min(i_d, n - 1), tolerance=tolerance,
                       max_abs_curvature=float(k_abs[i_k]), max_curvature_s=float(path.s[i_k]),
                       vertices=n, lam=lam, closed=closed)
