"""Closed loop: plant -> tracking error -> controller -> plant, at the controller's period.

Per tick (period T = `control_period`): the plant's ground-truth pose and velocities are
projected onto the reference path (eq. 3 and its rates), the curvature is previewed at the arc
lengths of the controller's schedule, the controller returns a front wheel angle, and the plant
integrates for T with that command and the reference speed. The run ends at the end of the path
(outcome `completed`), after `max_time` (`timeout`), when |e_y| exceeds `divergence_limit`
(`diverged`), or when the plant's integration fails, e.g. a wheel model dividing by zero after
the vehicle spun (`plant_failure: <reason>`); only `completed` counts as completed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.path import PathErrorState, ReferencePath, tracking_error
from vmpc_ros.sim.metrics import TrackingMetrics, tracking_metrics
from vmpc_ros.sim.plant import PlantState


class Plant(Protocol):
    def reset(self, x: float, y: float, yaw: float, speed: float,
              steer: float = 0.0) -> PlantState: ...

    def advance(self, steer_command: float, speed_command: float,
                duration: float) -> PlantState: ...


@dataclass(frozen=True)
class Trace:
    time: np.ndarray
    x: np.ndarray
    y: np.ndarray
    speed: np.ndarray
    lateral_error: np.ndarray
    heading_error: np.ndarray
    sideslip: np.ndarray
    steer: np.ndarray           # applied front wheel angle (plant)
    steer_command: np.ndarray
    build_time: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    statuses: tuple[str, ...]
    completed: bool
    outcome: str
    rebuilds: int
    # with sensing (vmpc_ros.sim.sensed_loop); None from run_closed_loop
    speed_command: np.ndarray | None = None       # m/s, the loop's speed command per tick
    localization_error: np.ndarray | None = None  # m, |odometry position - truth| per tick

    @property
    def step_time(self) -> np.ndarray:
        return self.build_time + self.solve_time

    def metrics(self) -> TrackingMetrics:
        return tracking_metrics(self.time, self.lateral_error, self.heading_error, self.sideslip,
                                self.steer, self.step_time, self.completed)


def run_end(path: ReferencePath, err: PathErrorState, end_margin: float,
            divergence_limit: float) -> str | None:
    """The outcome at this ground-truth tracking error: `completed` within `end_margin` of the
    path's end, `diverged` beyond `divergence_limit` of lateral error, else None (running)."""
    if err.s >= path.length - end_margin:
        return "completed"
    if abs(err.e_y) > divergence_limit:
        return "diverged"
    return None


def run_closed_loop(controller: PathTrackingController, plant: Plant,
                    path: ReferencePath, speed: float, *, lateral_offset: float = 0.0,
                    max_time: float | None = None, end_margin: float = 2.0,
                    divergence_limit: float = 5.0,
                    speed_profile: Callable[[float], float] | None = None,
                    progress: Callable[[float], None] | None = None) -> Trace:
    """`speed` is the reference speed (m/s), or the start speed when `speed_profile` (arc length
    -> reference speed) is given. `progress` is called about once per simulated second with the
    fraction of the path done."""
    period = controller.params.control_period
    heading0 = float(path.heading[0])
    state = plant.reset(path.x[0] - lateral_offset * np.sin(heading0),
                        path.y[0] + lateral_offset * np.cos(heading0), heading0, speed)
    controller.reset()
    if max_time is None:
        max_time = 3.0 * path.length / speed + 10.0
    ticks_per_report = max(1, int(round(1.0 / period)))
    speed_ref = speed
    rows, statuses = [], []
    steer_cmd, s_hint, outcome = 0.0, 0.0, "timeout"
    window = max(10.0, 3.0 * speed * period + 5.0)
    while state.time < max_time:
        err = tracking_error(path, state.x, state.y, state.yaw, state.v_x, state.v_y,
                             state.yaw_rate, s_hint=s_hint, window=window)
        s_hint = err.s
        end = run_end(path, err, end_margin, divergence_limit)
        if end is not None:
            outcome = end
            break
        if speed_profile is not None:
            speed_ref = speed_profile(err.s)
        if progress is not None and len(rows) % ticks_per_report == 0:
            progress(err.s / path.length)
        kappa = path.curvature_at(controller.preview_arc_lengths(err.s, state.v_x))
        res = controller.step(err.state_vector(), state.v_x, kappa, steer_cmd)
        steer_cmd = res.steer
        rows.append((state.time, state.x, state.y, state.speed, err.e_y, err.e_phi,
                     state.sideslip, state.steer, steer_cmd, res.build_time, res.solve_time,
                     res.iterations))
        statuses.append(res.status)
        try:
            state = plant.advance(steer_cmd, speed_ref, period)
        except (ArithmeticError, ValueError) as exc:
            outcome = f"plant_failure: {type(exc).__name__}: {exc}"
            break
    a = np.array(rows, dtype=float).reshape(-1, 12)
    return Trace(*(a[:, i].copy() for i in range(11)), iterations=a[:, 11].astype(int),
                 statuses=tuple(statuses), completed=outcome == "completed", outcome=outcome,
                 rebuilds=controller.rebuilds)
