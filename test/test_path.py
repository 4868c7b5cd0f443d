"""Tests of vmpc_ros.core.path: geometry, projection, tracking errors (paper eq. 3, 6, 7),
resampling.

Every reference value states where it comes from; tolerances are explicit.
"""

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from vmpc_ros.core.path import (
    MIN_SEGMENT_LENGTH,
    PathError,
    ReferencePath,
    geometric_curvature,
    resample,
    tracking_error,
    wrap_to_pi,
)


def circle(radius, n_segments, turns=1.0, clockwise=False, start=0.0):
    """n_segments + 1 points on a circle centred at the origin, first angle `start`."""
    th = start + np.linspace(0.0, 2.0 * math.pi * turns, n_segments + 1)
    if clockwise:
        th = -th
    return radius * np.cos(th), radius * np.sin(th)


def straight(length=10.0, n=11):
    return ReferencePath.from_points(np.linspace(0.0, length, n), np.zeros(n))


R = 20.0
N = 251  # 2 pi 20 / 251 = 0.5006 m chords: "sampled every ~0.5 m"
CHORD_ANGLE = 2.0 * math.pi / N


# --- geometry: curvature, arc length, heading -------------------------------------------------

def test_circle_geometric_curvature_ccw_positive_cw_negative():
    # Menger curvature of three points is the curvature of their circumcircle, so on a sampled
    # circle it is 1/R up to rounding (the brief asks 1e-3 relative; 1e-9 is a stricter check).
    ccw = ReferencePath.from_points(*circle(R, N))
    cw = ReferencePath.from_points(*circle(R, N, clockwise=True))
    assert ccw.curvature_source == "geometry"
    np.testing.assert_allclose(ccw.curvature, 1.0 / R, rtol=1e-9)
    np.testing.assert_allclose(cw.curvature, -1.0 / R, rtol=1e-9)


def test_circle_arc_length_is_the_chord_sum():
    path = ReferencePath.from_points(*circle(R, N))
    chord_sum = N * 2.0 * R * math.sin(math.pi / N)  # N equal chords of 2 R sin(pi/N)
    assert path.length == pytest.approx(chord_sum, rel=1e-12)
    # 2 pi R - chord sum = 2 R N (x - sin x), x = pi/N, and x - sin x <= x^3/6
    chord_error_bound = 2.0 * R * N * (math.pi / N) ** 3 / 6.0
    assert 0.0 < 2.0 * math.pi * R - path.length <= chord_error_bound
    assert path.s[0] == 0.0 and np.all(np.diff(path.s) > 0.0)


def test_two_point_path_has_zero_curvature_and_segment_heading():
    path = ReferencePath.from_points([1.0, 4.0], [2.0, 6.0])
    np.testing.assert_array_equal(path.curvature, [0.0, 0.0])
    np.testing.assert_allclose(path.heading, math.atan2(4.0, 3.0), rtol=0, atol=1e-15)
    assert path.length == pytest.approx(5.0, rel=1e-15)  # 3-4-5 triangle


def test_right_angle_corner_menger_curvature():
    # (0,0),(10,0),(10,10): signed area 50, a = b = 10, c = 10 sqrt 2 -> 4*50/(1000 sqrt 2)
    k = geometric_curvature([0.0, 10.0, 10.0], [0.0, 0.0, 10.0])
    np.testing.assert_allclose(k, 200.0 / (1000.0 * math.sqrt(2.0)), rtol=1e-12)
    k_right = geometric_curvature([0.0, 10.0, 10.0], [0.0, 0.0, -10.0])
    np.testing.assert_allclose(k_right, -200.0 / (1000.0 * math.sqrt(2.0)), rtol=1e-12)


def test_interior_heading_is_the_circle_tangent_for_uneven_spacing():
    # Tangent of the circle through three points (module doc); on a circle that is the exact
    # tangent theta + pi/2 whatever the spacing. A plain bisector would be off by ~ (a-b) kappa/4.
    th = np.sort(np.random.default_rng(0).uniform(0.0, 3.0, 40))
    path = ReferencePath.from_points(R * np.cos(th), R * np.sin(th))
    np.testing.assert_allclose(path.heading[1:-1], th[1:-1] + math.pi / 2.0, rtol=0, atol=1e-9)
    # open ends: the direction of the end segment (documented choice)
    first = math.atan2(path.y[1] - path.y[0], path.x[1] - path.x[0])
    last = math.atan2(path.y[-1] - path.y[-2], path.x[-1] - path.x[-2])
    assert wrap_to_pi(path.heading[0] - first) == pytest.approx(0.0, abs=1e-12)
    assert wrap_to_pi(path.heading[-1] - last) == pytest.approx(0.0, abs=1e-12)


