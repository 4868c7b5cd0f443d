"""A tuning study of the controller over a scenario suite (Optuna).

Decision variables (`SearchSpace`, built by `search_space` from the starting controller YAML,
the chosen searches and the suite's speeds):
  weights       the QP cost weights of eq. (23), one set for every speed: Q = diag(q_y, q_phi)
                on the lateral and heading error, R on each steering increment, rho on the
                squared relaxation factor (log-uniform, `WEIGHT_BOUNDS`);
  band-weights  the same four weights per speed band of the `by_speed` schedule, written as the
                band's own `weights` (they replace the global ones in that band);
  schedule      per speed band: N_s (the count of the first, short ZOH segment), the count and
                the step length T_l of the second (long) segment and N_c (`SCHEDULE_BOUNDS`; N_c
                is capped at the band's N_p, so that every draw is a valid controller).
Only the bands the suite's speeds fall in are searched (a band no run reaches would be a free
variable the score does not see); the others keep the starting values. The start lies inside
every range (a range is widened to it), and trial 0 of a new study is the starting point.

A trial evaluates one controller on every run of the suite (road x speed x actuator cell,
`evaluation.runner.RunSpec`), each an independent deterministic closed loop (fixed sensor seed),
so the same trial gives the same score on any worker.

Objectives (both minimised, Optuna multi-objective with a seeded TPE sampler):
  f1 = max over the runs of max |e_y|       [m]
  f2 = max over the runs of rms(d delta / dt) [rad/s]
Constraint: every run completes; c = number of runs that did not (a trial with c > 0 is
infeasible: `Trial.set_constraint`, which the sampler and `best_trials` honour).

The controller written out (`choose`): among the feasible trials, the one with the smallest f1
whose f2 is at most `steer_rate_ratio` times the starting point's f2 (trial 0 is always the
starting point, so the choice is never worse on f1 than the start on the tuning suite).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping

from vmpc_ros.core.params import (
    WEIGHT_FIELDS,
    ConfigError,
    ControllerParams,
    controller_from_mapping,
)

WEIGHT_KEYS = tuple(WEIGHT_FIELDS)  # lateral_error, heading_error, steer_increment, slack
STUDY_NAME = "vmpc-tune"
SEARCHES = ("weights", "band-weights", "schedule")
# log-uniform bounds of each weight (units as in config/controller.yaml `weights`)
WEIGHT_BOUNDS = {
    "lateral_error": (1.0, 1.0e4),      # 1/m^2
    "heading_error": (1.0, 1.0e4),      # 1/rad^2
    "steer_increment": (1.0, 1.0e4),    # 1/rad^2
    "slack": (1.0e1, 1.0e5),            # 1
}
# integer bounds of a band's horizon: N_s short steps, the long segment's steps, N_c free moves
# (at most 30 + 16 = 46 prediction points and 32 moves: a QP of at most 33 variables)
SCHEDULE_BOUNDS = {
    "short_steps": (8, 30),
    "long_steps": (4, 16),
    "long_dt": (0.05, 0.25),     # s, in steps of LONG_DT_STEP
    "control_horizon": (4, 32),
}
LONG_DT_STEP = 0.01  # s


@dataclass(frozen=True)
class Dimension:
    """One decision variable: Optuna's parameter `name` (also the key in trials.json), its
    bounds (inclusive) and the starting controller's value."""
    name: str
    low: float
    high: float
    start: float
    integer: bool = False      # integer-uniform
    step: float | None = None  # uniform on this grid; neither: log-uniform float

    def suggest(self, trial) -> float | int:
        if self.integer:
            return trial.suggest_int(self.name, int(self.low), int(self.high))
        if self.step is not None:
            return trial.suggest_float(self.name, self.low, self.high, step=self.step)
        return trial.suggest_float(self.name, self.low, self.high, log=True)

    @property
    def kind(self) -> str:
        return "int" if self.integer else (f"step {self.step:g}" if self.step else "log")


@dataclass(frozen=True)
class SearchSpace:
    dimensions: tuple[Dimension, ...]
    searches: tuple[str, ...] = ("weights",)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.dimensions)

    def start(self) -> dict[str, float]:
        return {d.name: d.start for d in self.dimensions}

    def suggest(self, trial) -> dict[str, float]:
        return {d.name: d.suggest(trial) for d in self.dimensions}

    def describe(self) -> str:
        """The searches and every range, for the study's record and the report."""
        return "; ".join([f"search {', '.join(self.searches)}"] + [
            f"{d.name} {d.kind} [{d.low:g}, {d.high:g}]"
            for d in self.dimensions])


@dataclass(frozen=True)
class Score:
    """A trial's objectives and constraint over the suite."""
    max_abs_lateral_error_m: float   # f1
    rms_steer_rate_rad_s: float      # f2
    failed_runs: int                 # c
    runs: int

    @property
    def feasible(self) -> bool:
        return self.failed_runs == 0


