"""vmpc-eval on map roads (test/maps) and its reference file; one-line refusals (exit 2).

Reference values: the loader itself (vmpc_ros.maps.reference, the same as path_server's) for
the reference file; the curvature profile's closed form v = min(cap, sqrt(a_lat / |kappa|)) in
the steady part of an arc.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vmpc_ros.maps.reference import RoadSource, load_reference
from vmpc_ros.maps.route import parse_route

BIN = Path(sys.executable).parent
MAPS = Path(__file__).resolve().parent / "maps"


def run(*args, timeout=600):
    return subprocess.run([str(BIN / "vmpc-eval"), *args], capture_output=True, text=True,
                          timeout=timeout)


def test_eval_on_a_commonroad_route_with_the_curvature_profile(tmp_path):
    out = tmp_path / "out"
    route = "1001,1002,1003,1004,1005"
    proc = run("--map", str(MAPS / "test_network.xml"), "--route", route, "--vehicle", "chassis",
               "--speed-kmh", "20", "--speed-profile", "curvature", "--max-lateral-accel", "1.0",
               "--plant", "st", "--controller", "vmpc", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert "commonroad road 'test_network', lanelets 1001,1002,1003,1004,1005" in proc.stderr
    runs = json.loads((out / "metrics.json").read_text())
    assert len(runs) == 1 and runs[0]["completed"] and runs[0]["speed_kmh"] == "profile"
    assert runs[0]["max_abs_lateral_error_m"] < 0.10
    data = np.genfromtxt(out / "test_network_reference.csv", delimiter=",", names=True)
    assert data.dtype.names == ("x", "y", "s", "kappa", "v")
    ref = load_reference(RoadSource(str(MAPS / "test_network.xml"), parse_route(route)))
    np.testing.assert_allclose(data["x"], ref.scenario.path.x, atol=1e-6)
    np.testing.assert_allclose(data["kappa"], ref.scenario.path.curvature, rtol=1e-7, atol=1e-12)
    # the cap 20 km/h on the straights; sqrt(1.0 * 15) = 3.87 m/s on the R 15 m arc (1004)
    assert data["v"].max() == pytest.approx(20 / 3.6, rel=1e-7)
    on_arc = np.abs(np.abs(data["kappa"]) - 1 / 15) < 0.002
    np.testing.assert_allclose(data["v"][on_arc],
                               np.sqrt(1.0 / np.abs(data["kappa"][on_arc])), rtol=1e-6)
    assert math.sqrt(15.0) == pytest.approx(np.median(data["v"][on_arc]), rel=0.05)


def test_eval_csv_road_writes_its_reference_without_v(tmp_path):
    s = np.arange(0.0, 80.0, 8.0)  # sparse: every 8 m
    road = tmp_path / "sparse.csv"
    road.write_text("x,y\n" + "\n".join(f"{a:.3f},{0.02 * a:.3f}" for a in s) + "\n")
    out = tmp_path / "out"
    proc = run("--path-file", str(road), "--speed-kmh", "15", "--plant", "st",
               "--controller", "vmpc", "--vehicle", "chassis", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    data = np.genfromtxt(out / "sparse_reference.csv", delimiter=",", names=True)
    assert data.dtype.names == ("x", "y", "s", "kappa")
    assert np.diff(data["s"]).max() <= 0.51  # conditioned: 0.5 m samples
    np.testing.assert_allclose(data["kappa"], 0.0, atol=1e-9)  # a straight line stays straight


@pytest.mark.parametrize("args, words", [
    (["--map", str(MAPS / "test_network.osm"), "--route-start", "1001", "--route-goal", "1010",
      "--map-origin", "49.0,8.4", "--speed-kmh", "15"], "no route from lanelet 1001 to 1010"),
    (["--map", str(MAPS / "test_network.xml"), "--speed-kmh", "15"],
     "give either a lanelet id list or a start and a goal"),
    (["--map", str(MAPS / "test_network.xml"), "--route", "1001,1004", "--speed-kmh", "15"],
     "lanelet 1004 is not a successor of lanelet 1001"),
    (["--map", str(MAPS / "test_network.xml"), "--route", "1001", "--speed-profile",
      "curvature"], "--speed-profile curvature needs one --speed-kmh"),
    (["--map", str(MAPS / "make_test_maps.py"), "--route", "1", "--speed-kmh", "15"],
     "unknown map format"),
    (["--scenario", "highway", "--route", "1001"], "are for --map roads"),
    # a vehicle with a 15.9 m minimum turning radius (test/maps/wide_turner.yaml) cannot
    # take the R 12 m arc of lanelet 1006
    (["--map", str(MAPS / "test_network.xml"), "--route", "1001,1002,1003,1006",
      "--speed-kmh", "15", "--vehicle", str(MAPS / "wide_turner.yaml")], "bends with radius"),
])
def test_eval_bad_map_input_exits_2_with_one_line(tmp_path, args, words):
    out = tmp_path / "out"
    proc = run(*args, "--out", str(out))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], proc.stderr
    assert not out.exists()
