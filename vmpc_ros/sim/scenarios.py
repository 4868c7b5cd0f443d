"""Evaluation scenarios: the built-in roads of the paper's Section 4, and roads from CSV files.

Built-in roads (curvature profiles of clothoids, arcs and straights; `vmpc_ros.sim.roads`):

`double_lane` (the paper's Fig. 4 is not in the text; 440 m, run at 15, 50 and 70 km/h):

    s [m]      0-40   40-70      70-110  110-140   140-170  170-200     200-240  240-270
    kappa      0      0 -> 1/80  1/80    1/80 -> 0  0       0 -> -1/60  -1/60    -1/60 -> 0
    s [m]      270-300  300-325      325-375         375-400      400-440
    kappa      0        0 -> 1/100   1/100 -> -1/100  -1/100 -> 0  0

  A left bend (R 80 m), a tighter right bend (R 60 m) and an S-bend (R 100 m, reversing through a
  60 m clothoid). At 70 km/h the right bend asks 6.3 m/s^2 (the tires leave their linear range
  on the multi-body plant), at 15 km/h the kinematic sideslip l_r / R is 1.4 deg.

`highway` (1680 m, run at 100 and 120 km/h): three turns of increasing curvature,

    straight 150 m | clothoid 80 m to 1/400 | arc 200 m | clothoid 80 m to 0 | straight 150 m |
    clothoid 80 m to -1/300 | arc 200 m | clothoid 80 m to 0 | straight 150 m |
    clothoid 80 m to 1/250 | arc 200 m | clothoid 80 m to 0 | straight 150 m

  Lateral acceleration in the arcs: 1.9 / 2.6 / 3.1 m/s^2 at 100 km/h, 2.8 / 3.7 / 4.4 at 120.

CSV roads: a header row, columns `x` and `y` in metres (map frame), optional `kappa` (1/m; else
computed from geometry), `v` (m/s, a speed profile used when no speed is given) and `s` (m,
ignored: the arc length is the points' chord length; vmpc-eval's `<road>_reference.csv` has
it). Used as it
stands, a CSV road's curvature and its points' own (Menger) curvature must be within 1 1/m;
map roads and conditioned CSV roads are read by `vmpc_ros.maps.reference`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vmpc_ros.core.path import PathError, ReferencePath
from vmpc_ros.errors import VmpcError
from vmpc_ros.sim.roads import Segment, road_from_segments

MIN_CSV_POINTS = 3
MAX_ABS_CURVATURE = 1.0  # 1/m: tighter than a 1 m radius is not a road


class ScenarioError(VmpcError, ValueError):
    """A road file or scenario name is unusable; the message names the problem."""


@dataclass(frozen=True)
class Scenario:
    name: str
    path: ReferencePath
    speeds_kmh: tuple[float, ...]          # the paper's speeds for built-in roads
    speed_profile: np.ndarray | None = None  # m/s at each path point (CSV column v)

    def speed_at(self, s: float) -> float | None:
        if self.speed_profile is None:
            return None
        return float(np.interp(s, self.path.s, self.speed_profile))


def double_lane_segments() -> list[Segment]:
    return [
        Segment(40.0, 0.0, 0.0),
        Segment(30.0, 0.0, 1 / 80), Segment(40.0, 1 / 80, 1 / 80), Segment(30.0, 1 / 80, 0.0),
        Segment(30.0, 0.0, 0.0),
        Segment(30.0, 0.0, -1 / 60), Segment(40.0, -1 / 60, -1 / 60), Segment(30.0, -1 / 60, 0.0),
        Segment(30.0, 0.0, 0.0),
        Segment(25.0, 0.0, 1 / 100), Segment(50.0, 1 / 100, -1 / 100), Segment(25.0, -1 / 100, 0.0),
        Segment(40.0, 0.0, 0.0),
    ]


def highway_segments() -> list[Segment]:
    segs = [Segment(150.0, 0.0, 0.0)]
    for kappa in (1 / 400, -1 / 300, 1 / 250):
        segs += [Segment(80.0, 0.0, kappa), Segment(200.0, kappa, kappa),
                 Segment(80.0, kappa, 0.0), Segment(150.0, 0.0, 0.0)]
    return segs


BUILT_IN = {
    "double_lane": (double_lane_segments, (15.0, 50.0, 70.0)),
    "highway": (highway_segments, (100.0, 120.0)),
}


def built_in(name: str) -> Scenario:
    if name not in BUILT_IN:
        raise ScenarioError(f"unknown scenario {name!r} (choose from {', '.join(BUILT_IN)})")
    segments, speeds = BUILT_IN[name]
    return Scenario(name, road_from_segments(segments()), speeds)


def from_csv(path: str | Path, max_abs_curvature: float | None = MAX_ABS_CURVATURE) -> Scenario:
    """The CSV road as it stands; |kappa| (given or from the geometry) and the points' own
    curvature checked against max_abs_curvature (1/m; None: not checked, for a polyline that
    is conditioned before use)."""
    p = Path(path)
    try:
        with p.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read ({exc.strerror})") from None
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ScenarioError(f"{p}: not a CSV text file ({exc})") from None
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise ScenarioError(f"{p}: empty file (expected a header row with x, y)")
    header = [h.strip() for h in rows[0]]
    if "x" not in header or "y" not in header:
        raise ScenarioError(f"{p}: header {','.join(header)!r} lacks the columns x and y")
    unknown = [h for h in header if h not in ("x", "y", "kappa", "v", "s")]
    if unknown:
        raise ScenarioError(f"{p}: unknown column {unknown[0]!r} (allowed: x, y, kappa, v, s)")
    data = rows[1:]
    if len(data) < MIN_CSV_POINTS:
        raise ScenarioError(f"{p}: {len(data)} points; at least {MIN_CSV_POINTS} are needed")
    values = np.empty((len(data), len(header)))
    for i, row in enumerate(data):
        line = i + 2
        if len(row) != len(header):
            raise ScenarioError(f"{p}: line {line} has {len(row)} fields, the header {len(header)}")
        for j, cell in enumerate(row):
            try:
                values[i, j] = float(cell)
            except ValueError:
                raise ScenarioError(f"{p}: line {line}, column {header[j]}: {cell.strip()!r} "
                                    "is not a number") from None
            if not math.isfinite(values[i, j]):
                raise ScenarioError(f"{p}: line {line}, column {header[j]}: {cell.strip()!r} "
                                    "is not finite")
    col = {h: values[:, j] for j, h in enumerate(header)}
    steps = np.hypot(np.diff(col["x"]), np.diff(col["y"]))
    dup = np.flatnonzero(steps < 1e-6)
    if len(dup):
        raise ScenarioError(f"{p}: lines {dup[0] + 2} and {dup[0] + 3} are the same point "
                            f"({col['x'][dup[0]]:g}, {col['y'][dup[0]]:g})")
    speed = col.get("v")
    if speed is not None and np.any(speed <= 0.0):
        i = int(np.flatnonzero(speed <= 0.0)[0])
        raise ScenarioError(f"{p}: line {i + 2}: speed v = {speed[i]:g} m/s must be positive")
    try:
        road = ReferencePath.from_points(col["x"], col["y"], curvature=col.get("kappa"),
                                         min_points=MIN_CSV_POINTS,
                                         max_abs_curvature=max_abs_curvature)
    except PathError as exc:
        raise ScenarioError(f"{p}: {exc}") from None
    return Scenario(p.stem, road, (), speed_profile=speed)