def _band_prefix(i: int) -> str:
    return f"by_speed[{i}]."


def _bands(tree: Mapping[str, Any]) -> list | None:
    """The `by_speed` list of the tree's `schedule:` entry (None when it is not speed-banded)."""
    entry = tree["schedules"][tree["schedule"]]
    if isinstance(entry, Mapping) and "by_speed" in entry:
        return entry["by_speed"]
    return None


def _widened(low: float, high: float, start: float) -> tuple[float, float]:
    return min(low, start), max(high, start)


def search_space(tree: Mapping[str, Any], searches: Iterable[str],
                 speeds: Iterable[float]) -> SearchSpace:
    """The decision variables of `searches` (from SEARCHES) for the tree's `schedule:`
    controller, on a suite at `speeds` (m/s). ConfigError naming the problem: an unknown
    search, weights with band-weights, a band search of a controller without `by_speed`, a
    schedule band whose first segment is not the only one or followed by one long segment."""
    searches = tuple(dict.fromkeys(searches))
    for s in searches:
        if s not in SEARCHES:
            raise ConfigError(f"unknown search {s!r} (one of {', '.join(SEARCHES)})")
    if not searches:
        raise ConfigError(f"nothing to search (give one or more of {', '.join(SEARCHES)})")
    if "weights" in searches and "band-weights" in searches:
        raise ConfigError("search weights and band-weights together: a band's own weights "
                          "replace the global ones in every band the suite reaches")
    start = controller_from_mapping(tree)
    dims: list[Dimension] = []
    if "weights" in searches:
        for key, field in WEIGHT_FIELDS.items():
            value = float(getattr(start, field))
            dims.append(Dimension(key, *_widened(*WEIGHT_BOUNDS[key], value), value))
    band_search = [s for s in searches if s != "weights"]
    if band_search:
        raw = _bands(tree)
        if raw is None:
            raise ConfigError(f"search {', '.join(band_search)} needs a by_speed schedule: "
                              f"schedules.{tree['schedule']} has no speed bands")
        reached = sorted({start.band_index(v) for v in speeds})
        for i in reached:
            band, pre = start.bands[i], _band_prefix(i)
            if "band-weights" in searches:
                own = band.weights_of(start)
                for key, field in WEIGHT_FIELDS.items():
                    dims.append(Dimension(pre + "weights." + key,
                                          *_widened(*WEIGHT_BOUNDS[key], own[field]),
                                          own[field]))
            if "schedule" in searches:
                segs = raw[i]["steps"]
                if len(segs) > 2:
                    raise ConfigError(f"search schedule: schedules.{tree['schedule']}.by_speed"
                                      f"[{i}] has {len(segs)} segments (at most two: short "
                                      "steps, then long steps)")
                counts = [("short_steps", int(segs[0]["count"]))]
                if len(segs) == 2:
                    counts.append(("long_steps", int(segs[1]["count"])))
                counts.append(("control_horizon", band.control_horizon))
                for key, value in counts:
                    dims.append(Dimension(pre + key, *_widened(*SCHEDULE_BOUNDS[key], value),
                                          value, integer=True))
                if len(segs) == 2:
                    dt = float(segs[1]["dt"])
                    low, high = _widened(*SCHEDULE_BOUNDS["long_dt"], dt)
                    if abs(dt - round(dt / LONG_DT_STEP) * LONG_DT_STEP) > 1e-9:
                        raise ConfigError(f"search schedule: schedules.{tree['schedule']}"
                                          f".by_speed[{i}] long step dt = {dt:g} s is not a "
                                          f"multiple of {LONG_DT_STEP:g} s")
                    dims.append(Dimension(pre + "long_dt", low, high, dt, step=LONG_DT_STEP))
    return SearchSpace(tuple(dims), searches)


def apply(tree: Mapping[str, Any], values: Mapping[str, float]) -> dict:
    """A copy of a controller YAML tree with the decision variables `values` written in:
    `weights.<key>` for a global weight, the band's own `weights.<key>`, the counts of its
    segments and its `control_horizon` (capped at the band's prediction steps)."""
    out = copy.deepcopy(dict(tree))
    out["weights"] = dict(out.get("weights") or {})
    for key in WEIGHT_KEYS:
        if key in values:
            out["weights"][key] = float(values[key])
    bands = _bands(out)
    for i, band in enumerate(bands or []):
        pre = _band_prefix(i)
        mine = {k[len(pre):]: v for k, v in values.items() if k.startswith(pre)}
        if not mine:
            continue
        for key in WEIGHT_KEYS:
            if "weights." + key in mine:
                band.setdefault("weights", {})[key] = float(mine["weights." + key])
        segs = band["steps"]
        if "short_steps" in mine:
            segs[0]["count"] = int(mine["short_steps"])
        if "long_steps" in mine:
            segs[1]["count"] = int(mine["long_steps"])
        if "long_dt" in mine:
            segs[1]["dt"] = round(float(mine["long_dt"]), 6)
        if "control_horizon" in mine:
            steps = sum(int(s["count"]) for s in segs)
            band["control_horizon"] = min(int(mine["control_horizon"]), steps)
    return out


