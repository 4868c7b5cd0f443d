"""The evaluation matrix: every (scenario, speed, controller) on a fresh plant.

Each run starts on the path at the reference speed, steering straight, and ends at the end of
the path (completed) or when |e_y| exceeds 5 m (diverged, not completed). The metrics are those
of `vmpc_ros.sim.metrics`, from the plant's ground truth.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Iterator

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import ControllerParams, VehicleParams
from vmpc_ros.sim.closed_loop import Plant, Trace, run_closed_loop
from vmpc_ros.sim.metrics import TrackingMetrics
from vmpc_ros.sim.scenarios import Scenario


@dataclass(frozen=True)
class RunSpec:
    scenario: Scenario
    speed_kmh: float | None  # None: the scenario's speed profile
    controller: ControllerParams


@dataclass(frozen=True)
class RunResult:
    spec: RunSpec
    trace: Trace
    metrics: TrackingMetrics
    wall_time: float

    @property
    def real_time_factor(self) -> float:
        simulated = float(self.trace.time[-1]) if len(self.trace.time) else 0.0
        return simulated / self.wall_time if self.wall_time > 0 else float("inf")

    def record(self) -> dict:
        s = self.spec
        return {"scenario": s.scenario.name,
                "speed_kmh": s.speed_kmh if s.speed_kmh is not None else "profile",
                "controller": s.controller.name, **self.metrics.as_dict(),
                "outcome": self.trace.outcome,
                "simulated_s": float(self.trace.time[-1]) if len(self.trace.time) else 0.0,
                "wall_s": self.wall_time}


def run_matrix(specs: list[RunSpec], vehicle: VehicleParams,
               make_plant: Callable[[VehicleParams], Plant],
               progress: Callable[[int, RunSpec, float], None] | None = None) -> Iterator[RunResult]:
    for i, spec in enumerate(specs):
        sc = spec.scenario
        if spec.speed_kmh is not None:
            speed, profile = spec.speed_kmh / 3.6, None
        else:
            speed, profile = sc.speed_at(0.0), sc.speed_at
        report = None if progress is None else (lambda frac, i=i, spec=spec: progress(i, spec, frac))
        t0 = time.perf_counter()
        trace = run_closed_loop(PathTrackingController(vehicle, spec.controller),
                                make_plant(vehicle), sc.path, speed, speed_profile=profile,
                                progress=report)
        wall = time.perf_counter() - t0
        yield RunResult(spec, trace, trace.metrics(), wall)
