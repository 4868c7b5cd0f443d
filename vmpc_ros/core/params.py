"""Vehicle and controller parameters, loaded from YAML and validated in one place.

`ParamSpec` is the one declaration of a parameter (name, default, description, unit, range,
read-only) and its one validation (`problem`, `check`): the YAML keys of the vehicle and
controller files here, the command loop's settings (`vmpc_ros.loop.command_loop.SETTINGS`) and
every node parameter (`vmpc_ros.ros.parameters` derives the rclpy descriptor from it) are
ParamSpecs. Loading checks every key of a file against its table and raises `ConfigError` naming
the file, the key, the value and the allowed range. Values are SI (m, kg, rad, s) unless a key
says otherwise.

Vehicle parameters follow the paper's Table 1, read with two corrections to the printed table:
the yaw inertia is 4175 kg m^2 (printed in N m^2), and the cornering stiffnesses are per tire
(the model of eqs. (2), (10), (11) uses 2 C per axle). Controller parameters follow Table 2
where the paper gives them (N_p, N_s, N_c, T_s, T_l); the weights, limits, output bounds and the
slack bound (Table 2's 0.0148 and why it is not the default) are documented in
config/controller.yaml.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from vmpc_ros.core.schedule import HOLDS, Schedule, Step
from vmpc_ros.errors import VmpcError

HEADING_REFERENCES = ("steady_state", "zero")
# vmpc_ros.core.controller: when a re-linearization runs
RELINEARIZE_TIMINGS = ("after_command", "before_solve")
QP_SOLVERS = ("osqp", "daqp")  # vmpc_ros.core.qp_engines: the engines of the tracking QP
OUTPUT_WEIGHTINGS = ("per_point", "per_time")


class ConfigError(VmpcError, ValueError):
    """A configuration file or mapping is malformed; the message names key, value and range."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter, declared once: the YAML key of a config file, a setting of the command
    loop or a node parameter (whose rclpy descriptor `vmpc_ros.ros.parameters.descriptor`
    derives from it).

    `default` None: no default (a config file must give the key). The kind of value follows
    from the spec: true/false for a bool default; an integer with `integer` or an int default;
    a number for a float default or a range; else any value (a string). `low` and `high` bound
    a number, both inclusive unless `low_inclusive` is False. `choices`: the values a string
    parameter may take. `read_only`: a node parameter set only at start-up."""

    name: str
    default: Any = None
    description: str = ""
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_inclusive: bool = True
    integer: bool = False
    read_only: bool = False
    choices: tuple[str, ...] | None = None

    @property
    def is_bool(self) -> bool:
        return isinstance(self.default, bool)

    @property
    def is_integer(self) -> bool:
        return self.integer or (isinstance(self.default, int) and not self.is_bool)

    @property
    def is_number(self) -> bool:
        return not self.is_bool and (self.is_integer or isinstance(self.default, float)
                                     or self.low is not None or self.high is not None)

    def range_text(self) -> str:
        """`[low, high]` (`(low, high]` with an exclusive low), followed by the unit."""
        lo = "[" if self.low_inclusive else "("
        low = -math.inf if self.low is None else self.low
        high = math.inf if self.high is None else self.high
        return f"{lo}{low:g}, {high:g}]" + (f" {self.unit}" if self.unit else "")

    def problem(self, value: Any) -> str | None:
        """None if `value` is acceptable, else what is wrong with it, naming the parameter, the
        value and (for a number) the allowed range."""
        if self.is_bool:
            return None if isinstance(value, bool) else f"{self.name} must be true or false"
        if self.choices is not None:
            if isinstance(value, str) and value in self.choices:
                return None
            return (f"{self.name} = {value!r} is not one of "
                    f"{', '.join(repr(c) for c in self.choices)}")
        if not self.is_number:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return f"{self.name} = {value!r} is not a number"
        if isinstance(value, int) and abs(value) > 2 ** 63:  # beyond a float's range too
            return f"{self.name} is an integer of {value.bit_length()} bits: too large a number"
        bounded = self.low is not None or self.high is not None
        if not math.isfinite(value) and not bounded:
            return f"{self.name} = {value!r} is not finite"
        if self.is_integer and math.isfinite(value) and not float(value).is_integer():
            return f"{self.name} = {value!r} is not an integer"
        v = float(value)
        below = self.low is not None and (v < self.low or (v == self.low
                                                           and not self.low_inclusive))
        above = self.high is not None and v > self.high
        if not math.isfinite(v) or below or above:
            return f"{self.name} = {value!r} is out of range {self.range_text()}"
        return None

    def check(self, value: Any, where: str = "") -> Any:
        """`value` as the parameter's type (int, float; others as given), or ConfigError
        `where: problem` (`where`: the file, or what is being checked; empty: the problem
        alone)."""
        reason = self.problem(value)
        if reason:
            raise ConfigError(f"{where}: {reason}" if where else reason)
        if self.is_number:
            return int(value) if self.is_integer else float(value)
        return value


# (name = the YAML key, default, description, unit, low, high); no default: the file must give it
VEHICLE_FIELDS: tuple[ParamSpec, ...] = (
    ParamSpec("mass", None, "total vehicle mass m", "kg", 1.0, 1e5, low_inclusive=False),
    ParamSpec("yaw_inertia", None, "yaw moment of inertia I_z", "kg m^2", 0.1, 1e6),
    ParamSpec("cg_to_front_axle", None,
              "distance l_f from the centre of mass to the front axle", "m", 0.05, 10.0),
    ParamSpec("cg_to_rear_axle", None,
              "distance l_r from the centre of mass to the rear axle", "m", 0.05, 10.0),
    ParamSpec("cornering_stiffness_front", None, "cornering stiffness C_af of ONE front tire",
              "N/rad", 100.0, 1e6),
    ParamSpec("cornering_stiffness_rear", None, "cornering stiffness C_ar of ONE rear tire",
              "N/rad", 100.0, 1e6),
    ParamSpec("track_width_front", None, "front track width", "m", 0.1, 5.0),
    ParamSpec("track_width_rear", None, "rear track width", "m", 0.1, 5.0),
    ParamSpec("cg_height", None, "height of the centre of mass above ground", "m", 0.0, 5.0),
    ParamSpec("max_steer_angle", None, "largest front wheel angle magnitude", "rad", 0.01, 1.2),
    ParamSpec("max_steer_rate", None, "largest front wheel angle rate magnitude", "rad/s",
              0.01, 10.0),
)

# Optional vehicle keys (steering actuator, speed-dependent steering bounds): a file without
# them gets the default, with which the controller behaves as for a vehicle without the key
# (no lag, no dead time, no speed-dependent bound).
OPTIONAL_VEHICLE_FIELDS: tuple[ParamSpec, ...] = (
    ParamSpec("steer_time_constant", 0.0,
              "first-order lag of the steering actuator, wheel angle towards the command "
              "(0: none modelled)", "s", 0.0, 2.0),
    ParamSpec("steer_dead_time", 0.0,
              "dead time from a steering command to the actuator (CAN, MCU; 0: none)", "s",
              0.0, 0.5),
    ParamSpec("max_lateral_accel", 0.0,
              "the tires' lateral limit: the steering angle is bounded by the steady-state "
              "angle that gives it, (L / v^2 + K_us) a_max (0: no speed-dependent bound)",
              "m/s^2", 0.0, 30.0),
    ParamSpec("max_lateral_jerk", 0.0,
              "bounds the steering rate by speed, (L / v^2 + K_us) j_max (0: no "
              "speed-dependent bound)", "m/s^3", 0.0, 1000.0),
)


@dataclass(frozen=True)
class VehicleParams:
    """Single-track vehicle parameters (paper Table 1 for the sedan)."""

    name: str
    mass: float
    yaw_inertia: float
    cg_to_front_axle: float
    cg_to_rear_axle: float
    cornering_stiffness_front: float
    cornering_stiffness_rear: float
    track_width_front: float
    track_width_rear: float
    cg_height: float
    max_steer_angle: float
    max_steer_rate: float
    steer_time_constant: float = 0.0   # s, 0: no actuator lag
    steer_dead_time: float = 0.0       # s
    max_lateral_accel: float = 0.0     # m/s^2, 0: no speed-dependent angle bound
    max_lateral_jerk: float = 0.0      # m/s^3, 0: no speed-dependent rate bound

    @property
    def wheelbase(self) -> float:
        return self.cg_to_front_axle + self.cg_to_rear_axle

    @property
    def understeer_gradient(self) -> float:
        """K_us (rad s^2/m): steady-state delta = (L / v^2 + K_us) a_y (Rajamani eq. 3.15 with
        C per tire, 2 C per axle)."""
        m, lf, lr = self.mass, self.cg_to_front_axle, self.cg_to_rear_axle
        cf, cr = 2.0 * self.cornering_stiffness_front, 2.0 * self.cornering_stiffness_rear
        return m / self.wheelbase * (lr / cf - lf / cr)

    def steer_bounds_at(self, speed: float) -> tuple[float, float]:
        """(angle, rate) bounds at `speed` from max_lateral_accel and max_lateral_jerk: the
        steady-state steering of the lateral acceleration (jerk) limit, (L / v^2 + K_us) a
        with K_us counted only when positive (understeer), capped by max_steer_angle and
        max_steer_rate; the caps alone where a limit is 0."""
        v2 = max(speed, 0.1) ** 2
        gain = self.wheelbase / v2 + max(self.understeer_gradient, 0.0)
        angle, rate = self.max_steer_angle, self.max_steer_rate
        if self.max_lateral_accel > 0.0:
            angle = min(angle, gain * self.max_lateral_accel)
        if self.max_lateral_jerk > 0.0:
            rate = min(rate, gain * self.max_lateral_jerk)
        return angle, rate


CONTROLLER_FIELDS: tuple[ParamSpec, ...] = (
    ParamSpec("control_period", None, "period of the control loop (one step() per tick)", "s",
              0.001, 1.0),
    ParamSpec("control_horizon", None, "N_c: number of free steering increments", "moves",
              1, 200, integer=True),
    ParamSpec("weights.lateral_error", None, "Q weight on e_y", "1/m^2", 0.0, 1e9),
    ParamSpec("weights.heading_error", None, "Q weight on e_phi", "1/rad^2", 0.0, 1e9),
    ParamSpec("weights.steer_increment", None, "R weight on each steering increment",
              "1/rad^2", 0.0, 1e12, low_inclusive=False),
    ParamSpec("weights.slack", None, "rho: weight on the squared relaxation factor", "1",
              0.0, 1e12, low_inclusive=False),
    ParamSpec("limits.steer_angle", None, "|front wheel angle| bound used by the QP", "rad",
              0.001, 1.2),
    ParamSpec("limits.steer_rate", None, "|front wheel angle rate| bound (du <= rate * dt)",
              "rad/s", 0.001, 10.0),
    ParamSpec("limits.lateral_error", None, "soft bound on predicted |e_y|", "m", 0.001, 100.0),
    ParamSpec("limits.heading_error", None, "soft bound on predicted |e_phi|", "rad", 0.001,
              math.pi),
    ParamSpec("limits.slack_max", None,
              "upper bound of the relaxation factor (fraction of the output bounds)", "1",
              0.0, 1e6),
    ParamSpec("model.min_speed", None, "the model is evaluated at max(v_x, min_speed)", "m/s",
              0.1, 10.0),
    ParamSpec("model.max_speed", None,
              "speeds above this are rejected (status speed_out_of_range)", "m/s", 1.0, 100.0),
    ParamSpec("model.relinearize_speed_change", None,
              "re-linearize when the speed moved by more than this fraction since the last "
              "build", "1", 0.0, 0.2),
    ParamSpec("model.relinearize", "after_command",
              "when a tick whose speed moved beyond relinearize_speed_change re-linearizes: "
              "after_command (its command is solved with the last build, the build runs once "
              "the command is out) or before_solve", choices=RELINEARIZE_TIMINGS),
    ParamSpec("solver.qp_solver", "osqp", "the QP solver: osqp (ADMM, sparse, warm-started "
              "from the shifted previous solution) or daqp (dual active-set on the dense QP, "
              "warm-started from the previous active set)", choices=QP_SOLVERS),
    ParamSpec("solver.eps_abs", None, "OSQP absolute tolerance", "1", 1e-10, 1.0),
    ParamSpec("solver.eps_rel", None, "OSQP relative tolerance", "1", 0.0, 1.0),
    ParamSpec("solver.max_iter", None, "iteration cap (OSQP: ADMM iterations; DAQP: "
              "active-set changes)", "iterations", 1, 1e6, integer=True),
    ParamSpec("solver.check_termination", None,
              "iterations between OSQP's convergence checks", "iterations", 1, 1000,
              integer=True),
)
_SPEC_BY_KEY = {f.name: f for f in CONTROLLER_FIELDS}


# ControllerParams fields that may change on a running controller -> their YAML key
RETUNABLE = {
    "weight_lateral_error": "weights.lateral_error",
    "weight_heading_error": "weights.heading_error",
    "weight_steer_increment": "weights.steer_increment",
    "weight_slack": "weights.slack",
    "steer_angle_limit": "limits.steer_angle",
    "steer_rate_limit": "limits.steer_rate",
    "lateral_error_limit": "limits.lateral_error",
    "heading_error_limit": "limits.heading_error",
    "slack_max": "limits.slack_max",
}


def node_qp_solver_spec(default: str = "") -> ParamSpec:
    """The controller node's read-only `qp_solver`: the YAML key solver.qp_solver's spec, with
    "" (the controller file's value) among its choices."""
    spec = _SPEC_BY_KEY["solver.qp_solver"]
    return dataclasses.replace(spec, name="qp_solver", default=default, read_only=True,
                               choices=("",) + spec.choices,
                               description=spec.description + "; empty: the controller "
                               "file's solver.qp_solver")


def retunable_specs(params: ControllerParams) -> tuple[ParamSpec, ...]:
    """The retunable weights and limits as the node's live parameters: named as the fields of
    ControllerParams, with the descriptions, units and ranges of their YAML keys, and the values
    of `params` as defaults."""
    return tuple(dataclasses.replace(_SPEC_BY_KEY[key], name=name,
                                     default=float(getattr(params, name)))
                 for name, key in RETUNABLE.items())


def check_retune(field: str, value: Any) -> float:
    """Validate one new value for a running controller (same ranges as the YAML)."""
    if field not in RETUNABLE:
        raise ConfigError(f"{field} cannot be changed on a running controller "
                          f"(retunable: {', '.join(RETUNABLE)})")
    return _SPEC_BY_KEY[RETUNABLE[field]].check(value, "retune")


# the cost weights of eq. (23): YAML key under `weights` -> ControllerParams field
WEIGHT_FIELDS = {
    "lateral_error": "weight_lateral_error",
    "heading_error": "weight_heading_error",
    "steer_increment": "weight_steer_increment",
    "slack": "weight_slack",
}


@dataclass(frozen=True)
class SpeedBand:
    """One horizon of a speed-scheduled controller: used up to `up_to` m/s. `weights`: the
    band's own cost weights as (ControllerParams field, value) pairs, e.g.
    (("weight_steer_increment", 1000.0),); each one given takes the place of the controller's
    global weight in this band (`weights_of`), the others are the global ones."""
    up_to: float
    schedule: Schedule
    control_horizon: int
    weights: tuple[tuple[str, float], ...] = ()

    def weights_of(self, params: "ControllerParams") -> dict[str, float]:
        """The four weights this band uses (field -> value): its own where it has one, else
        `params`' global weight (the file's `weights`, or a retuned value)."""
        own = dict(self.weights)
        return {f: own.get(f, getattr(params, f)) for f in WEIGHT_FIELDS.values()}


@dataclass(frozen=True)
class ControllerParams:
    """Everything the VMPC/MPC core needs besides the vehicle. See config/controller.yaml."""

    name: str
    schedule: Schedule
    control_period: float
    control_horizon: int
    weight_lateral_error: float
    weight_heading_error: float
    weight_steer_increment: float
    weight_slack: float
    steer_angle_limit: float
    steer_rate_limit: float
    lateral_error_limit: float
    heading_error_limit: float
    slack_max: float
    min_model_speed: float
    max_speed: float
    relinearize_speed_change: float = 0.01
    relinearize: str = "after_command"
    heading_reference: str = "steady_state"
    output_weighting: str = "per_point"
    solver_eps_abs: float = 1e-5
    solver_eps_rel: float = 1e-5
    solver_max_iter: int = 200
    solver_polish: bool = False
    solver_check_termination: int = 5
    qp_solver: str = "osqp"
    # speed-scheduled horizons (ascending up_to); empty: `schedule` and `control_horizon` at
    # every speed. When given, `schedule` and `control_horizon` are the first band's.
    speed_bands: tuple[SpeedBand, ...] = ()

    @property
    def bands(self) -> tuple[SpeedBand, ...]:
        """The horizons by speed (one band up to max_speed for an unscheduled controller)."""
        return self.speed_bands or (SpeedBand(self.max_speed, self.schedule,
                                              self.control_horizon),)

    def band_index(self, speed: float) -> int:
        """The band of `speed` (m/s) without hysteresis: the first whose up_to reaches it, the
        last above all."""
        return next((i for i, b in enumerate(self.bands) if speed <= b.up_to),
                    len(self.bands) - 1)

    def __post_init__(self) -> None:
        for band in self.bands:
            unknown = [f for f, _ in band.weights if f not in WEIGHT_FIELDS.values()]
            if unknown:
                raise ConfigError(f"{self.name}: band up to {band.up_to:g} m/s: unknown weight "
                                  f"{unknown[0]} (one of {', '.join(WEIGHT_FIELDS.values())})")
            if band.control_horizon > band.schedule.num_steps:
                raise ConfigError(f"{self.name}: control_horizon = {band.control_horizon} "
                                  f"exceeds the {band.schedule.num_steps} prediction steps of "
                                  "the schedule")
            first = band.schedule.steps[0].dt
            if abs(first - self.control_period) > 1e-9:
                raise ConfigError(f"{self.name}: the first step of the schedule ({first:g} s) "
                                  f"must equal control_period ({self.control_period:g} s): the "
                                  "first move is applied for one tick and the warm start shifts "
                                  "by one")
        ups = [b.up_to for b in self.speed_bands]
        if ups and (ups != sorted(set(ups)) or ups[-1] < self.max_speed):
            raise ConfigError(f"{self.name}: by_speed up_to = {ups} must increase and the last "
                              f"reach model.max_speed = {self.max_speed} m/s")
        if self.relinearize not in RELINEARIZE_TIMINGS:
            raise ConfigError(f"{self.name}: model.relinearize = {self.relinearize!r} is not "
                              f"one of {', '.join(RELINEARIZE_TIMINGS)}")
        if self.min_model_speed >= self.max_speed:
            raise ConfigError(f"{self.name}: model.min_speed = {self.min_model_speed} "
                              f"must be below model.max_speed = {self.max_speed}")


# ----------------------------------------------------------------------------------------------
# loading


def _lookup(tree: Mapping[str, Any], dotted: str, where: str, default: Any = None) -> Any:
    """The value of a dotted key; `default` when it is missing (None: the key is required)."""
    node: Any = tree
    for part in dotted.split("."):
        if not isinstance(node, Mapping) or part not in node:
            if default is not None:
                return default
            raise ConfigError(f"{where}: missing key {dotted}")
        node = node[part]
    return node


def _known_keys(fields: Sequence[ParamSpec]) -> set[str]:
    keys = set()
    for f in fields:
        parts = f.name.split(".")
        for i in range(1, len(parts) + 1):
            keys.add(".".join(parts[:i]))
    return keys


def _check_unknown(tree: Mapping[str, Any], known: set[str], where: str, prefix: str = "") -> None:
    for key, value in tree.items():
        dotted = f"{prefix}{key}"
        if dotted not in known:
            raise ConfigError(f"{where}: unknown key {dotted}")
        if isinstance(value, Mapping):
            _check_unknown(value, known, where, dotted + ".")


def _read_yaml(path: str | Path) -> tuple[dict, str]:
    p = Path(path)
    where = str(p)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"{where}: cannot read ({exc.strerror})") from None
    try:
        tree = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark, problem = getattr(exc, "problem_mark", None), getattr(exc, "problem", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        detail = problem or str(exc).splitlines()[0]
        raise ConfigError(f"{where}: not valid YAML{at} ({detail})") from None
    if not isinstance(tree, dict):
        raise ConfigError(f"{where}: expected a mapping at the top level")
    return tree, where


def vehicle_from_mapping(tree: Mapping[str, Any], where: str = "vehicle") -> VehicleParams:
    name = tree.get("name", "vehicle")
    if not isinstance(name, str):
        raise ConfigError(f"{where}: name = {name!r} is not a string")
    optional = {f.name for f in OPTIONAL_VEHICLE_FIELDS}
    _check_unknown(tree, _known_keys(VEHICLE_FIELDS) | optional | {"name"}, where)
    values = {f.name: f.check(_lookup(tree, f.name, where), where) for f in VEHICLE_FIELDS}
    values |= {f.name: f.check(tree[f.name], where) if f.name in tree else f.default
               for f in OPTIONAL_VEHICLE_FIELDS}
    return VehicleParams(name=name, **values)


def load_vehicle(path: str | Path) -> VehicleParams:
    tree, where = _read_yaml(path)
    return vehicle_from_mapping(tree, where)


def schedule_from_list(items: Any, where: str) -> Schedule:
    """A schedule in YAML: a list of segments `{count: N, dt: seconds, hold: zoh|foh}`."""
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{where}: a schedule must be a non-empty list of "
                          f"{{count, dt, hold}} segments, got {items!r}")
    count_spec = ParamSpec("count", None, "steps in this segment", "steps", 1, 1000,
                           integer=True)
    dt_spec = ParamSpec("dt", None, "step length", "s", 1e-4, 10.0)
    steps: list[Step] = []
    for i, seg in enumerate(items):
        here = f"{where}[{i}]"
        if not isinstance(seg, Mapping) or set(seg) != {"count", "dt", "hold"}:
            raise ConfigError(f"{here}: expected keys count, dt, hold; got {seg!r}")
        count = count_spec.check(seg["count"], here)
        dt = dt_spec.check(seg["dt"], here)
        hold = seg["hold"]
        if hold not in HOLDS:
            raise ConfigError(f"{here}: hold = {hold!r} is not one of {', '.join(HOLDS)}")
        steps.extend([Step(dt, hold)] * count)
    return Schedule(tuple(steps))


