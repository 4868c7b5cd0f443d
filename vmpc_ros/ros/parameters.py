"""Declaring, reading and validating node parameters in one place.

Each node lists its parameters as `vmpc_ros.core.params.ParamSpec`s (name, default,
description, unit, range, read_only). `declare_all` declares them with the ParameterDescriptor
`descriptor` derives from each (description with the unit, the range as FloatingPointRange /
IntegerRange, read_only), so that an out-of-range value in a params file aborts the node at
start with rclpy's own message. A live change (`ros2 param set`) goes through two callbacks
(`handle_changes`): `validator`, the on-set callback, only validates (each value against its
spec, then the node's own check) and rejects a bad change with its reason (the node keeps the
old value and its state); `applier`, the post-set callback, applies an accepted change once
rclpy has stored it.

`parameter_overrides` reads the overrides of the ROS command line (`--params-file FILE`,
`-p NAME:=VALUE`) so that `vmpc_ros.ros.main.run` can name where a refused value came from and
warn about a key that is no parameter of the node (rclpy ignores it silently).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable

import yaml
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

from vmpc_ros.core.params import ParamSpec
from vmpc_ros.errors import VmpcError


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """The rclpy descriptor of a node parameter: its description with the unit, read_only, and
    its range as an IntegerRange (an integer) or a FloatingPointRange (a float; an exclusive
    low as the next float above it)."""
    unit = f" [{spec.unit}]" if spec.unit else ""
    d = ParameterDescriptor(description=spec.description + unit, read_only=spec.read_only)
    if spec.low is None or spec.high is None or spec.is_bool:
        return d
    if spec.is_integer:
        low = int(spec.low) if spec.low_inclusive else math.floor(spec.low) + 1
        d.integer_range = [IntegerRange(from_value=low, to_value=int(spec.high), step=1)]
    elif isinstance(spec.default, float):
        low = spec.low if spec.low_inclusive else math.nextafter(spec.low, math.inf)
        d.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                     to_value=float(spec.high), step=0.0)]
    return d


class ParameterError(VmpcError, ValueError):
    """An override (params file, -p) that a parameter's declaration refuses (range, type)."""

    def __init__(self, param: ParamSpec, detail: str):
        super().__init__(f"{param.name}: {detail}")
        self.param = param
        self.detail = detail


def declare_all(node, params: tuple[ParamSpec, ...]) -> dict[str, Any]:
    for p in params:
        try:
            node.declare_parameter(p.name, p.default, descriptor(p))
        except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
            raise ParameterError(p, " ".join(str(exc).split())) from None
    return {p.name: node.get_parameter(p.name).value for p in params}


@dataclass(frozen=True)
class Override:
    """One parameter value given on the ROS command line."""
    origin: str      # the params file, or "-p" for a command-line value
    section: str     # the params file's node-name key ("/**", "/vmpc_controller"); "" for -p
    name: str
    value: Any


class ParamsFileError(VmpcError, ValueError):
    """A --params-file that cannot be read, is not YAML or not shaped as a params file."""


def parameter_overrides(argv: Iterable[str]) -> list[Override]:
    """The overrides in ROS arguments (`--ros-args ... [--]`: `--params-file FILE`,
    `-p`/`--param NAME:=VALUE`), in order. ParamsFileError (naming the file, and the line of
    a YAML error) for a params file that cannot be used."""
    out: list[Override] = []
    tokens, in_ros = list(argv), False
    i = 0
    while i < len(tokens):
        t = tokens[i]
        if t == "--ros-args":
            in_ros = True
        elif t == "--":
            in_ros = False
        elif in_ros and t == "--params-file" and i + 1 < len(tokens):
            out += _file_overrides(tokens[i + 1])
            i += 1
        elif in_ros and t in ("-p", "--param") and i + 1 < len(tokens):
            name, sep, text = tokens[i + 1].partition(":=")
            if sep:
                try:
                    value = yaml.safe_load(text)
                except yaml.YAMLError:
                    value = text
                out.append(Override("-p", "", name, value))
            i += 1
        i += 1
    return out


def _file_overrides(path: str) -> list[Override]:
    try:
        with open(path, encoding="utf-8") as f:
            doc = yaml.safe_load(f)
    except OSError as exc:
        raise ParamsFileError(f"{path}: cannot read the params file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ParamsFileError(f"{path}: the params file is not UTF-8 text") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ParamsFileError(f"{path}: the params file is not valid YAML{at} "
                              f"({problem})") from None
    if doc is None:
        return []
    shape = "a mapping of node names (or /**) to {ros__parameters: {name: value}}"
    if not isinstance(doc, dict):
        raise ParamsFileError(f"{path}: the params file must be {shape}")
    out = []
    for section, body in doc.items():
        params = body.get("ros__parameters") if isinstance(body, dict) else None
        if not isinstance(params, dict):
            raise ParamsFileError(f"{path}: {section}: no ros__parameters mapping (the params "
                                  f"file must be {shape})")
        out += [Override(path, str(section), n, v) for n, v in _flatten(params)]
    return out


