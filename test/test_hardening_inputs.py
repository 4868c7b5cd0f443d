"""Hostile inputs at the edges of the graph (issue 13): what path_server reads. Reference
values: the bounds in vmpc_ros.core.path (MAX_ABS_COORDINATE = 1e8 m)."""

import pytest

from vmpc_ros.nodes.path_server import PARAMS, RoadError, load_road


def road_values(road: str) -> dict:
    """path_server's default parameters with this road at 5 m/s, used as it stands (no
    conditioning: the refusal is at the points themselves)."""
    return {**{p.name: p.default for p in PARAMS}, "road": road, "speed": 5.0,
            "condition": False}


def test_path_server_refuses_a_csv_road_with_a_non_physical_coordinate(tmp_path):
    csv = tmp_path / "far.csv"
    csv.write_text("x,y\n0,0\n1,0\n2,0\n3,1e300\n")
    with pytest.raises(RoadError, match=r"path point 3 is not a physical map coordinate: "
                                        r"x=3.0, y=1e\+300 m"):
        load_road(road_values(str(csv)))
    csv.write_text("x,y\n0,0\n1,0\n2,0\n3,1e7\n")   # far, but a place on Earth
    assert load_road(road_values(str(csv))).path.x.size == 4