def _band_weights(tree: Any, where: str) -> tuple[tuple[str, float], ...]:
    """A by_speed band's own `weights` (any of the four keys of the file's `weights` but
    `outputs`), validated with the global keys' specs: (ControllerParams field, value) pairs."""
    if tree is None:
        return ()
    if not isinstance(tree, Mapping) or not tree:
        raise ConfigError(f"{where}: weights must be a mapping of one or more of "
                          f"{', '.join(WEIGHT_FIELDS)}; got {tree!r}")
    out = []
    for key, value in tree.items():
        if key not in WEIGHT_FIELDS:
            raise ConfigError(f"{where}: unknown key weights.{key} (a band may set "
                              f"{', '.join(WEIGHT_FIELDS)})")
        out.append((WEIGHT_FIELDS[key], _SPEC_BY_KEY[f"weights.{key}"].check(value, where)))
    return tuple(out)


def _schedule_entry(entry: Any, here: str) -> tuple[Schedule, int | None, list[SpeedBand]]:
    """One entry of `schedules`: (its schedule, its own N_c or None, its speed bands)."""
    horizon_override = None
    bands: list[SpeedBand] = []
    if isinstance(entry, Mapping) and set(entry) == {"by_speed"}:
        items = entry["by_speed"]
        if not isinstance(items, list) or not items:
            raise ConfigError(f"{here}.by_speed: expected a non-empty list of "
                              "{up_to, control_horizon, steps}")
        up_spec = ParamSpec("up_to", None, "band's top speed", "m/s", 0.1, 100.0)
        for i, band in enumerate(items):
            there = f"{here}.by_speed[{i}]"
            required = {"up_to", "control_horizon", "steps"}
            if not isinstance(band, Mapping) or not required <= set(band) <= required | {
                    "weights"}:
                raise ConfigError(f"{there}: expected keys up_to, control_horizon, steps "
                                  f"(and optionally weights); got {band!r}")
            bands.append(SpeedBand(
                up_spec.check(band["up_to"], there),
                schedule_from_list(band["steps"], there),
                _SPEC_BY_KEY["control_horizon"].check(band["control_horizon"], there),
                _band_weights(band.get("weights"), there)))
        horizon_override = bands[0].control_horizon
        entry = None
    elif isinstance(entry, Mapping):  # {steps: [...], control_horizon: N}: its own N_c
        if set(entry) != {"steps", "control_horizon"}:
            raise ConfigError(f"{here}: expected a list of segments or the keys steps, "
                              f"control_horizon (or by_speed); got {', '.join(map(str, entry))}")
        horizon_override = _SPEC_BY_KEY["control_horizon"].check(entry["control_horizon"], here)
        entry = entry["steps"]
    schedule = bands[0].schedule if bands else schedule_from_list(entry, here)
    return schedule, horizon_override, bands