def _flatten(tree: dict, prefix: str = ""):
    for key, value in tree.items():
        if isinstance(value, dict):
            yield from _flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def applies_to(section: str, fully_qualified_name: str) -> bool:
    """Whether a params file's node key (`/**`, `name`, `/ns/name`, wildcards: `*` one name
    token, `**` any number of them) names the node `fully_qualified_name` ("" = -p: every
    node)."""
    if section == "":
        return True
    key = section if section.startswith("/") else "/" + section
    regex = re.escape(key).replace(r"/\*\*/", "/(?:.*/)?").replace(r"\*\*", ".*")
    return re.fullmatch(regex.replace(r"\*", "[^/]*"), fully_qualified_name) is not None


def unknown_overrides(overrides: Iterable[Override], fully_qualified_name: str,
                      declared: Callable[[str], bool]) -> list[Override]:
    """The overrides meant for this node that name no parameter it declared."""
    return [o for o in overrides
            if applies_to(o.section, fully_qualified_name) and not declared(o.name)]


def describe_refusal(error: ParameterError, overrides: Iterable[Override]) -> str:
    """One line naming where a refused value came from, the key, the value and the range."""
    given = [o for o in overrides if o.name == error.param.name]
    if not given:
        return str(error)
    o = given[-1]   # the last one wins, as in rcl
    reason = error.param.problem(o.value)
    if reason is None:
        expected = type(error.param.default).__name__
        reason = f"{o.name} = {o.value!r} is not of the parameter's type ({expected})"
    return f"{o.origin}: {reason}"


USE_SIM_TIME = "use_sim_time"


def validator(params: tuple[ParamSpec, ...],
              check: Callable[[dict[str, Any]], str | None] | None = None, node=None):
    """on-set-parameters callback that validates only: every changed value against its spec,
    then `check(new)` (the changed values by name: whatever needs the node's state or several
    parameters together; a reason vetoes); the whole set is refused if anything fails. It
    changes nothing: `applier` applies an accepted set.

    `use_sim_time` (rclpy's own) is refused on a running node: switching clocks under it
    makes every stamp it holds (odometry, path, its own last tick) belong to another clock,
    and with no /clock a ROS-time timer stops firing. Set it at start-up. With `node`, setting
    it to the value it has is accepted (a no-op, e.g. `ros2 param load` of a dump)."""
    by_name = {p.name: p for p in params}

    def callback(changes) -> SetParametersResult:
        new = {}
        for c in changes:
            if c.name == USE_SIM_TIME:
                current = None if node is None else node.get_parameter(USE_SIM_TIME).value
                if node is None or c.value != current:
                    return SetParametersResult(
                        successful=False,
                        reason=f"{USE_SIM_TIME} cannot change on a running node (restart "
                               f"it with -p {USE_SIM_TIME}:={str(c.value).lower()})")
                continue
            spec = by_name.get(c.name)
            if spec is None:
                continue  # another of rclpy's own parameters
            if spec.read_only:
                return SetParametersResult(successful=False, reason=f"{c.name} is read-only")
            reason = spec.problem(c.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            new[c.name] = c.value
        reason = check(new) if new and check is not None else None
        return SetParametersResult(successful=reason is None, reason=reason or "")

    return callback


def applier(params: tuple[ParamSpec, ...], apply: Callable[[dict[str, Any]], None]):
    """post-set-parameters callback: `apply(new)` with the values of `params` in a set that
    `validator` accepted and rclpy has stored (called by rclpy after the set, not for a
    refused one; `apply` must not fail: what can fail belongs in the validator's `check`)."""
    names = {p.name for p in params}

    def callback(changes) -> None:
        new = {c.name: c.value for c in changes if c.name in names}
        if new:
            apply(new)

    return callback


def handle_changes(node, params: tuple[ParamSpec, ...],
                   check: Callable[[dict[str, Any]], str | None] | None,
                   apply: Callable[[dict[str, Any]], None]) -> None:
    """Live changes of `params` on `node`: validated in its on-set callback (`validator`, with
    `check`), applied in its post-set callback (`applier`)."""
    node.add_on_set_parameters_callback(validator(params, check, node))
    node.add_post_set_parameters_callback(applier(params, apply))
