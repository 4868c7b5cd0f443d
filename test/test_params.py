"""Parameter files: the shipped YAMLs load, and every kind of bad value is named in the error."""

import math
import re
from pathlib import Path

import pytest
import yaml

from conftest import CONFIG
from vmpc_ros.core.params import (
    ConfigError,
    controller_from_mapping,
    load_controller,
    load_vehicle,
    vehicle_from_mapping,
)


def test_table_1_sedan(sedan):
    # paper Table 1, the yaw inertia in kg m^2 (the table prints N m^2), stiffnesses per tire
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
    c = load_controller(controller_file, "vmpc")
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
    tree["schedule"] = "vmpc"  # Table 2's schedule, whose N_c is the top-level control_horizon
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
        controller_from_mapping(tree, "vmpc")
    for w in words:
        assert w in str(exc.value)


def test_a_bad_schedule_is_named_when_another_one_is_picked():
    """Every entry of `schedules` is checked: the file is refused whichever one is picked."""
    tree = controller_tree()
    tree["schedules"]["vmpc"][0]["count"] = 0
    with pytest.raises(ConfigError, match=r"schedules\.vmpc\[0\]: count = 0 is out of range"):
        controller_from_mapping(tree, "mpc")

def test_a_schedule_may_carry_its_own_control_horizon(controller_file):
    c = load_controller(controller_file, "vmpc_nc16")
    assert (c.control_horizon == 16
            and c.schedule == load_controller(controller_file, "vmpc").schedule)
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
        controller_from_mapping(tree, "vmpc")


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


def test_actuator_keys_are_optional_and_validated(sedan_actuated):
    # the sedan file carries the estimates; a file without the keys gets 0 (= not modelled)
    assert sedan_actuated.steer_time_constant == 0.05 and sedan_actuated.steer_dead_time == 0.0
    tree = vehicle_tree()
    for key in ("steer_time_constant", "steer_dead_time", "max_lateral_accel", "max_lateral_jerk"):
        tree.pop(key)
    bare = vehicle_from_mapping(tree, "bare.yaml")
    assert (bare.steer_time_constant, bare.steer_dead_time, bare.max_lateral_accel,
            bare.max_lateral_jerk) == (0.0, 0.0, 0.0, 0.0)
    assert bare.steer_bounds_at(30.0) == (bare.max_steer_angle, bare.max_steer_rate)
    tree["steer_dead_time"] = 0.9
    with pytest.raises(ConfigError,
                       match=r"bare.yaml: steer_dead_time = 0.9 is out of range \[0, 0.5\] s"):
        vehicle_from_mapping(tree, "bare.yaml")


def test_speed_dependent_steering_bounds_closed_form(sedan_actuated):
    v = sedan_actuated
    # K_us = m / L (l_r / (2 C_f) - l_f / (2 C_r)) (Rajamani eq. 3.15, C per tire)
    k_us = v.mass / v.wheelbase * (v.cg_to_rear_axle / (2 * v.cornering_stiffness_front)
                                   - v.cg_to_front_axle / (2 * v.cornering_stiffness_rear))
    assert v.understeer_gradient == pytest.approx(k_us, rel=1e-12)
    speed = 100 / 3.6
    gain = v.wheelbase / speed**2 + max(k_us, 0.0)
    angle, rate = v.steer_bounds_at(speed)
    assert (angle == pytest.approx(gain * 9.0, rel=1e-12)
            and angle == pytest.approx(0.0321, abs=1e-4))
    assert rate == pytest.approx(gain * 50.0, rel=1e-12)
    # at walking pace the static limits bind
    assert v.steer_bounds_at(1.0) == (v.max_steer_angle, v.max_steer_rate)


def test_speed_scheduled_horizon_parses_and_checks_its_bands(controller_file):
    tree = controller_tree()
    tree["schedules"]["banded"] = {"by_speed": [
        {"up_to": 10.0, "control_horizon": 20,
         "steps": [{"count": 25, "dt": 0.02, "hold": "zoh"}]},
        {"up_to": 45.0, "control_horizon": 16,
         "steps": [{"count": 12, "dt": 0.02, "hold": "zoh"},
                   {"count": 13, "dt": 0.1, "hold": "foh"}]},
    ]}
    c = controller_from_mapping(tree, "banded")
    assert [b.up_to for b in c.bands] == [10.0, 45.0]
    assert [b.control_horizon for b in c.bands] == [20, 16]
    assert c.schedule == c.bands[0].schedule and c.control_horizon == 20
    tree["schedules"]["banded"]["by_speed"][1]["up_to"] = 30.0
    with pytest.raises(ConfigError, match=r"must increase and the last reach model.max_speed"):
        controller_from_mapping(tree, "banded")
    tree["schedules"]["banded"]["by_speed"][1] = {"up_to": 45.0, "steps": []}
    with pytest.raises(ConfigError,
                       match=r"by_speed\[1\]: expected keys up_to, control_horizon, steps"):
        controller_from_mapping(tree, "banded")


