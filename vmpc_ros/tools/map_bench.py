"""Conditioning benchmark: a 5 km road as a sparse and as a dense map polyline.

    .venv/bin/python -m vmpc_ros.tools.map_bench [--length 5000] [--repeat 5] [--seed 0]
                                                  [--json FILE] [--test-roads N]

The road is random but reproducible (--seed): straights, clothoids and arcs of radius 12 to
500 m (`vmpc_ros.sim.roads`), its exact centre line every 0.05 m. Two polylines of it are
conditioned (`vmpc_ros.maps.conditioning.condition`, tolerance 0.10 m, spacing 0.5 m):
"sparse", vertices 2-40 m apart with chords within 0.25 m of the road and 2 cm noise
(`sparse_vertices`), and "dense", vertices 0.5-2 m apart (same noise), as lanelet2 maps drawn
with many nodes give them. Printed per polyline: vertices, conditioning time (median and best
of --repeat runs, wall clock, one process), largest vertex deviation, largest distance of the
reference from the true road, and the largest curvature error more than 15 m from the ends (as
a fraction of the local |kappa| where |kappa| > 1/100 1/m, and absolute). The last line is the
JSON of the figures (also written to --json FILE).

--test-roads N conditions the test roads of `vmpc_ros.sim.roads.map_test_roads` (arc,
clothoids, roundabout), sampled by `sparse_vertices` with seeds 0..N-1, and prints per road
the range over the seeds of the largest distance from the true road and of the largest
curvature error more than 15 m from the ends, as a fraction of the road's peak |kappa|.
--track drives the Section 5 chassis (config/vehicle_chassis.yaml, controller vmpc) at 15 km/h
on the multi-body plant along each test road (seed 0), conditioned and as the raw polyline,
and prints the largest |e_y| against the reference and the largest distance from the true road.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time

import numpy as np

from vmpc_ros.maps.conditioning import condition
from vmpc_ros.sim.roads import Segment, map_test_roads, road_from_segments, sparse_vertices


def random_road(length: float, rng: np.random.Generator) -> list[Segment]:
    segs, total, kappa = [], 0.0, 0.0
    while total < length:
        kind = rng.choice(["straight", "bend"], p=[0.35, 0.65])
        if kind == "straight" or kappa != 0.0:
            if kappa != 0.0:  # back to straight through a clothoid
                segs.append(Segment(float(rng.uniform(10, 40)), kappa, 0.0))
                kappa = 0.0
            segs.append(Segment(float(rng.uniform(20, 150)), 0.0, 0.0))
        else:
            radius = float(np.exp(rng.uniform(math.log(12.0), math.log(500.0))))
            k = rng.choice([-1.0, 1.0]) / radius
            turn = float(rng.uniform(0.3, 2.0))
            segs.append(Segment(float(rng.uniform(10, 40)), 0.0, k))
            segs.append(Segment(turn * radius, k, k))
            kappa = k
        total = sum(s.length for s in segs)
    if kappa != 0.0:
        segs.append(Segment(20.0, kappa, 0.0))
    return segs


def dense_vertices(path, rng, noise=0.02):
    s = np.concatenate(([0.0], np.cumsum(rng.uniform(0.5, 2.0, int(path.length / 0.5) + 2))))
    s = np.append(s[s < path.length - 0.5], path.length)
    x = np.interp(s, path.s, path.x) + rng.normal(0.0, noise, s.size)
    y = np.interp(s, path.s, path.y) + rng.normal(0.0, noise, s.size)
    return x, y


def accuracy(truth, path) -> tuple[float, float, float]:
    step = max(1, path.x.size // 4000)
    proj = [truth.project(a, b) for a, b in zip(path.x[::step], path.y[::step])]
    dist = max(p.distance for p in proj)
    s = np.array([p.s for p in proj])
    k_true = np.array([p.curvature for p in proj])
    k = path.curvature[::step]
    inner = (s > 15.0) & (s < truth.length - 15.0)
    err = np.abs(k - k_true)[inner]
    curved = inner & (np.abs(k_true) > 0.01)
    rel = (float(np.max(np.abs(k - k_true)[curved] / np.abs(k_true[curved])))
           if curved.any() else 0.0)
    return dist, rel, float(err.max())


def test_road_figures(seeds: int) -> dict:
    out = {}
    for name, segments in map_test_roads().items():
        truth = road_from_segments(segments, spacing=0.05)
        peak = float(np.abs(truth.curvature).max())
        dists, errs = [], []
        for seed in range(seeds):
            c = condition(*sparse_vertices(truth, np.random.default_rng(seed)))
            dist, _, absolute = accuracy(truth, c.path)
            dists.append(dist)
            errs.append(absolute / peak)
        out[name] = {"max_distance_from_road_m": [min(dists), max(dists)],
                     "max_curvature_error_of_peak": [min(errs), max(errs)]}
        print(f"test road {name}: off the true road {min(dists):.3f}-{max(dists):.3f} m, "
              f"curvature error {100 * min(errs):.0f}-{100 * max(errs):.0f} % of its peak "
              f"{peak:.4f} 1/m (seeds 0-{seeds - 1})")
    return out


def track_figures() -> dict:
    from vmpc_ros.core.controller import PathTrackingController
    from vmpc_ros.core.params import config_dir, load_controller, load_vehicle
    from vmpc_ros.core.path import ReferencePath
    from vmpc_ros.sim.closed_loop import run_closed_loop
    from vmpc_ros.sim.multibody import MultiBodyPlant
    vehicle = load_vehicle(config_dir() / "vehicle_chassis.yaml")
    params = load_controller(config_dir() / "controller.yaml", "vmpc")
    out = {}
    for name, segments in map_test_roads().items():
        truth = road_from_segments(segments, spacing=0.05)
        x, y = sparse_vertices(truth, np.random.default_rng(0))
        for label, path in (("conditioned", condition(x, y).path),
                            ("raw", ReferencePath.from_points(x, y))):
            tr = run_closed_loop(PathTrackingController(vehicle, params), MultiBodyPlant(vehicle),
                                 path, 15 / 3.6)
            off = max(truth.project(a, b).distance for a, b in zip(tr.x[::5], tr.y[::5]))
            e_y = float(np.abs(tr.lateral_error).max())
            out[f"{name}_{label}"] = {"outcome": tr.outcome, "max_abs_e_y_m": e_y,
                                      "max_distance_from_road_m": off}
            print(f"track {name} {label}: {tr.outcome}, max |e_y| {e_y:.3f} m against the "
                  f"reference, {off:.3f} m from the true road")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="map_bench", description=__doc__.splitlines()[0])
    ap.add_argument("--length", type=float, default=5000.0, help="road length, m")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs per polyline")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the figures to this file")
    ap.add_argument("--test-roads", type=int, default=0, metavar="N",
                    help="also condition the test roads with seeds 0..N-1")
    ap.add_argument("--track", action="store_true",
                    help="also drive the chassis along the test roads (about a minute)")
    args = ap.parse_args(argv)
    if not (args.length >= 100.0 and args.repeat >= 1):
        print("map_bench: error: --length >= 100 m and --repeat >= 1", file=sys.stderr)
        return 2
    rng = np.random.default_rng(args.seed)
    truth = road_from_segments(random_road(args.length, rng), spacing=0.05)
    results = {"road_length_m": truth.length, "seed": args.seed}
    for name, (x, y) in (("sparse", sparse_vertices(truth, rng)),
                         ("dense", dense_vertices(truth, rng))):
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            c = condition(x, y)
            times.append(time.perf_counter() - t0)
        dist, rel, absolute = accuracy(truth, c.path)
        fig = {"vertices": int(x.size), "time_median_s": statistics.median(times),
               "time_best_s": min(times), "max_vertex_deviation_m": c.max_deviation,
               "max_distance_from_road_m": dist, "max_rel_curvature_error": rel,
               "max_abs_curvature_error_per_m": absolute, "points": int(c.path.x.size)}
        results[name] = fig
        print(f"{name}: {fig['vertices']} vertices over {truth.length:.0f} m -> "
              f"{fig['points']} points in {fig['time_median_s'] * 1e3:.0f} ms (median of "
              f"{args.repeat}, best {fig['time_best_s'] * 1e3:.0f} ms); vertex deviation "
              f"{c.max_deviation:.3f} m; off the true road {dist:.3f} m; curvature error "
              f"{100 * rel:.1f} % (where |kappa| > 0.01 1/m), {absolute:.4f} 1/m")
    if args.test_roads > 0:
        results["test_roads"] = test_road_figures(args.test_roads)
    if args.track:
        results["track"] = track_figures()
    text = json.dumps(results)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
