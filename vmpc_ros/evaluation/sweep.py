"""The actuator robustness sweep: grid of plant steering lag x dead time, heat maps and table.

A cell is one (steering lag, dead time) pair of the plant; each cell runs every condition
(road x speed) of the sweep. Per controller and cell the heat maps show the fraction of the
conditions completed and the largest max |e_y| over them (over the completed runs; a cell where
a run did not complete is marked "x"). `SWEEP_LAGS` x `SWEEP_DEAD_TIMES` on the
paper's five conditions (`PAPER_CONDITIONS`) is `vmpc-eval --sweep`.

The controller's model of the actuator (`ModelValue`): the plant's own value (known), a fixed
value in seconds (mismatch), or a factor of the plant's value (`x0.5`: the plant's lag and dead
time are twice what the controller assumes).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SWEEP_LAGS = (0.05, 0.1, 0.2, 0.3)             # s
SWEEP_DEAD_TIMES = (0.0, 0.04, 0.08, 0.12)     # s
PAPER_CONDITIONS = (("double_lane", 15.0), ("double_lane", 50.0), ("double_lane", 70.0),
                    ("highway", 100.0), ("highway", 120.0))


@dataclass(frozen=True)
class ModelValue:
    """What the controller is told for one actuator value: the plant's (None), `seconds`, or
    `factor` times the plant's."""
    seconds: float | None = None
    factor: float | None = None

    @staticmethod
    def parse(text: str) -> "ModelValue":
        """'0.1' (seconds) or 'x0.5' (times the plant's); ValueError naming the problem."""
        t = text.strip()
        try:
            if t.startswith("x"):
                value = ModelValue(factor=float(t[1:]))
            else:
                value = ModelValue(seconds=float(t))
        except ValueError:
            raise ValueError(f"{text!r} is neither seconds (0.1) nor a factor of the plant's "
                             "value (x0.5)") from None
        v = value.factor if value.factor is not None else value.seconds
        if not (math.isfinite(v) and 0.0 <= v <= (10.0 if value.factor is not None else 0.5)):
            raise ValueError(f"{text!r} is out of range (seconds in [0, 0.5], a factor in [0, 10])")
        return value

    def of(self, plant_value: float) -> float:
        if self.seconds is not None:
            return self.seconds
        if self.factor is not None:
            return self.factor * plant_value
        return plant_value


def _speed(v) -> str:
    return f"{v:g} km/h" if isinstance(v, (int, float)) else str(v)


def cells(records: list[dict], controller: str) -> dict[tuple[float, float], list[dict]]:
    out: dict[tuple[float, float], list[dict]] = defaultdict(list)
    for r in records:
        if r["controller"] == controller:
            out[(r["steer_lag_s"], r["dead_time_s"])].append(r)
    return out


def heat_maps(records: list[dict], controller: str, directory: Path, title: str) -> list[Path]:
    """sweep_<controller>_completed.png and sweep_<controller>_max_ey.png."""
    by_cell = cells(records, controller)
    lags = sorted({k[0] for k in by_cell})
    deads = sorted({k[1] for k in by_cell})
    done = np.full((len(lags), len(deads)), np.nan)
    worst = np.full_like(done, np.nan)
    failed = np.zeros(done.shape, dtype=bool)
    for (lag, dead), rs in by_cell.items():
        i, j = lags.index(lag), deads.index(dead)
        ok = [r for r in rs if r["completed"]]
        done[i, j] = len(ok) / len(rs)
        failed[i, j] = len(ok) < len(rs)
        if ok:
            worst[i, j] = max(r["max_abs_lateral_error_m"] for r in ok)
    n_cond = max((len(rs) for rs in by_cell.values()), default=0)
    written = []
    for key, data, label, fmt, cmap in (
            ("completed", done, f"conditions completed (of {n_cond})", "{:.0%}", "RdYlGn"),
            ("max_ey", worst * 100.0, "max |e_y| over the conditions [cm]", "{:.1f}", "viridis")):
        fig, ax = plt.subplots(figsize=(6, 4.5))
        kwargs = {"vmin": 0.0, "vmax": 1.0} if key == "completed" else {}
        im = ax.imshow(data, origin="lower", cmap=cmap, aspect="auto", **kwargs)
        for i in range(len(lags)):
            for j in range(len(deads)):
                v = data[i, j]
                text = "n/a" if not np.isfinite(v) else fmt.format(v)
                if key == "max_ey" and failed[i, j]:
                    text += " x"
                ax.text(j, i, text, ha="center", va="center", fontsize=9, color="black",
                        bbox={"facecolor": "white", "alpha": 0.6, "lw": 0, "pad": 1})
        ax.set_xticks(range(len(deads)), [f"{d:g}" for d in deads])
        ax.set_yticks(range(len(lags)), [f"{g:g}" for g in lags])
        ax.set_xlabel("plant steering dead time [s]")
        ax.set_ylabel("plant steering lag [s]")
        ax.set_title(f"{title}\n{controller}: {label}", fontsize=10)
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        path = directory / f"sweep_{controller}_{key}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def table(records: list[dict], controllers: list[str]) -> str:
    """Markdown: per controller and cell, conditions completed and max |e_y| over them."""
    out = ["| controller | lag [s] | dead time [s] | model lag / dead [s] | completed | "
           "max abs e_y [m] | worst condition | mean step [ms] |",
           "|---|---|---|---|---|---|---|---|"]
    for name in controllers:
        for (lag, dead), rs in sorted(cells(records, name).items()):
            ok = [r for r in rs if r["completed"]]
            worst = max(rs, key=lambda r: (not r["completed"], r["max_abs_lateral_error_m"]))
            models = sorted({(r["model_steer_lag_s"], r["model_dead_time_s"]) for r in rs})
            model = ", ".join(f"{a:g} / {b:g}" for a, b in models)
            step = np.mean([r["solve_time_mean_s"] for r in rs]) * 1e3
            ey = max((r["max_abs_lateral_error_m"] for r in ok), default=math.nan)
            out.append(f"| {name} | {lag:g} | {dead:g} | {model} | {len(ok)}/{len(rs)} | "
                       f"{ey:.4f} | {worst['scenario']} {_speed(worst['speed_kmh'])}"
                       f"{'' if worst['completed'] else ' (' + worst['outcome'] + ')'} | "
                       f"{step:.3f} |")
    return "\n".join(out) + "\n"
