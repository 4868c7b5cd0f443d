"""report.md: the comparison table of the paper's kind, and VMPC's change against the baselines.

Per scenario and speed (and sensor noise seed, when the records hold several), one row per
controller with the metrics of `vmpc_ros.sim.metrics`, then
the relative change of each VMPC variant (controllers named vmpc*) against each baseline,
(vmpc - baseline) / baseline (negative = VMPC smaller), for the four quantities of the paper's
abstract: max |e_y|, max |e_phi|, max |beta| and mean solve time.
"""

from __future__ import annotations

from collections import defaultdict

COLUMNS = (
    ("max_abs_lateral_error_m", "max abs e_y [m]", 1.0, "{:.4f}"),
    ("rms_lateral_error_m", "rms e_y [m]", 1.0, "{:.4f}"),
    ("max_abs_heading_error_rad", "max abs e_phi [deg]", 57.29577951308232, "{:.3f}"),
    ("rms_heading_error_rad", "rms e_phi [deg]", 57.29577951308232, "{:.3f}"),
    ("max_abs_sideslip_rad", "max abs beta [deg]", 57.29577951308232, "{:.3f}"),
    ("steer_min_rad", "steer min [deg]", 57.29577951308232, "{:.2f}"),
    ("steer_max_rad", "steer max [deg]", 57.29577951308232, "{:.2f}"),
    ("rms_steer_rate_rad_s", "rms steer rate [deg/s]", 57.29577951308232, "{:.3f}"),
    ("solve_time_mean_s", "step mean [ms]", 1e3, "{:.3f}"),
    ("solve_time_p99_s", "step p99 [ms]", 1e3, "{:.3f}"),
)
CLAIMS = (("max_abs_lateral_error_m", "lateral error", -56.6),
          ("max_abs_heading_error_rad", "heading error", -52.4),
          ("max_abs_sideslip_rad", "sideslip", -28.5),
          ("solve_time_mean_s", "mean solve time", -45.7))


def _speed(v) -> str:
    return f"{v:g} km/h" if isinstance(v, (int, float)) else str(v)


def render(records: list[dict], title: str, notes: list[str]) -> str:
    groups: dict[tuple, list[dict]] = defaultdict(list)
    several = len({r.get("seed") for r in records}) > 1
    for r in records:
        groups[(r["scenario"], str(r["speed_kmh"]), r.get("seed"))].append(r)
    out = [f"# {title}", ""]
    out += notes + [""]
    out.append("| scenario | speed | controller | " + " | ".join(c[1] for c in COLUMNS)
               + " | completed |")
    out.append("|" + "---|" * (len(COLUMNS) + 4))
    for (road, _, seed), rows in groups.items():
        scenario = f"{road} (seed {seed})" if several else road
        for r in rows:
            cells = [c[3].format(r[c[0]] * c[2]) for c in COLUMNS]
            done = "yes" if r["completed"] else "NO: " + r.get("outcome", "")
            out.append(f"| {scenario} | {_speed(r['speed_kmh'])} | {r['controller']} | "
                       + " | ".join(cells) + f" | {done} |")
    out += ["", "## VMPC against the baselines", "",
            "Relative change (vmpc - baseline) / baseline; negative means VMPC is smaller. "
            "The paper's best-case claims against its MPC: " +
            ", ".join(f"{name} {claim:+.1f} %" for _, name, claim in CLAIMS) + ".", ""]
    out.append("| scenario | speed | controller | baseline | " + " | ".join(c[1] for c in CLAIMS)
               + " |")
    out.append("|" + "---|" * (len(CLAIMS) + 4))
    for (road, _, seed), rows in groups.items():
        scenario = f"{road} (seed {seed})" if several else road
        by = {r["controller"]: r for r in rows}
        for name in (n for n in by if n.startswith("vmpc")):
            for base in (b for b in ("mpc", "mpc_long") if b in by):
                cells = []
                for key, _, _ in CLAIMS:
                    b, v = by[base][key], by[name][key]
                    cells.append(f"{100.0 * (v - b) / b:+.1f} %" if b else "n/a")
                out.append(f"| {scenario} | {_speed(by[name]['speed_kmh'])} | {name} | {base} | "
                           + " | ".join(cells) + " |")
    return "\n".join(out) + "\n"
