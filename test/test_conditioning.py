"""Path conditioning (vmpc_ros.maps.conditioning) on sparse, noisy test roads.

Reference values: the test roads of `vmpc_ros.sim.roads.map_test_roads`, whose curvature is known
exactly (their curvature profile; the dense centre line integrates it), sampled by
`sparse_vertices` (2-40 m steps, chords within 0.25 m of the road, 2 cm noise per coordinate);
circles in closed form. Bounds: the figures measured on these seeds with a margin (stated at
each assertion); the targets of the project are 0.10 m and 10 % of the curvature.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import load_controller
from vmpc_ros.core.path import PathError, ReferencePath
from vmpc_ros.maps.conditioning import condition, min_turning_radius
from vmpc_ros.sim.closed_loop import run_closed_loop
from vmpc_ros.sim.multibody import MultiBodyPlant
from vmpc_ros.sim.roads import map_test_roads, road_from_segments, sparse_vertices

ROADS = map_test_roads()
END = 15.0  # m: "away from the ends": the natural spline's curvature goes to 0 at its ends


def truth_of(name: str) -> ReferencePath:
    return road_from_segments(ROADS[name], spacing=0.05)


def compare(truth: ReferencePath, path: ReferencePath) -> tuple[float, float]:
    """Largest distance of the conditioned points from the true road (m), and the largest
    curvature error away from the ends as a fraction of the road's peak |curvature|."""
    proj = [truth.project(a, b) for a, b in zip(path.x, path.y)]
    dist = max(p.distance for p in proj)
    s = np.array([p.s for p in proj])
    k_true = np.array([p.curvature for p in proj])
    inner = (s > END) & (s < truth.length - END)
    err = np.abs(path.curvature[inner] - k_true[inner]).max()
    return dist, float(err / np.abs(truth.curvature).max())


@pytest.mark.parametrize("name, seed, k_bound", [
    # measured (seeds 0-9): arc up to 10 %, clothoids up to 11 %, roundabout 14-19 % of the peak
    # (at its 10 m curvature reversals, where the vertices are 4-5 m apart)
    ("arc", 0, 0.10), ("arc", 1, 0.10), ("clothoids", 0, 0.12), ("clothoids", 1, 0.12),
    ("roundabout", 0, 0.20), ("roundabout", 2, 0.20),
])
def test_sparse_noisy_roads_are_recovered(name, seed, k_bound):
    truth = truth_of(name)
    x, y = sparse_vertices(truth, np.random.default_rng(seed))
    steps = np.hypot(np.diff(x), np.diff(y))
    assert steps.min() > 1.9 and steps.max() < 40.1  # the sampling is as sparse as stated
    c = condition(x, y)
    assert c.max_deviation <= 0.10  # the tolerance, by construction
    # every vertex is within the tolerance of the result (distance to the polyline)
    assert max(c.path.project(a, b).distance for a, b in zip(x, y)) <= 0.10
    dist, k_err = compare(truth, c.path)
    assert dist <= 0.11   # measured 0.05-0.107 m over seeds 0-9
    assert k_err <= k_bound
    # the report: the largest curvature is the road's peak within the bound above
    peak = float(np.abs(truth.curvature).max())
    assert c.max_abs_curvature == pytest.approx(peak, rel=k_bound)
    assert c.path.curvature_source == "spline"
    assert np.diff(c.path.s).max() <= 0.51  # 0.5 m steps of the fitted arc length


@pytest.mark.parametrize("lam", [0.3, 40.0, 5e4])
def test_the_banded_fit_is_scipys_smoothing_spline(lam):
    # scipy's make_smoothing_spline minimises sum w_i (z_i - f(u_i))^2 + lam int f''^2, the
    # objective of step 2: an independent implementation of the same spline
    from scipy.interpolate import make_smoothing_spline

    from vmpc_ros.maps.conditioning import _Reinsch
    rng = np.random.default_rng(1)
    u = np.cumsum(np.r_[0.0, rng.uniform(2.0, 40.0, 30)])
    p = np.column_stack((u + rng.normal(0, 0.3, u.size), 20 * np.sin(u / 60.0)))
    g = _Reinsch(u, p).fit(lam)
    w = np.r_[0.5 * (u[1] - u[0]), 0.5 * (u[2:] - u[:-2]), 0.5 * (u[-1] - u[-2])]
    for j in (0, 1):
        expected = make_smoothing_spline(u, p[:, j], w=w, lam=lam)(u)
        np.testing.assert_allclose(g[:, j], expected, atol=1e-7 * (1 + np.abs(expected).max()))


def test_noise_free_circle_stays_round_and_closed():
    # vertices at irregular angles (chords 2-6 m, within 0.25 m of the arc) on a closed circle
    # of radius 18 m: the loop stays closed, the curvature is 1/18 everywhere (the padded fit
    # has no ends), positions on the circle
    rng = np.random.default_rng(3)
    a = np.cumsum(rng.uniform(2.0 / 18, 6.0 / 18, 60))
    a = np.append(a[a < 2 * math.pi - 2.0 / 18], a[0] + 2 * math.pi)
    x, y = 18.0 * np.cos(a), 18.0 * np.sin(a)
    c = condition(x, y)
    p = c.path
    assert c.closed and p.is_closed
    assert p.x[-1] == p.x[0] and p.y[-1] == p.y[0]
    # smoothing to half the tolerance pulls the circle in by up to 0.05 m (measured 0.048 m);
    # the curvature is then within 1 % (measured)
    np.testing.assert_allclose(np.hypot(p.x, p.y), 18.0, atol=0.06)
    np.testing.assert_allclose(p.curvature, 1 / 18, rtol=0.02)
    # continuous heading across the seam: the last (shorter) step turns at the rate of any
    # other, 1/18 rad/m
    rate = np.diff(p.heading) / np.diff(p.s)
    assert (rate[-1] == pytest.approx(1 / 18, rel=0.02)
            and rate[0] == pytest.approx(1 / 18, rel=0.02))
    assert p.heading[-1] - p.heading[0] == pytest.approx(2 * math.pi, abs=0.01)


