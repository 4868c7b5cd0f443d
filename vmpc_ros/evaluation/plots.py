"""PNG figures of the paper's kind (Figs. 5-34), controllers overlaid, one set per scenario/speed.

Six figures per set: trajectory (with the reference path), lateral error, heading error,
sideslip angle, front wheel angle, and controller step time, all against time except the
trajectory. Angles are shown in degrees, as in the paper.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DEG = 180.0 / np.pi
FIGURES = (
    ("lateral_error", "lateral error e_y [m]", lambda t: t.lateral_error),
    ("heading_error", "heading error e_phi [deg]", lambda t: t.heading_error * DEG),
    ("sideslip", "sideslip angle beta [deg]", lambda t: t.sideslip * DEG),
    ("front_wheel_angle", "front wheel angle [deg]", lambda t: t.steer * DEG),
    ("solve_time", "controller step time [ms]", lambda t: t.step_time * 1e3),
)


def plot_set(runs, path, directory: Path, stem: str, title: str) -> list[Path]:
    """`runs`: (label, Trace) pairs of one scenario and speed; `path`: the reference."""
    written = []
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.plot(path.x, path.y, "k--", lw=1.0, label="reference")
    for name, trace in runs:
        ax.plot(trace.x, trace.y, lw=1.2, label=name)
    ax.set_xlabel("X [m]")
    ax.set_ylabel("Y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{title}: trajectory")
    ax.legend()
    written.append(_save(fig, directory / f"{stem}_trajectory.png"))
    for key, label, value in FIGURES:
        fig, ax = plt.subplots(figsize=(7, 3.5))
        for name, trace in runs:
            ax.plot(trace.time, value(trace), lw=1.0, label=name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.set_title(f"{title}: {label.split(' [')[0]}")
        ax.grid(True, alpha=0.3)
        ax.legend()
        written.append(_save(fig, directory / f"{stem}_{key}.png"))
    return written


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
