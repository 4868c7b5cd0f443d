"""A tuning study of the controller's cost weights over a scenario suite (Optuna).

Decision variables (log-uniform over `SearchSpace`): the weights of the QP cost (eq. 23)
Q = diag(q_y, q_phi) on the lateral and heading error, R on each steering increment and rho on
the squared relaxation factor. A trial evaluates one weight set on every run of the suite
(road x speed x actuator cell, `evaluation.runner.RunSpec`), each an independent deterministic
closed loop (fixed sensor seed), so the same trial gives the same score on any worker.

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
from typing import Any, Callable, Mapping

from vmpc_ros.core.params import ControllerParams, controller_from_mapping

WEIGHT_KEYS = ("lateral_error", "heading_error", "steer_increment", "slack")
STUDY_NAME = "vmpc-tune"


@dataclass(frozen=True)
class SearchSpace:
    """Log-uniform bounds of each weight (units as in config/controller.yaml `weights`)."""
    lateral_error: tuple[float, float] = (1.0, 1.0e4)      # 1/m^2
    heading_error: tuple[float, float] = (1.0, 1.0e4)      # 1/rad^2
    steer_increment: tuple[float, float] = (1.0, 1.0e4)    # 1/rad^2
    slack: tuple[float, float] = (1.0e1, 1.0e5)            # 1

    def bounds(self, key: str) -> tuple[float, float]:
        return getattr(self, key)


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


def with_weights(tree: Mapping[str, Any], weights: Mapping[str, float]) -> dict:
    """A copy of a controller YAML tree with `weights.<key>` replaced."""
    out = copy.deepcopy(dict(tree))
    out["weights"] = dict(out.get("weights") or {})
    for key in WEIGHT_KEYS:
        if key in weights:
            out["weights"][key] = float(weights[key])
    return out


def controller_of(tree: Mapping[str, Any], weights: Mapping[str, float],
                  where: str = "vmpc-tune") -> ControllerParams:
    """The `schedule:` controller of the tree with these weights, validated
    (vmpc_ros.core.params; ConfigError names the key)."""
    return controller_from_mapping(with_weights(tree, weights), None, where)


def start_weights(tree: Mapping[str, Any]) -> dict[str, float]:
    c = controller_from_mapping(tree)
    return {"lateral_error": c.weight_lateral_error, "heading_error": c.weight_heading_error,
            "steer_increment": c.weight_steer_increment, "slack": c.weight_slack}


def score(records: list[dict]) -> Score:
    """f1, f2, c of a trial from its runs' records (metrics.json rows)."""
    finite = [r for r in records if math.isfinite(r["max_abs_lateral_error_m"])]
    f1 = max((r["max_abs_lateral_error_m"] for r in finite), default=math.inf)
    f2 = max((r["rms_steer_rate_rad_s"] for r in records
              if math.isfinite(r["rms_steer_rate_rad_s"])), default=math.inf)
    return Score(f1, f2, sum(1 for r in records if not r["completed"]), len(records))


def suggest(trial, space: SearchSpace) -> dict[str, float]:
    return {k: trial.suggest_float(k, *space.bounds(k), log=True) for k in WEIGHT_KEYS}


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
    """`n_trials` more trials; the first trial of a new study is the starting point's weights.
    `evaluate(controller)` returns the records of every run of the suite."""
    if not study.trials and n_trials > 0:
        study.enqueue_trial(start_weights(tree), user_attrs={"start": True})

    def objective(trial):
        weights = suggest(trial, space)
        s = score(evaluate(controller_of(tree, weights)))
        trial.set_user_attr("failed_runs", s.failed_runs)
        trial.set_constraint("failed_runs", s.failed_runs)  # feasible when <= 0
        trial.set_user_attr("runs", s.runs)
        if on_trial is not None:
            on_trial(trial.number, weights, s)
        return s.max_abs_lateral_error_m, s.rms_steer_rate_rad_s

    if n_trials > 0:
        study.optimize(objective, n_trials=n_trials, catch=())


@dataclass(frozen=True)
class TrialRow:
    number: int
    weights: dict
    max_abs_lateral_error_m: float
    rms_steer_rate_rad_s: float
    failed_runs: int
    start: bool


def rows(study) -> list[TrialRow]:
    import optuna
    out = []
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
        out.append(TrialRow(t.number, {k: t.params[k] for k in WEIGHT_KEYS}, t.values[0],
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
