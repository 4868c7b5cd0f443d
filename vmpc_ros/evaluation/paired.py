"""Paired comparison of two vmpc-eval runs of the same matrix (e.g. two QP solvers).

Two metrics.json lists, A and B, are paired on (scenario, speed_kmh, controller, seed,
steer_lag_s, dead_time_s): the same road, speed, controller, actuator and sensor noise
realisation. For each pair and metric m the relative difference is

    d = 100 (m_B - m_A) / m_A   [%],

and per cell (scenario, speed, controller) and metric `paired_differences` gives the mean of d
over the pairs (the seeds), its standard deviation s and the two-sided 95 % Student-t interval
mean +- t_{0.975, n-1} s / sqrt(n), plus the same pooled over all cells. The pairs whose runs
did not both complete are counted and left out of the differences.

    python -m vmpc_ros.evaluation.paired A/metrics.json B/metrics.json

prints the table (markdown); exit code 2 with one line for a file that cannot be read or two
lists without a common pair.
"""

from __future__ import annotations

import json
import math
import sys
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

METRICS = (("max_abs_lateral_error_m", "max abs e_y"),
           ("rms_lateral_error_m", "rms e_y"),
           ("rms_steer_rate_rad_s", "rms steer rate"))
_PAIR_KEYS = ("scenario", "speed_kmh", "controller", "seed", "steer_lag_s", "dead_time_s")


@dataclass(frozen=True)
class PairedStat:
    """Mean of the paired relative differences d [%] of one metric, over `n` pairs."""
    n: int
    mean: float   # %
    std: float    # %, sample standard deviation (ddof 1; nan for n < 2)
    low: float    # %, 95 % t-interval
    high: float   # %

    @staticmethod
    def of(d: np.ndarray) -> "PairedStat":
        d = np.asarray(d, float)
        n = d.size
        if n == 0:
            return PairedStat(0, math.nan, math.nan, math.nan, math.nan)
        mean = float(np.mean(d))
        if n < 2:
            return PairedStat(1, mean, math.nan, math.nan, math.nan)
        std = float(np.std(d, ddof=1))
        half = float(stats.t.ppf(0.975, n - 1)) * std / math.sqrt(n)
        return PairedStat(n, mean, std, mean - half, mean + half)


@dataclass(frozen=True)
class CellComparison:
    cell: tuple          # (scenario, speed_kmh, controller); ("all",) for the pooled row
    stats: dict          # metric key -> PairedStat
    incomplete: int      # pairs where A or B did not complete (not in the stats)


def _key(r: dict) -> tuple:
    return tuple(r.get(k) for k in _PAIR_KEYS)


def paired_differences(a: list[dict], b: list[dict],
                       metrics=tuple(m for m, _ in METRICS)) -> list[CellComparison]:
    """Per cell (in A's order), then pooled: the paired statistics of B against A."""
    b_by = {_key(r): r for r in b}
    pairs = [(ra, b_by[_key(ra)]) for ra in a if _key(ra) in b_by]
    if not pairs:
        raise ValueError("the two lists have no run in common (scenario, speed, controller, "
                         "seed, actuator)")
    cells: dict[tuple, list] = defaultdict(list)
    for ra, rb in pairs:
        cells[(ra["scenario"], ra["speed_kmh"], ra["controller"])].append((ra, rb))
    cells[("all",)] = pairs

    def compare(cell, ps) -> CellComparison:
        done = [(ra, rb) for ra, rb in ps if ra["completed"] and rb["completed"]]
        return CellComparison(cell, {
            m: PairedStat.of(np.array([100.0 * (rb[m] - ra[m]) / ra[m] for ra, rb in done]))
            for m in metrics}, len(ps) - len(done))
    return [compare(cell, ps) for cell, ps in cells.items()]


def table(rows: list[CellComparison]) -> str:
    """Markdown: per cell and metric, mean d [%] and its 95 % interval."""
    names = dict(METRICS)
    keys = list(rows[0].stats)
    out = ["| road | km/h | controller | pairs | " + " | ".join(
        f"{names.get(k, k)}: mean d [95 % CI] %" for k in keys) + " | not both completed |",
        "|" + "---|" * (len(keys) + 5)]
    for row in rows:
        cell = row.cell if len(row.cell) == 3 else ("all", "", "")
        n = next(iter(row.stats.values())).n
        cells = [f"{s.mean:+.2f} [{s.low:+.2f}, {s.high:+.2f}]" for s in row.stats.values()]
        out.append(f"| {cell[0]} | {cell[1]} | {cell[2]} | {n} | " + " | ".join(cells)
                   + f" | {row.incomplete} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: python -m vmpc_ros.evaluation.paired A/metrics.json B/metrics.json",
              file=sys.stderr)
        return 2
    try:
        a, b = (json.loads(Path(p).read_text()) for p in argv)
        rows = paired_differences(a, b)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"paired: {exc}", file=sys.stderr)
        return 2
    print(f"d = 100 (B - A) / A, A = {argv[0]}, B = {argv[1]}\n")
    print(table(rows), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