def test_closed_noisy_ring_keeps_its_radius():
    rng = np.random.default_rng(5)
    a = np.cumsum(rng.uniform(0.15, 0.35, 40))
    a = a[a < 2 * math.pi - 0.15]
    a = np.append(a, a[0] + 2 * math.pi)
    x = 15.0 * np.cos(a) + rng.normal(0, 0.02, a.size)
    y = 15.0 * np.sin(a) + rng.normal(0, 0.02, a.size)
    x[-1], y[-1] = x[0], y[0]
    c = condition(x, y)
    assert c.closed and c.path.is_closed and c.max_deviation <= 0.10
    # the systematic deviation is held to half the tolerance (0.05 m), the noise adds to it
    # (measured 0.056 m)
    np.testing.assert_allclose(np.hypot(c.path.x, c.path.y), 15.0, atol=0.07)
    np.testing.assert_allclose(c.path.curvature, 1 / 15, rtol=0.10)


def test_a_kink_is_kept_within_tolerance_and_too_tight_is_refused(chassis):
    # a 90 degree corner of 50 m legs with vertices every 10 m: the smooth curve must stay
    # within 0.1 m of the corner vertex and of its neighbours 10 m away, so it turns 90 degrees
    # within about 20 m with a peak curvature well above the mean 1.57 / 20 (measured radius
    # 2.1 m): tighter than the chassis can steer (L / tan(delta_max) = 1.6 / tan(0.45) = 3.31 m)
    x = np.r_[np.arange(0.0, 50.0, 10.0), np.full(6, 50.0)]
    y = np.r_[np.zeros(5), np.arange(0.0, 60.0, 10.0)]
    c = condition(x, y)
    assert c.max_deviation <= 0.10
    assert c.max_abs_curvature > 1.0 / 3.31
    r_min = min_turning_radius(chassis.wheelbase, chassis.max_steer_angle)
    assert r_min == pytest.approx(1.6 / math.tan(0.45), rel=1e-12)
    with pytest.raises(PathError, match=r"path curvature \(spline\) at point \d+ \(x=49\.\d+, "
                                        r"y=-?0\.\d+, s=50\.\d m\) bends with radius 2\.\d+ m.*"
                                        r"radius 3\.31 m"):
        condition(x, y, max_abs_curvature=1.0 / r_min)
    # with a looser tolerance the corner can be rounded: 5 m of tolerance -> R ~ 12 m
    wide = condition(x, y, tolerance=5.0, max_abs_curvature=1.0 / r_min)
    assert wide.max_deviation <= 5.0 and wide.max_abs_curvature < 1.0 / r_min


def test_bad_vertices_name_the_problem():
    with pytest.raises(PathError, match="vertex 1 is not finite"):
        condition([0.0, math.nan, 2.0], [0.0, 0.0, 0.0])
    with pytest.raises(PathError, match="vertices 1 and 2 coincide"):
        condition([0.0, 1.0, 1.0, 3.0], [0.0, 0.0, 0.0, 0.0])
    with pytest.raises(PathError, match="at least 2"):
        condition([0.0], [0.0])
    with pytest.raises(PathError, match="tolerance must be positive"):
        condition([0.0, 1.0], [0.0, 0.0], tolerance=0.0)
    two = condition([0.0, 10.0], [0.0, 0.0])  # a straight segment
    np.testing.assert_allclose(two.path.y, 0.0, atol=1e-12)
    assert two.path.length == pytest.approx(10.0) and two.max_abs_curvature == 0.0


def test_geometry_is_checked_whatever_the_claimed_curvature():
    # 90 degree steps of 1 m claiming zero curvature: Menger radius sqrt(2)/2 m at each step
    x = [0.0, 1.0, 1.0, 2.0, 2.0, 3.0]
    y = [0.0, 0.0, 1.0, 1.0, 2.0, 2.0]
    with pytest.raises(PathError, match=r"point 1 \(x=1\.000, y=0\.000, s=1\.0 m\) bends with "
                                        r"radius 0\.707 m.*curvature given there is 0 1/m"):
        ReferencePath.from_points(x, y, curvature=np.zeros(6), max_abs_curvature=1.0)
    # without a bound nothing is checked (a caller's own polyline)
    ReferencePath.from_points(x, y, curvature=np.zeros(6))


@pytest.mark.parametrize("name", list(ROADS))
def test_chassis_tracks_the_conditioned_road_at_15_kmh(name, chassis, controller_file):
    # the Section 5 chassis on the multi-body plant; measured max |e_y| 0.005 (arc),
    # 0.003 (clothoids), 0.040 m (roundabout) against the reference, 0.066-0.088 m against the
    # true road (the reference itself is up to 0.1 m off it; map_bench --track)
    truth = truth_of(name)
    c = condition(*sparse_vertices(truth, np.random.default_rng(0)))
    ctl = load_controller(controller_file, "vmpc")
    trace = run_closed_loop(PathTrackingController(chassis, ctl), MultiBodyPlant(chassis),
                            c.path, 15 / 3.6)
    assert trace.completed, trace.outcome
    assert np.abs(trace.lateral_error).max() <= 0.10
    off_road = max(truth.project(a, b).distance for a, b in zip(trace.x[::5], trace.y[::5]))
    assert off_road <= 0.15