def test_heading_is_continuous_across_pi_and_closed_seam_is_a_vertex():
    path = ReferencePath.from_points(*circle(R, N))
    assert path.is_closed
    # unwrapped: heading steps by the chord angle 2 pi / N, never by 2 pi
    np.testing.assert_allclose(np.diff(path.heading), CHORD_ANGLE, rtol=1e-9)
    # seam treated as an interior vertex: exact tangent pi/2 at angle 0, and 2 pi later at the end
    assert path.heading[0] == pytest.approx(math.pi / 2.0, abs=1e-12)
    assert path.heading[-1] - path.heading[0] == pytest.approx(2.0 * math.pi, abs=1e-12)


# --- projection ---------------------------------------------------------------------------

L_PATH = ([0.0, 10.0, 10.0], [0.0, 0.0, 10.0])  # 10 m along +x, then 10 m along +y


def test_projection_onto_segment_interior():
    path = ReferencePath.from_points(*L_PATH)
    p = path.project(4.0, 2.0)
    # foot of the perpendicular onto y = 0 is (4, 0), 2 m away
    assert (p.x, p.y, p.s, p.distance) == pytest.approx((4.0, 0.0, 4.0, 2.0), abs=1e-12)
    assert p.segment_index == 0
    # heading linear in s between vertex headings 0 and pi/4 (bisector at the corner): t = 0.4
    assert p.heading == pytest.approx(0.4 * math.pi / 4.0, abs=1e-12)
    # inside the corner the nearer segment wins: (8, 1) is 1 m from segment 0, 2 m from segment 1
    q = path.project(8.0, 1.0)
    assert q.segment_index == 0 and q.distance == pytest.approx(1.0, abs=1e-12)
    r = path.project(9.0, 6.0)
    assert r.segment_index == 1 and (r.x, r.y, r.s) == pytest.approx((10.0, 6.0, 16.0), abs=1e-12)


def test_projection_at_vertex_outside_the_corner():
    path = ReferencePath.from_points(*L_PATH)
    p = path.project(12.0, -2.0)
    # (12, -2) lies beyond both segments' ends: the closest point is the vertex (10, 0)
    assert (p.x, p.y, p.s) == pytest.approx((10.0, 0.0, 10.0), abs=1e-12)
    assert p.distance == pytest.approx(math.sqrt(8.0), rel=1e-12)
    assert p.segment_index == 0  # tie between segments 0 (t = 1) and 1 (t = 0): first wins
    assert p.heading == pytest.approx(math.pi / 4.0, abs=1e-12)
    assert p.curvature == pytest.approx(path.curvature[1], rel=1e-12)


def test_projection_beyond_the_ends_clamps_to_the_end_points():
    path = straight()
    before, after = path.project(-3.0, 1.0), path.project(14.0, -1.0)
    assert (before.s, before.x, before.distance) == pytest.approx((0.0, 0.0, math.hypot(3, 1)))
    assert (after.s, after.x, after.distance) == pytest.approx((10.0, 10.0, math.hypot(4, 1)))


def figure_eight(a=20.0):
    """Lemniscate of Gerono x = a sin t, y = a sin t cos t for t in [-1, pi + 1]; it crosses
    itself at the origin at t = 0 (direction (1, 1)) and t = pi (direction (-1, 1)), where its
    curvature is 0 (x'' = y'' = 0). Vertices at t = 0 and t = pi exactly."""
    t = np.concatenate((np.linspace(-1.0, 0.0, 51), np.linspace(0.0, math.pi, 158)[1:],
                        np.linspace(math.pi, math.pi + 1.0, 51)[1:]))
    path = ReferencePath.from_points(a * np.sin(t), a * np.sin(t) * np.cos(t))
    return path, path.s[50], path.s[50 + 157]


