"""The evaluation matrix: every (scenario, speed, controller) on a fresh plant.

Each run starts on the path at the reference speed, steering straight, and ends at the end of
the path (completed) or when |e_y| exceeds 5 m (diverged, not completed). The metrics are those
of `vmpc_ros.sim.metrics`, from the plant's ground truth.

Sensing: `sensing=None` (ideal) feeds the plant's ground truth straight to the controller core
every control period (`sim.closed_loop.run_closed_loop`); a `Sensing` runs the graph's parts in
one process (`sim.sensed_loop.run_sensed_loop`): the simulated lidar and IMU with that seed,
the Localizer with localization_bridge's defaults (= config/localization_bridge.yaml) and the
controller node's tick (`CommandLoop` with its default settings).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import ControllerParams, VehicleParams
from vmpc_ros.estimation.localizer import Localizer
from vmpc_ros.loop.command_loop import CommandLoop
from vmpc_ros.sim.closed_loop import Plant, Trace, run_closed_loop
from vmpc_ros.sim.metrics import TrackingMetrics
from vmpc_ros.sim.scenarios import Scenario
from vmpc_ros.sim.sensed_loop import Sensing, run_sensed_loop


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
    cpu_time: float = math.nan  # s of this process's CPU time (time.process_time)

    @property
    def real_time_factor(self) -> float:
        simulated = float(self.trace.time[-1]) if len(self.trace.time) else 0.0
        return simulated / self.wall_time if self.wall_time > 0 else float("inf")

    @property
    def cpu_real_time_factor(self) -> float:
        """Simulated seconds per second of CPU time (less dependent on other load)."""
        simulated = float(self.trace.time[-1]) if len(self.trace.time) else 0.0
        return simulated / self.cpu_time if self.cpu_time > 0 else float("inf")

    def record(self) -> dict:
        s = self.spec
        return {"scenario": s.scenario.name,
                "speed_kmh": s.speed_kmh if s.speed_kmh is not None else "profile",
                "controller": s.controller.name, **self.metrics.as_dict(),
                "outcome": self.trace.outcome,
                "simulated_s": float(self.trace.time[-1]) if len(self.trace.time) else 0.0,
                "wall_s": self.wall_time, "cpu_s": self.cpu_time}


def run_matrix(specs: list[RunSpec], vehicle: VehicleParams,
               make_plant: Callable[[VehicleParams], Plant],
               progress: Callable[[int, RunSpec, float], None] | None = None,
               sensing: Sensing | None = None) -> Iterator[RunResult]:
    for i, spec in enumerate(specs):
        sc = spec.scenario
        if spec.speed_kmh is not None:
            speed, profile = spec.speed_kmh / 3.6, None
        else:
            speed, profile = sc.speed_at(0.0), sc.speed_at
        report = None if progress is None else (lambda frac, i=i, spec=spec: progress(i, spec, frac))
        t0, c0 = time.perf_counter(), time.process_time()
        if sensing is None:
            trace = run_closed_loop(PathTrackingController(vehicle, spec.controller),
                                    make_plant(vehicle), sc.path, speed, speed_profile=profile,
                                    progress=report)
        else:
            speeds = (np.full(sc.path.x.shape, speed) if profile is None
                      else np.asarray(sc.speed_profile, float))
            trace = run_sensed_loop(CommandLoop(vehicle, spec.controller), Localizer(),
                                    make_plant(vehicle), sc.path, speeds, sensing=sensing,
                                    progress=report)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        yield RunResult(spec, trace, trace.metrics(), wall, cpu)
