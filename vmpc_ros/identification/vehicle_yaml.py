"""A vehicle YAML with identified actuator keys set (text in, text out; pure).

The keys go into one top-level mapping (`SECTION`, `actuator:`), or at the top level when the
section is None. The rest of the file is kept as it is, comments included: an existing
section (or the same top-level keys) is removed and the new one appended at the end, each value
with its unit and 1-sigma uncertainty as a comment.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import yaml

SECTION = "actuator"
MARK = "vmpc-identify"  # the first line of the comment written above the keys


@dataclass(frozen=True)
class KeyValue:
    key: str
    value: float
    std: float        # 1 sigma, same unit
    unit: str


def without_keys(text: str, keys: Sequence[str], section: str | None = SECTION) -> str:
    """The text without the section's block (section set) or these top-level keys (None),
    and without the comment lines of an earlier run right above them (from the line naming
    MARK on)."""
    names = [section] if section else list(keys)
    top = re.compile(r"^(%s)\s*:" % "|".join(re.escape(n) for n in names))
    out: list[str] = []
    skipping = False
    for line in text.splitlines(keepends=True):
        if top.match(line):
            skipping = True
            comments = 0
            while comments < len(out) and out[-1 - comments].startswith("#"):
                comments += 1
            run = out[len(out) - comments:]
            marks = [i for i, c in enumerate(run) if MARK in c]
            if marks:
                del out[len(out) - comments + marks[0]:]
            continue
        if skipping and (not line.strip() or line[0].isspace()):
            continue  # the block's own lines (indented, or blank)
        skipping = False
        out.append(line)
    return "".join(out)


def with_actuator_keys(text: str, values: Sequence[KeyValue], header: str,
                       section: str | None = SECTION) -> str:
    """The vehicle YAML text with `values` set; `header` becomes a comment above them."""
    base = without_keys(text, [v.key for v in values], section).rstrip("\n")
    indent = "  " if section else ""
    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    if section:
        lines.append(f"{section}:")
    for v in values:
        lines.append(f"{indent}{v.key}: {v.value:.4g}".ljust(36)
                     + f"# {v.unit}, +- {v.std:.2g} (1 sigma)")
    result = base + "\n" + "\n".join(lines) + "\n"
    tree = yaml.safe_load(result)
    got = tree.get(section, {}) if section else tree
    if not isinstance(got, Mapping) or any(
            abs(float(got.get(v.key, float("nan"))) - float(f"{v.value:.4g}")) > 0.0
            for v in values):
        raise ValueError("the vehicle YAML with the actuator keys does not read back")
    return result