def test_a_speed_band_may_carry_its_own_weights(controller_file):
    # by_speed[i].weights: any of the four global keys; the others stay the file's weights
    tree = controller_tree()
    band = tree["schedules"]["vmpc_speed"]["by_speed"][1]
    band["weights"] = {"steer_increment": 1500.0, "lateral_error": 30}
    c = controller_from_mapping(tree, "vmpc_speed", "my.yaml")
    low, high = c.bands
    assert low.weights == () and high.weights == (("weight_steer_increment", 1500.0),
                                                  ("weight_lateral_error", 30.0))
    assert high.weights_of(c) == {"weight_lateral_error": 30.0, "weight_heading_error": 100.0,
                                  "weight_steer_increment": 1500.0, "weight_slack": 1000.0}
    assert low.weights_of(c)["weight_steer_increment"] == c.weight_steer_increment == 200.0
    # the global keys' specs: file, key, value and range in the message
    band["weights"] = {"steer_increment": 0.0}
    with pytest.raises(ConfigError, match=re.escape(
            "my.yaml: schedules.vmpc_speed.by_speed[1]: weights.steer_increment = 0.0 is out "
            "of range (0, 1e+12] 1/rad^2")):
        controller_from_mapping(tree, "vmpc_speed", "my.yaml")
    band["weights"] = {"outputs": "per_time"}
    with pytest.raises(ConfigError, match=re.escape(
            "my.yaml: schedules.vmpc_speed.by_speed[1]: unknown key weights.outputs")):
        controller_from_mapping(tree, "vmpc_speed", "my.yaml")
    band["weights"] = [1500.0]
    with pytest.raises(ConfigError, match=r"by_speed\[1\]: weights must be a mapping"):
        controller_from_mapping(tree, "vmpc_speed", "my.yaml")
    # checked whichever schedule is picked (as every entry of schedules is)
    band["weights"] = {"slack": -1.0}
    with pytest.raises(ConfigError, match=r"weights.slack = -1.0 is out of range"):
        controller_from_mapping(tree, "mpc", "my.yaml")


def test_the_shipped_tuned_schedule_changes_only_the_high_band(controller_file):
    # config/controller.yaml's vmpc_speed_tuned: vmpc_speed's low band as it is; the high band
    # as vmpc-tune wrote it (README: 15 x 0.02 s + 9 x 0.23 s, N_c 19, weights of its own)
    default = load_controller(controller_file, "vmpc_speed")
    tuned = load_controller(controller_file, "vmpc_speed_tuned")
    assert tuned.bands[0] == default.bands[0]
    high = tuned.bands[1]
    assert high.up_to == default.bands[1].up_to and high.control_horizon == 19
    assert high.schedule.num_steps == 24
    assert high.schedule.horizon == pytest.approx(15 * 0.02 + 9 * 0.23, abs=1e-12)
    w = high.weights_of(tuned)
    assert w["weight_steer_increment"] == pytest.approx(7229.57, rel=1e-5)
    assert w["weight_lateral_error"] == pytest.approx(2021.24, rel=1e-5)
    # the global weights (and thus the low band's) are the default's
    assert (tuned.weight_steer_increment, tuned.weight_lateral_error) == (200.0, 100.0)


def test_node_default_schedule_is_the_controller_files_default(controller_file):
    # vmpc-eval --controller default evaluates what the node runs without a schedule parameter
    from vmpc_ros.loop.command_loop import STRUCTURAL_DEFAULTS
    assert STRUCTURAL_DEFAULTS["schedule"] == controller_tree()["schedule"]
    assert load_controller(controller_file, STRUCTURAL_DEFAULTS["schedule"]) == \
        load_controller(controller_file)


def test_config_file_lookup(tmp_path, monkeypatch):
    """The one lookup of a named config file (nodes, chassis_sim, the command-line tools)."""
    from vmpc_ros.core.params import config_dir, config_file
    from vmpc_ros.tools.cli import vehicle_file
    monkeypatch.chdir(tmp_path)
    assert config_file("", "controller.yaml") == config_dir() / "controller.yaml"
    assert config_file("  ", "controller.yaml") == config_dir() / "controller.yaml"
    # a bare name that is not in the working directory: the package's config/
    assert config_file("vehicle_chassis.yaml") == config_dir() / "vehicle_chassis.yaml"
    # one that is: the working directory's (relative, as given)
    (tmp_path / "vehicle_chassis.yaml").write_text("x: 1\n")
    assert config_file("vehicle_chassis.yaml") == Path("vehicle_chassis.yaml")
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "v.yaml").write_text("x: 1\n")
    assert config_file("sub/v.yaml") == Path("sub/v.yaml")
    assert config_file(tmp_path / "sub" / "v.yaml") == tmp_path / "sub" / "v.yaml"
    monkeypatch.setenv("HOME", str(tmp_path / "sub"))
    assert config_file("~/v.yaml") == tmp_path / "sub" / "v.yaml"
    # the command line's vehicle names, and any other name as a file
    assert vehicle_file("sedan") == config_dir() / "vehicle_sedan.yaml"
    assert vehicle_file("sub/v.yaml") == Path("sub/v.yaml")


