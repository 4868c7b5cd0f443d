"""Tracking metrics of a closed-loop run (the keys of the evaluation's metrics.json).

All from the plant's ground truth: lateral and heading error against the reference path
(eq. 3), sideslip angle beta of the centre of mass, the front wheel angle actually applied, its
rate (finite differences over the control period), and the controller's step time.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class TrackingMetrics:
    max_abs_lateral_error_m: float
    rms_lateral_error_m: float
    max_abs_heading_error_rad: float
    rms_heading_error_rad: float
    max_abs_sideslip_rad: float
    steer_min_rad: float
    steer_max_rad: float
    rms_steer_rate_rad_s: float
    solve_time_mean_s: float
    solve_time_p99_s: float
    solve_time_max_s: float
    completed: bool

    def as_dict(self) -> dict:
        return asdict(self)


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(a)))) if len(a) else float("nan")


def tracking_metrics(time: np.ndarray, lateral_error: np.ndarray, heading_error: np.ndarray,
                     sideslip: np.ndarray, steer: np.ndarray, step_time: np.ndarray,
                     completed: bool) -> TrackingMetrics:
    steer_rate = np.diff(steer) / np.diff(time) if len(time) > 1 else np.zeros(0)
    return TrackingMetrics(
        max_abs_lateral_error_m=float(np.max(np.abs(lateral_error))),
        rms_lateral_error_m=rms(lateral_error),
        max_abs_heading_error_rad=float(np.max(np.abs(heading_error))),
        rms_heading_error_rad=rms(heading_error),
        max_abs_sideslip_rad=float(np.max(np.abs(sideslip))),
        steer_min_rad=float(np.min(steer)),
        steer_max_rad=float(np.max(steer)),
        rms_steer_rate_rad_s=rms(steer_rate),
        solve_time_mean_s=float(np.mean(step_time)),
        solve_time_p99_s=float(np.percentile(step_time, 99)),
        solve_time_max_s=float(np.max(step_time)),
        completed=bool(completed),
    )