def test_figure_eight_projection_follows_the_hint_branch():
    path, s_first, s_second = figure_eight()
    # (0.2, 1.0): distance to the line y = x is 0.8/sqrt 2, to y = -x is 1.2/sqrt 2 (the branches
    # are straight to second order at the crossing, curvature 0 there)
    d_first, d_second = 0.8 / math.sqrt(2.0), 1.2 / math.sqrt(2.0)
    glob = path.project(0.2, 1.0)
    assert abs(glob.s - s_first) < 1.0 and glob.distance == pytest.approx(d_first, abs=1e-2)
    hinted = path.project(0.2, 1.0, s_hint=s_second, window=5.0)
    assert abs(hinted.s - s_second) < 1.5
    assert hinted.distance == pytest.approx(d_second, abs=1e-2)
    # and the errors follow: on the second branch the heading is ~3 pi/4
    err = tracking_error(path, 0.2, 1.0, 3.0 * math.pi / 4.0, 10.0, 0.0, 0.0,
                         s_hint=s_second, window=5.0)
    assert abs(err.e_phi) < 0.05 and abs(err.s - s_second) < 1.5
    same = path.project(0.2, 1.0, s_hint=s_first, window=5.0)
    assert abs(same.s - s_first) < 1.0


def test_empty_window_falls_back_to_global_search():
    path, _, _ = figure_eight()
    glob = path.project(0.2, 1.0)
    for hint in (-100.0, path.length + 100.0):
        p = path.project(0.2, 1.0, s_hint=hint, window=1.0)
        assert p == glob


def test_window_arguments_are_validated():
    path = straight()
    with pytest.raises(ValueError, match="together"):
        path.project(1.0, 1.0, s_hint=2.0)
    with pytest.raises(ValueError, match="window"):
        path.project(1.0, 1.0, s_hint=2.0, window=-1.0)
    with pytest.raises(ValueError, match="s_hint"):
        path.project(1.0, 1.0, s_hint=float("nan"), window=1.0)
    with pytest.raises(ValueError, match="x=nan"):
        path.project(float("nan"), 1.0)


# --- tracking errors --------------------------------------------------------------------------

def test_straight_line_lateral_error_sign_is_left_positive():
    path = straight()
    # eq. 3 with phi_ref = 0: e_y = Y - Y_ref; REP-103 y is left
    assert tracking_error(path, 5.0, 1.0, 0.0, 0.0, 0.0, 0.0).e_y == pytest.approx(1.0, abs=1e-12)
    assert tracking_error(path, 5.0, -1.0, 0.0, 0.0, 0.0, 0.0).e_y == pytest.approx(-1.0, abs=1e-12)


def test_straight_line_heading_error_and_rates():
    path = straight()
    err = tracking_error(path, 5.0, 0.0, 0.1, 10.0, 0.0, 0.2)
    assert err.e_phi == pytest.approx(0.1, abs=1e-12)       # eq. 3, phi_ref = 0
    assert err.e_y_dot == pytest.approx(10.0 * math.sin(0.1), abs=1e-12)  # v_x sin e_phi
    assert err.s_dot == pytest.approx(10.0 * math.cos(0.1), abs=1e-12)    # kappa = 0
    assert err.e_phi_dot == pytest.approx(0.2, abs=1e-12)   # eq. 7 with kappa = 0
    assert err.s == pytest.approx(5.0, abs=1e-12) and err.curvature == 0.0
    np.testing.assert_array_equal(err.state_vector(),
                                  [err.e_y, err.e_y_dot, err.e_phi, err.e_phi_dot])
    # body lateral velocity: e_y' = v_x sin e_phi + v_y cos e_phi,
    # s' = v_x cos e_phi - v_y sin e_phi
    err = tracking_error(path, 5.0, 0.0, 0.1, 10.0, 1.0, 0.0)
    assert err.e_y_dot == pytest.approx(10.0 * math.sin(0.1) + math.cos(0.1), abs=1e-12)
    assert err.s_dot == pytest.approx(10.0 * math.cos(0.1) - math.sin(0.1), abs=1e-12)