def controller_of(tree: Mapping[str, Any], values: Mapping[str, float],
                  where: str = "vmpc-tune") -> ControllerParams:
    """The `schedule:` controller of the tree with these decision variables, validated
    (vmpc_ros.core.params; ConfigError names the key)."""
    return controller_from_mapping(apply(tree, values), None, where)


def score(records: list[dict]) -> Score:
    """f1, f2, c of a trial from its runs' records (metrics.json rows)."""
    finite = [r for r in records if math.isfinite(r["max_abs_lateral_error_m"])]
    f1 = max((r["max_abs_lateral_error_m"] for r in finite), default=math.inf)
    f2 = max((r["rms_steer_rate_rad_s"] for r in records
              if math.isfinite(r["rms_steer_rate_rad_s"])), default=math.inf)
    return Score(f1, f2, sum(1 for r in records if not r["completed"]), len(records))


def create_study(storage_path: str, seed: int):
    """The study in the SQLite file `storage_path` (new or resumed). The sampler's seed is
    `seed` plus the number of trials already there, so that a resumed study does not repeat
    the first trials' draws."""
    import optuna
    # errors only: a trial that raises (Ctrl-C included) is re-raised by optimize, and its
    # warning would print the traceback a second time
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    storage = f"sqlite:///{storage_path}"
    done = 0
    try:
        done = len(optuna.load_study(study_name=STUDY_NAME, storage=storage).trials)
    except KeyError:
        pass
    sampler = optuna.samplers.TPESampler(seed=seed + done, n_startup_trials=5,
                                         multivariate=True)
    return optuna.create_study(study_name=STUDY_NAME, storage=storage, sampler=sampler,
                               directions=["minimize", "minimize"], load_if_exists=True)


def run_trials(study, n_trials: int, tree: Mapping[str, Any], space: SearchSpace,
               evaluate: Callable[[ControllerParams], list[dict]],
               on_trial: Callable[[int, dict, Score], None] | None = None) -> None:
    """`n_trials` more trials; the first trial of a new study is the starting point.
    `evaluate(controller)` returns the records of every run of the suite."""
    if not study.trials and n_trials > 0:
        study.enqueue_trial(space.start(), user_attrs={"start": True})

    def objective(trial):
        values = space.suggest(trial)
        s = score(evaluate(controller_of(tree, values)))
        trial.set_user_attr("failed_runs", s.failed_runs)
        trial.set_constraint("failed_runs", s.failed_runs)  # feasible when <= 0
        trial.set_user_attr("runs", s.runs)
        if on_trial is not None:
            on_trial(trial.number, values, s)
        return s.max_abs_lateral_error_m, s.rms_steer_rate_rad_s

    if n_trials > 0:
        study.optimize(objective, n_trials=n_trials, catch=())


@dataclass(frozen=True)
class TrialRow:
    number: int
    values: dict    # decision variable -> value (SearchSpace.names)
    max_abs_lateral_error_m: float
    rms_steer_rate_rad_s: float
    failed_runs: int
    start: bool


def rows(study, names: Iterable[str] = WEIGHT_KEYS) -> list[TrialRow]:
    import optuna
    names = tuple(names)
    out = []
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        out.append(TrialRow(t.number, {k: t.params[k] for k in names}, t.values[0],
                            t.values[1], int(t.user_attrs.get("failed_runs", 1)),
                            bool(t.user_attrs.get("start", False))))
    return out


def pareto(trials: list[TrialRow]) -> list[TrialRow]:
    """The feasible trials no other feasible trial dominates (both objectives minimised)."""
    ok = [t for t in trials if t.failed_runs == 0]

    def dominated(a: TrialRow) -> bool:
        return any(b.max_abs_lateral_error_m <= a.max_abs_lateral_error_m
                   and b.rms_steer_rate_rad_s <= a.rms_steer_rate_rad_s
                   and (b.max_abs_lateral_error_m, b.rms_steer_rate_rad_s)
                   != (a.max_abs_lateral_error_m, a.rms_steer_rate_rad_s) for b in ok)
    return sorted((t for t in ok if not dominated(t)), key=lambda t: t.max_abs_lateral_error_m)


def choose(trials: list[TrialRow], steer_rate_ratio: float) -> TrialRow | None:
    """The feasible trial with the smallest f1 among those with f2 <= ratio x the start's f2
    (None when no trial is feasible)."""
    start = next((t for t in trials if t.start), None)
    cap = math.inf if start is None else steer_rate_ratio * start.rms_steer_rate_rad_s
    ok = [t for t in trials if t.failed_runs == 0 and t.rms_steer_rate_rad_s <= cap]
    return min(ok, key=lambda t: (t.max_abs_lateral_error_m, t.number), default=None)
