"""The tuning study's report: report.md (Pareto front, chosen trial, start) and PNG plots.

pareto.png: every completed trial in the objective plane (f1 = worst max |e_y|, f2 = worst rms
steering rate; vmpc_ros.tuning.study), infeasible trials (a run did not complete) marked x, the
Pareto front of the feasible trials joined, the starting point and the chosen trial labelled.
history.png: f1 by trial number with the running best of the feasible trials.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from vmpc_ros.tuning.study import WEIGHT_KEYS, TrialRow  # noqa: E402

# table headings of the global weights (other decision variables under their own names)
HEADINGS = dict(zip(WEIGHT_KEYS, ("q_y", "q_phi", "R", "rho")))


def plots(trials: list[TrialRow], front: list[TrialRow], chosen: TrialRow | None,
          directory: Path, title: str) -> list[Path]:
    ok = [t for t in trials if t.failed_runs == 0]
    bad = [t for t in trials if t.failed_runs > 0]
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    ax.scatter([t.rms_steer_rate_rad_s for t in ok], [100 * t.max_abs_lateral_error_m for t in ok],
               s=18, color="tab:blue", label="feasible trial")
    if bad:
        ax.scatter([t.rms_steer_rate_rad_s for t in bad],
                   [100 * t.max_abs_lateral_error_m for t in bad], marker="x", color="tab:red",
                   label="a run did not complete")
    if front:
        f = sorted(front, key=lambda t: t.rms_steer_rate_rad_s)
        ax.plot([t.rms_steer_rate_rad_s for t in f], [100 * t.max_abs_lateral_error_m for t in f],
                "-o", color="tab:orange", ms=5, label="Pareto front")
    for t, label, color in ((next((t for t in trials if t.start), None), "start", "black"),
                            (chosen, "chosen", "tab:green")):
        if t is not None:
            ax.scatter([t.rms_steer_rate_rad_s], [100 * t.max_abs_lateral_error_m], s=90,
                       facecolors="none", edgecolors=color, linewidths=2, label=label)
    ax.set_xlabel("worst rms steering rate over the suite [rad/s]")
    ax.set_ylabel("worst max |e_y| over the suite [cm]")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written = [directory / "pareto.png"]
    fig.savefig(written[0], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 3.5))
    nums = [t.number for t in trials]
    ax.plot(nums, [100 * t.max_abs_lateral_error_m for t in trials], ".", color="tab:blue",
            label="trial")
    best, run = [], float("inf")
    for t in trials:
        if t.failed_runs == 0:
            run = min(run, t.max_abs_lateral_error_m)
        best.append(100 * run)
    ax.step(nums, best, where="post", color="tab:green", label="best feasible so far")
    ax.set_xlabel("trial")
    ax.set_ylabel("worst max |e_y| [cm]")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(directory / "history.png")
    fig.savefig(written[1], dpi=110)
    plt.close(fig)
    return written


def _row(t: TrialRow, tag: str, names) -> str:
    w = " | ".join(f"{t.values[k]:.4g}" for k in names)
    return (f"| {t.number} | {tag} | {w} | {t.max_abs_lateral_error_m:.4f} | "
            f"{t.rms_steer_rate_rad_s:.4f} | {t.failed_runs} |")


def markdown(trials: list[TrialRow], front: list[TrialRow], chosen: TrialRow | None,
             header: list[str], names=WEIGHT_KEYS) -> str:
    names = tuple(names)
    heads = " | ".join(HEADINGS.get(k, k) for k in names)
    out = ["# vmpc-tune", "", *header, "",
           f"| trial | | {heads} | worst max abs e_y [m] | worst rms steer rate "
           "[rad/s] | failed runs |", "|---|---|" + "---|" * len(names) + "---|---|---|"]
    start = next((t for t in trials if t.start), None)
    shown = []
    if start is not None:
        out.append(_row(start, "start, chosen" if chosen is start else "start", names))
        shown.append(start.number)
    if chosen is not None and chosen is not start:
        out.append(_row(chosen, "chosen", names))
        shown.append(chosen.number)
    for t in front:
        if t.number not in shown:
            out.append(_row(t, "Pareto", names))
    ok = sum(1 for t in trials if t.failed_runs == 0)
    out += ["", f"{len(trials)} trials, {ok} feasible (every run completed), "
                f"{len(front)} on the Pareto front.", "", "![Pareto](pareto.png)",
            "![history](history.png)", ""]
    return "\n".join(out)