def test_on_circle_at_a_vertex_driving_tangentially_has_zero_error_rates():
    path = ReferencePath.from_points(*circle(R, N))
    v, i = 15.0, 40
    th = i * CHORD_ANGLE
    err = tracking_error(path, R * math.cos(th), R * math.sin(th), th + math.pi / 2.0,
                         v, 0.0, v / R)
    # vertex: exact point, exact tangent heading, exact curvature 1/R
    assert (err.e_y, err.e_phi, err.e_y_dot, err.e_phi_dot) == pytest.approx((0, 0, 0, 0), abs=1e-9)
    assert err.s_dot == pytest.approx(v, rel=1e-9)
    assert err.s == pytest.approx(path.s[i], abs=1e-9)


def test_on_circle_between_vertices_errors_are_the_chord_sagitta():
    path = ReferencePath.from_points(*circle(R, N))
    v, i = 15.0, 100
    th = (i + 0.5) * CHORD_ANGLE  # on the arc, halfway between vertices i and i+1
    err = tracking_error(path, R * math.cos(th), R * math.sin(th), th + math.pi / 2.0,
                         v, 0.0, v / R)
    # the chord midpoint lies R (1 - cos(dtheta/2)) inside the arc; the arc is to the right of the
    # chord (outside a left turn) -> e_y = -sagitta. Heading at the midpoint is the mean of the
    # vertex tangents = the exact tangent -> e_phi = 0.
    sagitta = R * (1.0 - math.cos(CHORD_ANGLE / 2.0))
    assert err.e_y == pytest.approx(-sagitta, rel=1e-6)
    assert err.e_phi == pytest.approx(0.0, abs=1e-12)
    assert err.e_y_dot == pytest.approx(0.0, abs=1e-9)
    assert err.s_dot == pytest.approx(v / (1.0 + sagitta / R), rel=1e-9)  # s' = v / (1 - kappa e_y)
    assert abs(err.e_phi_dot) < 1e-4 * v / R  # = v/R * (sagitta/R) / (1 + sagitta/R) ~ 8e-5 v/R


@pytest.mark.parametrize("offset", [1.0, -1.0])
def test_concentric_circle_gives_frenet_rates(offset):
    # A vehicle on the concentric circle of radius R - d (d > 0: inside = left of a left turn)
    # driving tangentially at v turns at v/(R - d); its projection moves at s' = v R/(R - d)
    # (Frenet: s' = v cos e_phi / (1 - kappa e_y)) and e_phi' = 0. Tolerances: polyline chord
    # error, O(dtheta^2) ~ 1e-4 relative.
    path = ReferencePath.from_points(*circle(R, N))
    v, i = 10.0, 60
    th, r = i * CHORD_ANGLE, R - offset
    err = tracking_error(path, r * math.cos(th), r * math.sin(th), th + math.pi / 2.0,
                         v, 0.0, v / r)
    assert err.e_y == pytest.approx(offset, rel=1e-3)
    assert abs(err.e_phi) < 1e-3
    assert err.s_dot == pytest.approx(v * R / r, rel=1e-3)
    assert abs(err.e_phi_dot) < 1e-3 * v / R
    assert err.curvature == pytest.approx(1.0 / R, rel=1e-9)


def test_heading_wrap_near_pi():
    # path heading pi - 0.01, vehicle yaw -pi + 0.01: yaw - phi_ref = -2 pi + 0.02 -> 0.02
    k = np.arange(11.0)
    h = math.pi - 0.01
    path = ReferencePath.from_points(k * math.cos(h), k * math.sin(h))
    err = tracking_error(path, 5.0 * math.cos(h), 5.0 * math.sin(h), -math.pi + 0.01, 5.0, 0.0, 0.0)
    assert err.e_phi == pytest.approx(0.02, abs=1e-12)
    assert err.e_y == pytest.approx(0.0, abs=1e-12)
    h = -math.pi + 0.01
    path = ReferencePath.from_points(k * math.cos(h), k * math.sin(h))
    err = tracking_error(path, 5.0 * math.cos(h), 5.0 * math.sin(h), math.pi - 0.01, 5.0, 0.0, 0.0)
    assert err.e_phi == pytest.approx(-0.02, abs=1e-12)


