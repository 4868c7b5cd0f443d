"""Writes test/maps/heldout_country.csv: a held-out road for the high speed band (never used by
vmpc-tune, which tunes on the built-in roads only). Run from the repository root:

    .venv/bin/python test/maps/make_heldout_road.py

A two-lane country road of 1.25 km, driven at 90 and 110 km/h (clothoids and arcs, curvature
piecewise linear in arc length; positive = left):

    s [m]    0-100  100-160       160-310  310-370        370-470           470-570
    kappa    0      0 -> 1/350    1/350    1/350 -> 0      0                 0 -> -1/220
    s [m]    570-690  690-830             830-950  950-1010    1010-1250
    kappa    -1/220   -1/220 -> +1/300    1/300    1/300 -> 0  0

A gentle left bend, a right bend tighter than the highway's tightest (R 220 m: 4.2 m/s^2 at
110 km/h), reversing through a 140 m clothoid into a left bend (R 300 m). Columns x, y, kappa
every 0.5 m; run it as it stands (`--no-condition`), the geometry is exact.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from vmpc_ros.sim.roads import Segment, road_from_segments  # noqa: E402

SEGMENTS = [
    Segment(100.0, 0.0, 0.0),
    Segment(60.0, 0.0, 1 / 350), Segment(150.0, 1 / 350, 1 / 350), Segment(60.0, 1 / 350, 0.0),
    Segment(100.0, 0.0, 0.0),
    Segment(100.0, 0.0, -1 / 220), Segment(120.0, -1 / 220, -1 / 220),
    Segment(140.0, -1 / 220, 1 / 300),
    Segment(120.0, 1 / 300, 1 / 300), Segment(60.0, 1 / 300, 0.0),
    Segment(240.0, 0.0, 0.0),
]


def main() -> None:
    path = road_from_segments(SEGMENTS, spacing=0.5)
    with open(HERE / "heldout_country.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x", "y", "kappa"])
        for x, y, k in zip(path.x, path.y, path.curvature):
            w.writerow([f"{x:.4f}", f"{y:.4f}", f"{k:.7f}"])


if __name__ == "__main__":
    main()