def test_one_param_spec_validates_files_settings_and_node_parameters():
    """ParamSpec.problem / check: the message names the key, the value and the range (with the
    unit); check returns the value as the parameter's type."""
    from vmpc_ros.core.params import ParamSpec
    mass = ParamSpec("mass", None, "total vehicle mass m", "kg", 1.0, 1e5, low_inclusive=False)
    assert mass.problem(1.0) == "mass = 1.0 is out of range (1, 100000] kg"  # exclusive low
    assert mass.problem(math.nextafter(1.0, 2.0)) is None
    assert mass.problem(math.inf) == "mass = inf is out of range (1, 100000] kg"
    assert mass.problem("heavy") == "mass = 'heavy' is not a number"
    assert mass.problem(True) == "mass = True is not a number"
    # an integer literal beyond any float (a YAML file may hold one): a reason, no OverflowError
    assert mass.problem(10 ** 400) == "mass is an integer of 1329 bits: too large a number"
    with pytest.raises(ConfigError, match=r"^v.yaml: mass = 0 is out of range \(1, 100000\] kg$"):
        mass.check(0, "v.yaml")
    assert mass.check(1903, "v.yaml") == 1903.0 and isinstance(mass.check(1903, "v.yaml"), float)
    # an integer: by the flag (no default) or by an int default; 5.0 is the integer 5
    horizon = ParamSpec("control_horizon", None, "N_c", "moves", 1, 200, integer=True)
    assert horizon.problem(2.5) == "control_horizon = 2.5 is not an integer"
    assert horizon.check(5.0, "c.yaml") == 5 and isinstance(horizon.check(5.0, "c.yaml"), int)
    failures = ParamSpec("max_qp_failures", 10, "ticks without a solution", "ticks", 1, 1000)
    assert failures.problem(0) == "max_qp_failures = 0 is out of range [1, 1000] ticks"
    with pytest.raises(ConfigError, match=r"^max_qp_failures = 2.5 is not an integer$"):
        failures.check(2.5)  # no `where`: the problem alone
    # a bool, a string, an unbounded number
    flag = ParamSpec("lockstep", False, "lockstep")
    assert flag.problem(1) == "lockstep must be true or false" and flag.problem(True) is None
    assert ParamSpec("frame_id", "map", "frame").problem("odom") is None
    free = ParamSpec("offset", 0.0, "any finite number")
    assert free.problem(-1e300) is None
    assert free.problem(math.nan) == "offset = nan is not finite"


def test_the_loop_settings_are_their_param_specs():
    """SETTINGS is derived from LoopSettings' fields: the same names and defaults, in order."""
    import dataclasses

    from vmpc_ros.loop.command_loop import SETTINGS, LoopSettings
    fields = dataclasses.fields(LoopSettings)
    assert [s.name for s in SETTINGS] == [f.name for f in fields]
    assert all(getattr(LoopSettings(), s.name) == s.default for s in SETTINGS)
    decel = {s.name: s for s in SETTINGS}["max_decel"]
    assert (decel.unit, decel.low, decel.high) == ("m/s^2", 0.05, 10.0)
    with pytest.raises(ValueError, match=r"^max_decel = 20.0 is out of range \[0.05, 10\] m/s\^2$"):
        LoopSettings().replace(max_decel=20.0)
    with pytest.raises(ValueError, match="unknown setting 'max_decell'"):
        LoopSettings().replace(max_decell=2.0)


def test_the_retunable_node_parameters_carry_the_yaml_keys_ranges(controller_file):
    """retunable_specs: named as ControllerParams' fields, the YAML key's range and unit, the
    loaded value as default."""
    from vmpc_ros.core.params import RETUNABLE, retunable_specs
    params = load_controller(controller_file)
    specs = {s.name: s for s in retunable_specs(params)}
    assert list(specs) == list(RETUNABLE)
    r = specs["weight_steer_increment"]
    assert r.default == params.weight_steer_increment and isinstance(r.default, float)
    assert (r.unit, r.low, r.high, r.low_inclusive) == ("1/rad^2", 0.0, 1e12, False)
    assert r.problem(0.0) == "weight_steer_increment = 0.0 is out of range (0, 1e+12] 1/rad^2"
    h = specs["heading_error_limit"]
    assert (h.low, h.high, h.unit) == (0.001, math.pi, "rad")
