"""Declaring, reading and validating node parameters in one place.

Each node lists its parameters as `Param(name, default, description, unit, low, high,
read_only)`. `declare_all` declares them with a ParameterDescriptor (description with the unit,
the range as FloatingPointRange / IntegerRange, read_only), so that an out-of-range value in a
params file aborts the node at start with rclpy's own message, and `validator` builds the
callback for `add_on_set_parameters_callback` that rejects a bad live change with its reason
(the node keeps the old value).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)


@dataclass(frozen=True)
class Param:
    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    read_only: bool = False

    def descriptor(self) -> ParameterDescriptor:
        unit = f" [{self.unit}]" if self.unit else ""
        d = ParameterDescriptor(description=self.description + unit, read_only=self.read_only)
        if self.low is not None and self.high is not None:
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high),
                                                step=1)]
            elif isinstance(self.default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(self.low),
                                                             to_value=float(self.high), step=0.0)]
        return d

    def check(self, value: Any) -> str | None:
        """None if acceptable, else the reason."""
        if isinstance(self.default, bool):
            return None if isinstance(value, bool) else f"{self.name} must be true or false"
        if isinstance(self.default, (int, float)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return f"{self.name} = {value!r} is not a number"
            if not math.isfinite(value):
                return f"{self.name} = {value!r} is not finite"
            if self.low is not None and not (self.low <= value <= self.high):
                return (f"{self.name} = {value!r} is out of range [{self.low:g}, {self.high:g}]"
                        f"{' ' + self.unit if self.unit else ''}")
        return None


def declare_all(node, params: tuple[Param, ...]) -> dict[str, Any]:
    for p in params:
        node.declare_parameter(p.name, p.default, p.descriptor())
    return {p.name: node.get_parameter(p.name).value for p in params}


def validator(params: tuple[Param, ...], apply: Callable[[dict[str, Any]], str | None]):
    """on-set-parameters callback: check every changed value, then `apply` them all (it may
    veto with a reason); reject the whole set if anything fails."""
    by_name = {p.name: p for p in params}

    def callback(changes) -> SetParametersResult:
        new = {}
        for c in changes:
            spec = by_name.get(c.name)
            if spec is None:
                continue  # e.g. use_sim_time: rclpy's own
            if spec.read_only:
                return SetParametersResult(successful=False, reason=f"{c.name} is read-only")
            reason = spec.check(c.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            new[c.name] = c.value
        reason = apply(new) if new else None
        return SetParametersResult(successful=reason is None, reason=reason or "")

    return callback
