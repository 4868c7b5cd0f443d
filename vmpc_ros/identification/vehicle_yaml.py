"""A vehicle YAML with identified top-level keys set (text in, text out; pure).

The keys are top-level scalars of the vehicle schema (`vmpc_ros.core.params`; vmpc-identify sets
the steering actuator's `steer_time_constant` and `steer_dead_time`). The rest of the file is
kept as it is, comments included. The new block, the header as comment lines (its first line
naming `MARK`) and then one line per key with its unit and 1-sigma uncertainty as a comment,
takes the place of the first of these keys found in the file; the other keys' lines are
removed, and so are the comment lines of an earlier run right above any of them (from the line
naming MARK on). A file with none of the keys gets the block at its end.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

import yaml

MARK = "Identified by vmpc-identify"  # the header's first line names it


@dataclass(frozen=True)
class KeyValue:
    key: str
    value: float
    std: float        # 1 sigma, same unit
    unit: str


def yaml_number(value: float) -> str:
    """value to 4 significant digits as a YAML float (a decimal point always: YAML 1.1 reads
    `1e-05` as a string)."""
    text = f"{value:.4g}"
    if "e" in text:
        return f"{value:.3e}"
    return text if "." in text or not text.lstrip("-").isdigit() else text + ".0"


def _drop_earlier_header(out: list[str]) -> int:
    """Remove the trailing comment lines of `out` from the last run's MARK line on; returns
    the index where they started (len(out) when there were none)."""
    comments = 0
    while comments < len(out) and out[-1 - comments].startswith("#"):
        comments += 1
    start = len(out) - comments
    marks = [i for i, c in enumerate(out[start:]) if MARK in c]
    if marks:
        del out[start + marks[0]:]
    return len(out)


def replace_keys(text: str, keys: Sequence[str], block: Sequence[str]) -> str:
    """The text with `block` (lines without newlines) where the first of these top-level keys
    was (at the end when none is there), the keys' lines (and their indented continuation
    lines) and an earlier run's header above them removed."""
    top = re.compile(r"^(%s)\s*:" % "|".join(re.escape(k) for k in keys))
    out: list[str] = []
    at: int | None = None
    skipping = False
    for line in text.splitlines(keepends=True):
        if top.match(line):
            where = _drop_earlier_header(out)
            if at is None:
                at = where
            skipping = True
            continue
        if skipping and line.strip() and line[0].isspace():
            continue  # a continuation line of the removed key's value
        skipping = False
        out.append(line)
    new = [line + "\n" for line in block]
    if at is None:
        if out and not out[-1].endswith("\n"):
            out[-1] += "\n"
        return "".join(out + new)
    return "".join(out[:at] + new + out[at:])


def with_actuator_keys(text: str, values: Sequence[KeyValue], header: str) -> str:
    """The vehicle YAML text with `values` set as top-level keys; `header` (its first line
    naming MARK) becomes comment lines above them. Raises ValueError when the result does not
    read back as the input with these values."""
    if MARK not in header.splitlines()[0]:
        raise ValueError(f"the header's first line must name {MARK!r}")
    keys = [v.key for v in values]
    block = [f"# {line}".rstrip() for line in header.splitlines()]
    block += [f"{v.key}: {yaml_number(v.value)}".ljust(36) + f"# {v.unit}, +- {v.std:.2g} (1 sigma)"
              for v in values]
    result = replace_keys(text, keys, block)
    before, after = yaml.safe_load(text), yaml.safe_load(result)
    if not isinstance(before, dict) or not isinstance(after, dict):
        raise ValueError("the vehicle YAML is not a mapping at the top level")
    rest = {k: v for k, v in before.items() if k not in keys}
    if ({k: v for k, v in after.items() if k not in keys} != rest
            or any(after.get(v.key) != float(yaml_number(v.value)) for v in values)):
        raise ValueError("the vehicle YAML with the actuator keys does not read back")
    return result