def controller_from_mapping(tree: Mapping[str, Any], schedule_name: str | None = None,
                            where: str = "controller") -> ControllerParams:
    known = _known_keys(CONTROLLER_FIELDS) | {"schedule", "schedules", "solver.polish",
                                              "reference", "reference.heading_error",
                                              "weights.outputs"}
    schedules = tree.get("schedules")
    if not isinstance(schedules, Mapping) or not schedules:
        raise ConfigError(f"{where}: missing key schedules (a mapping name -> list of segments)")
    known |= {f"schedules.{k}" for k in schedules}
    _check_unknown({k: v for k, v in tree.items() if k != "schedules"}, known, where)
    name = schedule_name if schedule_name is not None else tree.get("schedule")
    if name not in schedules:
        raise ConfigError(
            f"{where}: schedule = {name!r} is not one of {', '.join(map(str, schedules))}")
    # every schedule of the file is checked, not only the one picked: a broken entry is an
    # error whichever schedule a params file or `-p schedule:=` selects later
    parsed = {key: _schedule_entry(entry, f"{where}: schedules.{key}")
              for key, entry in schedules.items()}
    schedule, horizon_override, bands = parsed[name]
    v = {f.name: f.check(_lookup(tree, f.name, where, f.default), where)
         for f in CONTROLLER_FIELDS}
    heading_ref = tree.get("reference", {}).get("heading_error", "steady_state")
    if heading_ref not in HEADING_REFERENCES:
        raise ConfigError(f"{where}: reference.heading_error = {heading_ref!r} is not one of "
                          f"{', '.join(HEADING_REFERENCES)}")
    weighting = tree.get("weights", {}).get("outputs", "per_point")
    if weighting not in OUTPUT_WEIGHTINGS:
        raise ConfigError(f"{where}: weights.outputs = {weighting!r} is not one of "
                          f"{', '.join(OUTPUT_WEIGHTINGS)}")
    polish = tree.get("solver", {}).get("polish", False)
    if not isinstance(polish, bool):
        raise ConfigError(f"{where}: solver.polish = {polish!r} is not true/false")
    return ControllerParams(
        name=str(name),
        schedule=schedule,
        control_period=v["control_period"],
        control_horizon=v["control_horizon"] if horizon_override is None else horizon_override,
        weight_lateral_error=v["weights.lateral_error"],
        weight_heading_error=v["weights.heading_error"],
        weight_steer_increment=v["weights.steer_increment"],
        weight_slack=v["weights.slack"],
        steer_angle_limit=v["limits.steer_angle"],
        steer_rate_limit=v["limits.steer_rate"],
        lateral_error_limit=v["limits.lateral_error"],
        heading_error_limit=v["limits.heading_error"],
        slack_max=v["limits.slack_max"],
        min_model_speed=v["model.min_speed"],
        max_speed=v["model.max_speed"],
        relinearize_speed_change=v["model.relinearize_speed_change"],
        relinearize=v["model.relinearize"],
        heading_reference=heading_ref,
        output_weighting=weighting,
        solver_eps_abs=v["solver.eps_abs"],
        solver_eps_rel=v["solver.eps_rel"],
        solver_max_iter=v["solver.max_iter"],
        solver_check_termination=v["solver.check_termination"],
        solver_polish=polish,
        qp_solver=v["solver.qp_solver"],
        speed_bands=tuple(bands),
    )


