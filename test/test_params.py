"""Parameter files: the shipped YAMLs load, and every kind of bad value is named in the error."""

import math

import pytest
import yaml

from vmpc_ros.core.params import (ConfigError, controller_from_mapping, load_controller,
                                  load_vehicle, vehicle_from_mapping)

from conftest import CONFIG


def test_table_1_sedan(sedan):
    # paper Table 1 with the errata (GUIDE.md section 1)
    assert sedan.mass == 1903.0 and sedan.yaw_inertia == 4175.0
    assert sedan.cg_to_front_axle == 1.232 and sedan.cg_to_rear_axle == 1.468
    assert sedan.wheelbase == pytest.approx(2.7)
    assert sedan.cornering_stiffness_front == 58228.0
    assert sedan.cornering_stiffness_rear == 49223.0
    assert sedan.cg_height == 0.46


def test_chassis_platform_is_plausible(chassis):
    # Section 5: 2340 x 1320 mm; the wheelbase and track must fit inside the body
    assert chassis.wheelbase < 2.34 and chassis.track_width_front < 1.32
    # yaw inertia of a uniform box of the body's footprint: m (L^2 + W^2) / 12
    assert chassis.yaw_inertia == pytest.approx(chassis.mass * (2.34**2 + 1.32**2) / 12, rel=0.01)


def test_table_2_controller(controller_file):
    c = load_controller(controller_file)
    assert c.name == "vmpc" and c.control_horizon == 10 and c.control_period == 0.02
    assert c.schedule.num_steps == 25


def vehicle_tree():
    return yaml.safe_load((CONFIG / "vehicle_sedan.yaml").read_text())


def controller_tree():
    return yaml.safe_load((CONFIG / "controller.yaml").read_text())


@pytest.mark.parametrize("key, value, words", [
    ("mass", -5.0, ["mass", "-5.0", "out of range", "kg"]),
    ("yaw_inertia", "heavy", ["yaw_inertia", "'heavy'", "not a number"]),
    ("max_steer_angle", 2.0, ["max_steer_angle", "2.0", "[0.01, 1.2]"]),
    ("cornering_stiffness_rear", math.nan, ["cornering_stiffness_rear", "nan"]),
    ("cg_height", True, ["cg_height", "True", "not a number"]),
])
def test_bad_vehicle_value_is_named(key, value, words):
    tree = vehicle_tree()
    tree[key] = value
    with pytest.raises(ConfigError) as exc:
        vehicle_from_mapping(tree, "vehicle_sedan.yaml")
    for w in words:
        assert w in str(exc.value)


def test_missing_and_unknown_vehicle_keys():
    tree = vehicle_tree()
    del tree["mass"]
    with pytest.raises(ConfigError, match="missing key mass"):
        vehicle_from_mapping(tree)
    tree = vehicle_tree()
    tree["masss"] = 1.0
    with pytest.raises(ConfigError, match="unknown key masss"):
        vehicle_from_mapping(tree)


@pytest.mark.parametrize("path, value, words", [
    (("weights", "steer_increment"), 0.0, ["weights.steer_increment", "(0, 1e+12]"]),
    (("limits", "heading_error"), 4.0, ["limits.heading_error", "4.0", "rad"]),
    (("control_horizon",), 2.5, ["control_horizon", "not an integer"]),
    (("control_horizon",), 30, ["control_horizon = 30 exceeds the 25 prediction steps"]),
    (("model", "min_speed"), 0.0, ["model.min_speed", "[0.1, 10]"]),
    (("solver", "polish"), "yes", ["solver.polish", "'yes'"]),
    (("schedule",), "fast", ["schedule = 'fast'", "vmpc, mpc, mpc_long"]),
    (("weights", "outputs"), "per_hour", ["weights.outputs = 'per_hour'", "per_point, per_time"]),
    (("reference", "heading_error"), "yaw", ["reference.heading_error = 'yaw'"]),
])
def test_bad_controller_value_is_named(path, value, words):
    tree = controller_tree()
    node = tree
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    with pytest.raises(ConfigError) as exc:
        controller_from_mapping(tree, where="controller.yaml")
    for w in words:
        assert w in str(exc.value)


@pytest.mark.parametrize("segments, words", [
    ([], ["non-empty list"]),
    ([{"count": 3, "dt": 0.02}], ["expected keys count, dt, hold"]),
    ([{"count": 0, "dt": 0.02, "hold": "zoh"}], ["count = 0", "out of range"]),
    ([{"count": 3, "dt": -0.1, "hold": "zoh"}], ["dt = -0.1"]),
    ([{"count": 3, "dt": 0.1, "hold": "soh"}], ["hold = 'soh'", "zoh, foh"]),
])
def test_bad_schedule_is_named(segments, words):
    tree = controller_tree()
    tree["schedules"]["vmpc"] = segments
    with pytest.raises(ConfigError) as exc:
        controller_from_mapping(tree)
    for w in words:
        assert w in str(exc.value)


def test_a_schedule_may_carry_its_own_control_horizon(controller_file):
    c = load_controller(controller_file, "vmpc_nc16")
    assert c.control_horizon == 16 and c.schedule == load_controller(controller_file).schedule
    tree = controller_tree()
    tree["schedules"]["vmpc_nc16"]["control_horizon"] = 40
    with pytest.raises(ConfigError, match="control_horizon = 40 exceeds the 25 prediction steps"):
        controller_from_mapping(tree, "vmpc_nc16")
    tree["schedules"]["vmpc_nc16"] = {"steps": [], "horizon": 3}
    with pytest.raises(ConfigError, match="expected a list of segments or the keys steps"):
        controller_from_mapping(tree, "vmpc_nc16")


def test_first_step_must_be_the_control_period():
    tree = controller_tree()
    tree["schedules"]["vmpc"][0]["dt"] = 0.05
    with pytest.raises(ConfigError, match=r"first step of the schedule \(0.05 s\) must equal "
                                          r"control_period \(0.02 s\)"):
        controller_from_mapping(tree)


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_vehicle(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("mass: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_vehicle(bad)
    bad.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping at the top level"):
        load_vehicle(bad)