def test_heading_error_wraps_on_a_path_that_circles_twice():
    path = ReferencePath.from_points(*circle(R, 2 * N, turns=2.0))
    assert path.heading[-1] - path.heading[0] == pytest.approx(4.0 * math.pi, abs=1e-9)
    # second lap, vehicle at angle 0.3 rad with yaw 0.3 + pi/2 - 0.05: unwrapped phi_ref there is
    # 0.3 + pi/2 + 2 pi, the error is still -0.05
    th = 0.3
    err = tracking_error(path, R * math.cos(th), R * math.sin(th), th + math.pi / 2.0 - 0.05,
                         10.0, 0.0, 0.5, s_hint=path.length / 2.0 + R * th, window=3.0)
    assert err.s > path.length / 2.0
    assert err.e_phi == pytest.approx(-0.05, abs=1e-4)  # + interpolation error ~ 1e-5


def test_wrap_to_pi():
    assert wrap_to_pi(3.0 * math.pi / 2.0) == pytest.approx(-math.pi / 2.0, abs=1e-15)
    assert wrap_to_pi(-0.5) == -0.5
    np.testing.assert_allclose(wrap_to_pi(np.array([3.0 * math.pi / 2.0, -3.0 * math.pi / 2.0, 0.5,
                                                    7.0 * math.pi])),
                               [-math.pi / 2.0, math.pi / 2.0, 0.5, -math.pi], atol=1e-12)


def test_inconsistent_curvature_beyond_its_centre_is_rejected():
    # given kappa = 0.5 1/m (centre 2 m to the left) and the vehicle 3 m left: 1 - kappa e_y < 0
    path = ReferencePath.from_points([0.0, 10.0], [0.0, 0.0], curvature=[0.5, 0.5])
    with pytest.raises(ValueError, match="centre of path curvature"):
        tracking_error(path, 5.0, 3.0, 0.0, 10.0, 0.0, 0.0)


@pytest.mark.parametrize("name", ["x", "y", "yaw", "v_x", "v_y", "yaw_rate"])
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_pose_names_the_argument(name, bad):
    args = {"x": 5.0, "y": 0.0, "yaw": 0.0, "v_x": 10.0, "v_y": 0.0, "yaw_rate": 0.0}
    args[name] = bad
    with pytest.raises(ValueError, match=rf"^{name} is not finite: {bad!r}"):
        tracking_error(straight(), **args)


# --- bad paths ----------------------------------------------------------------------------------

def test_path_error_is_a_value_error():
    assert issubclass(PathError, ValueError)


@pytest.mark.parametrize("x, y, kwargs, message", [
    ([], [], {}, "path has 0 points; at least 2 are needed"),
    ([1.0], [2.0], {}, "path has 1 point; at least 2 are needed"),
    ([0.0, 1.0, 2.0, 3.0], [0.0] * 4, {"min_points": 5},
     "path has 4 points; at least 5 are needed"),
    ([0.0, 1.0, 2.0], [0.0, 1.0], {}, "x has 3 points but y has 2"),
    ([[0.0, 1.0]], [[0.0, 1.0]], {}, "x must be 1-D, got shape (1, 2)"),
    ([0.0, 1.0, 2.0, 3.0, float("nan"), 5.0], [0.0] * 6, {}, "path point 4 is not finite: x=nan"),
    ([0.0, 1.0, 2.0], [0.0, float("inf"), 0.0], {}, "path point 1 is not finite: x=1.0, y=inf"),
    ([0.0, 1.0, 0.0], [0.0, 0.0, 0.0], {},
     "path reverses direction at point 1: points 0 and 2 coincide"),
    ([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], {"curvature": [0.0, 0.1]},
     "curvature has 2 values but the path has 3 points"),
    ([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], {"curvature": [0.0, float("nan"), 0.0]},
     "path curvature at point 1 is not finite: nan"),
    ([0.0, 1.0, 2.0, 3.0], [0.0] * 4, {"curvature": [0.0, 0.1, 0.5, 0.1], "max_abs_curvature": 0.2},
     "path curvature at point 2 is 0.5 1/m, beyond the bound +-0.2 1/m"),
    ([0.0, 1.0, 2.0, 3.0], [0.0] * 4,
     {"curvature": [0.0, -0.1, -0.3, 0.1], "max_abs_curvature": 0.2},
     "path curvature at point 2 is -0.3 1/m, beyond the bound +-0.2 1/m"),
    # geometric curvature is bounded too: the right-angle corner has 0.1414 1/m
    (L_PATH[0], L_PATH[1], {"max_abs_curvature": 0.1}, "path curvature at point 0 is 0.141421 1/m"),
])
def test_bad_paths_name_the_problem(x, y, kwargs, message):
    with pytest.raises(PathError) as info:
        ReferencePath.from_points(x, y, **kwargs)
    assert message in str(info.value)


