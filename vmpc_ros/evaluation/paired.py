"""Paired comparison of two vmpc-eval runs of the same matrix (e.g. two QP solvers).

Two metrics.json lists of records, A and B, are paired on (scenario, speed_kmh, controller,
seed, steer_lag_s, dead_time_s): the same road, speed, controller, actuator and sensor noise
realisation. A key may occur once in each file (a duplicate is refused, naming the key and
the file: files written without `--seed` have no `seed`, so several seeds of one cell
collide). For each pair and metric m the relative difference is

    d = 100 (m_B - m_A) / m_A   [%].

A pair enters metric m when both runs completed and m_A is a finite non-zero number and m_B a
finite number; the completed pairs where it does not (e.g. an rms steer rate of 0 on a
noise-free straight) are left out of m and counted per metric, as are the pairs where A or B
did not complete.

Per cell (scenario, speed, controller) and metric `paired_differences` gives the mean of d
over the pairs (the seeds), its sample standard deviation s and the two-sided 95 % Student-t
interval mean +- t_{0.975, n-1} s / sqrt(n), n the number of pairs.

The pooled row ("all") is blocked by seed: the cells differ in their mean d and reuse the
same seeds, so the pooled pairs are neither one population nor independent. For each seed k
the block value is D_k = the mean of d over the cells that hold seed k (a cell with several
pairs of seed k, e.g. an actuator sweep, entering with their mean), and the row is the
mean of the D_k with the t-interval over the seeds (n = the number of seeds, df = n - 1):
an interval of the mean over the cells of d, treating the seeds as the independent draws.
With every seed in every cell (a full matrix) its mean equals the mean of all pooled d.

    python -m vmpc_ros.evaluation.paired A/metrics.json B/metrics.json

prints the table (markdown); for a file that cannot be read, is not a JSON list of records
(objects with the pair keys, `completed` and the metrics), holds a duplicate key, or two
lists without a common pair: `paired: error: <reason>` on stderr, exit code 2.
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
_REQUIRED = ("scenario", "speed_kmh", "controller", "completed")
_SCALAR = (str, int, float, type(None))


@dataclass(frozen=True)
class PairedStat:
    """Mean of `n` values of d [%] of one metric (pairs; the pooled row: per-seed means)."""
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
    stats: dict          # metric key -> PairedStat (the pooled row: over the seeds)
    pairs: int           # pairs where A and B both completed
    incomplete: int      # pairs where A or B did not complete (not in the stats)
    left_out: dict       # metric key -> completed pairs left out (m_A 0 or not finite, ...)


def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _key(r: dict) -> tuple:
    return tuple(r.get(k) for k in _PAIR_KEYS)


def _index(records, name: str, metrics) -> dict:
    """Key -> record; ValueError naming `name` for a wrong shape or a duplicate key."""
    if not isinstance(records, list):
        raise ValueError(f"{name}: not a list of run records (a JSON {type(records).__name__})")
    out: dict[tuple, dict] = {}
    first: dict[tuple, int] = {}
    for i, r in enumerate(records):
        if not isinstance(r, dict):
            raise ValueError(f"{name}: record {i} is not an object (a {type(r).__name__})")
        for k in _REQUIRED + tuple(metrics):
            if k not in r:
                raise ValueError(f"{name}: record {i} has no key {k!r}")
        for k in _PAIR_KEYS:
            if not isinstance(r.get(k), _SCALAR):
                raise ValueError(f"{name}: record {i}: {k} = {r[k]!r} is not a string, "
                                 "number or null")
        key = _key(r)
        if key in out:
            described = ", ".join(f"{k}={v!r}" for k, v in zip(_PAIR_KEYS, key))
            raise ValueError(f"{name}: records {first[key]} and {i} have the same "
                             f"pair key ({described}); a file without seeds needs one run per "
                             "cell")
        out[key], first[key] = r, i
    return out


def _d(ra: dict, rb: dict, m: str) -> float | None:
    """100 (m_B - m_A) / m_A, or None when m_A is 0 or not finite or m_B not finite."""
    if not (_finite(ra[m]) and _finite(rb[m])) or ra[m] == 0:
        return None
    d = 100.0 * (rb[m] - ra[m]) / ra[m]
    return d if math.isfinite(d) else None


def paired_differences(a: list[dict], b: list[dict],
                       metrics=tuple(m for m, _ in METRICS),
                       names: tuple[str, str] = ("A", "B")) -> list[CellComparison]:
    """Per cell (in A's order), then pooled by seed: the paired statistics of B against A.

    `names` name the two lists in the ValueErrors (a wrong shape, a duplicate key, no pair).
    """
    a_by, b_by = _index(a, names[0], metrics), _index(b, names[1], metrics)
    pairs = [(ra, b_by[k]) for k, ra in a_by.items() if k in b_by]
    if not pairs:
        raise ValueError("the two lists have no run in common (scenario, speed, controller, "
                         "seed, actuator)")
    cells: dict[tuple, list] = defaultdict(list)
    for ra, rb in pairs:
        cells[(ra["scenario"], ra["speed_kmh"], ra["controller"])].append((ra, rb))

    rows = []
    by_seed: dict[str, dict] = {m: defaultdict(list) for m in metrics}   # m -> seed -> cell means
    pooled_left = dict.fromkeys(metrics, 0)
    for cell, ps in cells.items():
        done = [(ra, rb) for ra, rb in ps if ra["completed"] and rb["completed"]]
        cell_stats, left = {}, {}
        for m in metrics:
            ds = [(ra.get("seed"), _d(ra, rb, m)) for ra, rb in done]
            used = [(seed, d) for seed, d in ds if d is not None]
            cell_stats[m] = PairedStat.of([d for _, d in used])
            left[m] = len(ds) - len(used)
            pooled_left[m] += left[m]
            seeds: dict = defaultdict(list)
            for seed, d in used:
                seeds[seed].append(d)
            for seed, d_seed in seeds.items():
                by_seed[m][seed].append(float(np.mean(d_seed)))
        rows.append(CellComparison(cell, cell_stats, len(done), len(ps) - len(done), left))
    pooled = {m: PairedStat.of([np.mean(v) for v in by_seed[m].values()]) for m in metrics}
    rows.append(CellComparison(("all",), pooled, sum(r.pairs for r in rows),
                               sum(r.incomplete for r in rows), pooled_left))
    return rows


def table(rows: list[CellComparison]) -> str:
    """Markdown: per cell and metric, mean d [%] and its 95 % interval ("all": by seed)."""
    names = dict(METRICS)
    keys = list(rows[0].stats)
    out = ["| road | km/h | controller | pairs | " + " | ".join(
        f"{names.get(k, k)}: mean d [95 % CI] %" for k in keys)
        + " | not both completed | left out (A 0 or not finite) |",
        "|" + "---|" * (len(keys) + 6)]
    for row in rows:
        pooled = len(row.cell) != 3
        cell = ("all (by seed)", "", "") if pooled else row.cell
        n = f"{row.pairs} ({max(s.n for s in row.stats.values())} seeds)" if pooled \
            else f"{row.pairs}"
        cells = [f"{s.mean:+.2f} [{s.low:+.2f}, {s.high:+.2f}]" for s in row.stats.values()]
        left = ", ".join(f"{names.get(k, k)} {c}" for k, c in row.left_out.items() if c) or "0"
        out.append(f"| {cell[0]} | {cell[1]} | {cell[2]} | {n} | " + " | ".join(cells)
                   + f" | {row.incomplete} | {left} |")
    return "\n".join(out) + "\n"


def _read(path: str):
    try:
        return json.loads(Path(path).read_text())
    except ValueError as exc:   # JSONDecodeError, UnicodeDecodeError
        raise ValueError(f"{path}: not JSON ({exc})") from None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("paired: error: expected two files: python -m vmpc_ros.evaluation.paired "
              "A/metrics.json B/metrics.json", file=sys.stderr)
        return 2
    try:
        rows = paired_differences(_read(argv[0]), _read(argv[1]), names=tuple(argv))
    except (OSError, ValueError) as exc:
        print(f"paired: error: {exc}", file=sys.stderr)
        return 2
    print(f"d = 100 (B - A) / A, A = {argv[0]}, B = {argv[1]}; the row 'all': the mean over "
          "the seeds of each seed's mean d over the cells, its interval over the seeds\n")
    print(table(rows), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