def load_controller(path: str | Path, schedule_name: str | None = None) -> ControllerParams:
    """Load config/controller.yaml; `schedule_name` picks one of its schedules (default:
    `schedule`)."""
    tree, where = _read_yaml(path)
    return controller_from_mapping(tree, schedule_name, where)


def schedule_names(path: str | Path) -> list[str]:
    tree, where = _read_yaml(path)
    schedules = tree.get("schedules")
    if not isinstance(schedules, Mapping):
        raise ConfigError(f"{where}: missing key schedules")
    return list(schedules)


def config_dir() -> Path:
    """config/ of the source tree, or share/vmpc_ros/config of an installed package."""
    here = Path(__file__).resolve().parents[2] / "config"
    if here.is_dir():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("vmpc_ros")) / "config"
    except Exception:  # noqa: BLE001 - no ament index available: fall back to the prefix layout
        import sys
        return Path(sys.prefix) / "share" / "vmpc_ros" / "config"


def config_file(name: str | Path, default: str = "") -> Path:
    """The one lookup of a config file a user names (a node parameter, a command-line option):
    `~` expanded; an absolute path, or a relative one that exists from the working directory, as
    it is; else the name in config_dir(); an empty name: `default` in config_dir()."""
    name = str(name).strip()
    if not name:
        return config_dir() / default
    p = Path(name).expanduser()
    return p if p.is_absolute() or p.exists() else config_dir() / p