def test_consecutive_duplicate_points_are_named():
    x = np.arange(30.0)
    x[18] = x[17]
    with pytest.raises(PathError, match=r"path points 17 and 18 coincide \(distance 0.0 m"):
        ReferencePath.from_points(x, np.zeros(30))
    # closer than MIN_SEGMENT_LENGTH = 1e-6 m counts as a duplicate, twice that does not
    x = np.array([0.0, 1.0, 1.0 + 0.5 * MIN_SEGMENT_LENGTH, 2.0])
    with pytest.raises(PathError, match="path points 1 and 2 coincide"):
        ReferencePath.from_points(x, np.zeros(4))
    x[2] = 1.0 + 2.0 * MIN_SEGMENT_LENGTH
    assert ReferencePath.from_points(x, np.zeros(4)).length == pytest.approx(2.0)


def test_path_arrays_are_read_only_copies():
    x = np.linspace(0.0, 10.0, 11)
    path = ReferencePath.from_points(x, np.zeros(11))
    x[3] = 100.0
    assert path.x[3] == 3.0
    for name in ("x", "y", "s", "heading", "curvature"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(path, name)[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        path.x = x


def test_direct_constructor_validates():
    with pytest.raises(PathError, match="increase strictly"):
        ReferencePath(x=[0.0, 1.0, 2.0], y=[0.0, 0.0, 0.0], s=[0.0, 1.0, 1.0],
                      heading=[0.0] * 3, curvature=[0.0] * 3)
    with pytest.raises(PathError, match="curvature_source"):
        ReferencePath(x=[0.0, 1.0], y=[0.0, 0.0], s=[0.0, 1.0], heading=[0.0] * 2,
                      curvature=[0.0] * 2, curvature_source="planner")


# --- curvature_at -------------------------------------------------------------------------------

def test_curvature_at_interpolates_and_clamps():
    path = ReferencePath.from_points([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], curvature=[0.0, 0.1, 0.3])
    assert path.curvature_source == "given"
    assert path.curvature_at(-5.0) == 0.0      # clamped to the first value
    assert path.curvature_at(10.0) == 0.3      # clamped to the last value
    assert path.curvature_at(0.5) == pytest.approx(0.05, abs=1e-15)  # halfway 0 -> 0.1
    s = np.array([[0.25, 1.5, 2.0], [-1.0, 1.0, 3.0]])
    np.testing.assert_allclose(path.curvature_at(s), [[0.025, 0.2, 0.3], [0.0, 0.1, 0.3]],
                               atol=1e-15)


def test_projection_curvature_matches_curvature_at():
    path = ReferencePath.from_points([0.0, 1.0, 2.0], [0.0, 0.0, 0.0], curvature=[0.0, 0.1, 0.3])
    p = path.project(1.75, 0.5)
    assert p.s == pytest.approx(1.75) and p.curvature == pytest.approx(path.curvature_at(1.75))


# --- resample -----------------------------------------------------------------------------------

def test_linear_resample_is_uniform_and_keeps_the_end():
    path = ReferencePath.from_points([0.0, 4.0, 10.3], [0.0, 0.0, 0.0],
                                     curvature=[0.0, 0.04, 0.103])
    r = resample(path, 1.0)
    np.testing.assert_allclose(r.s, list(np.arange(11.0)) + [10.3], atol=1e-12)
    np.testing.assert_allclose(r.x, r.s, atol=1e-12)
    assert r.curvature_source == "given"
    np.testing.assert_allclose(r.curvature, np.interp(r.s, [0, 4, 10.3], [0, 0.04, 0.103]),
                               atol=1e-15)
    # a remainder below spacing/1000 is merged into the last interval, not a 0.5 mm segment
    r = resample(ReferencePath.from_points([0.0, 10.0005], [0.0, 0.0]), 1.0)
    assert r.s.size == 11 and r.s[-1] == pytest.approx(10.0005, abs=1e-12)
    # path shorter than the spacing: its two end points
    r = resample(ReferencePath.from_points([0.0, 0.3], [0.0, 0.0]), 1.0)
    np.testing.assert_allclose(r.s, [0.0, 0.3])


def test_linear_resample_of_a_circle_keeps_its_curvature():
    # Source: 2 m chords, Menger curvature exactly 1/R. Upsampling to 0.5 m puts 3 of 4 new points
    # on straight chords; recomputing Menger curvature from them would give 0 there and ~9/R
    # spikes at the old vertices, so the source curvature is interpolated instead.
    coarse = ReferencePath.from_points(*circle(R, 63))
    r = resample(coarse, 0.5)
    assert r.curvature_source == "geometry"
    np.testing.assert_allclose(r.curvature, 1.0 / R, rtol=1e-9)
    # points stay on the polyline: within the sagitta R (1 - cos(pi/63)) inside the circle
    radius = np.hypot(r.x, r.y)
    assert np.all(radius <= R + 1e-9) and np.all(radius >= R * math.cos(math.pi / 63) - 1e-9)


def test_cubic_resample_of_a_coarse_arc_recovers_the_curvature():
    # half circle R = 30 m with 2 m chords. Cubic spline second derivatives of a sinusoid sampled
    # at step h are exact up to (h/R)^2/12 = 3.7e-4 relative, within the 1e-3 asked, away from
    # the not-a-knot ends (10 m margin).
    radius, n = 30.0, 47
    th = np.linspace(0.0, math.pi, n + 1)
    coarse = ReferencePath.from_points(radius * np.cos(th), radius * np.sin(th))
    r = resample(coarse, 0.25, method="cubic")
    assert r.curvature_source == "spline"
    inner = (r.s > 10.0) & (r.s < r.length - 10.0)
    np.testing.assert_allclose(r.curvature[inner], 1.0 / radius, rtol=1e-3)
    # heading from the spline tangent: pi/2 + polar angle
    np.testing.assert_allclose(r.heading[inner], np.arctan2(r.y, r.x)[inner] + math.pi / 2.0,
                               atol=1e-4)
    # the spline parameter is the source chord length; a source chord of angle dth = pi/47
    # stretches to its arc, by dth / (2 sin(dth/2)), so the new chords are 0.25 times that
    dth = math.pi / n
    np.testing.assert_allclose(np.diff(r.s)[:-1], 0.25 * dth / (2.0 * math.sin(dth / 2.0)),
                               rtol=1e-5)
    assert 0.0 < r.s[-1] - r.s[-2] <= 0.25 + 1e-9
    assert (r.x[-1], r.y[-1]) == pytest.approx((coarse.x[-1], coarse.y[-1]), abs=1e-9)


def test_cubic_resample_of_a_closed_coarse_circle_is_periodic():
    radius, n = 10.0, 63  # 1 m chords: (h/R)^2/12 = 8.4e-4
    coarse = ReferencePath.from_points(*circle(radius, n))
    r = resample(coarse, 0.25, method="cubic")
    assert r.is_closed
    np.testing.assert_allclose(r.curvature, 1.0 / radius, rtol=1e-3)  # ends included: periodic
    assert r.heading[0] == pytest.approx(math.pi / 2.0, abs=1e-9)
    assert r.heading[-1] - r.heading[0] == pytest.approx(2.0 * math.pi, abs=1e-9)


@pytest.mark.parametrize("spacing", [0.0, -1.0, float("nan"), float("inf")])
def test_resample_rejects_bad_spacing(spacing):
    with pytest.raises(ValueError, match="spacing must be positive and finite"):
        resample(straight(), spacing)


def test_resample_rejects_unknown_method_and_huge_outputs():
    with pytest.raises(ValueError, match="method"):
        resample(straight(), 1.0, method="quadratic")
    with pytest.raises(ValueError, match="max_points"):
        resample(straight(), 1e-9)


def test_resample_checks_the_curvature_bound():
    with pytest.raises(PathError, match="beyond the bound"):
        resample(ReferencePath.from_points(*circle(10.0, 63)), 0.5, method="cubic",
                 max_abs_curvature=0.05)


# --- import hygiene -----------------------------------------------------------------------------

def test_module_does_not_import_rclpy():
    code = "import sys, vmpc_ros.core.path; sys.exit('rclpy' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0
