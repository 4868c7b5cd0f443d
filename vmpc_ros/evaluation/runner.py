"""The evaluation matrix: every (scenario, speed, controller, actuator) on a fresh plant.

Each run starts on the path at the reference speed, steering straight, and ends at the end of
the path (completed) or when |e_y| exceeds 5 m (diverged, not completed). The metrics are those
of `vmpc_ros.sim.metrics`, from the plant's ground truth.

Sensing: `sensing=None` (ideal) feeds the plant's ground truth straight to the controller core
every control period (`sim.closed_loop.run_closed_loop`); a `Sensing` runs the graph's parts in
one process (`sim.sensed_loop.run_sensed_loop`): the simulated lidar and IMU with that seed,
the Localizer with localization_bridge's defaults (= config/localization_bridge.yaml) and the
controller node's tick (`CommandLoop` with its default settings). A run's `RunSpec.seed`, when
set, replaces the Sensing's seed (the noise realisation), so one matrix may hold several.

A run's actuator (`RunSpec.actuator`): the plant's steering lag and dead time, and the values the
controller is told (its vehicle's `steer_time_constant` and `steer_dead_time`; equal to the
plant's unless a model mismatch is asked for). Without one the plant has its default actuator
and the controller the vehicle file's values. Runs are independent and deterministic, so
`run_matrix` may spread them over worker processes (`workers`) without changing any metric but
the timings.
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from vmpc_ros.core.controller import PathTrackingController
from vmpc_ros.core.params import ControllerParams, VehicleParams
from vmpc_ros.estimation.localizer import Localizer
from vmpc_ros.loop.command_loop import CommandLoop
from vmpc_ros.sim.actuators import ActuatorParams
from vmpc_ros.sim.closed_loop import Plant, Trace, run_closed_loop
from vmpc_ros.sim.metrics import TrackingMetrics
from vmpc_ros.sim.scenarios import Scenario
from vmpc_ros.sim.sensed_loop import Sensing, run_sensed_loop


@dataclass(frozen=True)
class Actuator:
    steer_lag: float         # s, the plant's steering time constant
    dead_time: float         # s, the plant's steering dead time
    model_steer_lag: float   # s, what the controller is told
    model_dead_time: float   # s


@dataclass(frozen=True)
class RunSpec:
    scenario: Scenario
    speed_kmh: float | None  # None: the scenario's speed profile
    controller: ControllerParams
    actuator: Actuator | None = None  # None: the plant's default, the vehicle file's model
    label: str | None = None          # the controller's name in the records (default: its own)
    seed: int | None = None           # sensor noise seed (with sensing; None: the Sensing's)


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
        act = {}
        if s.actuator is not None:
            act = {"steer_lag_s": s.actuator.steer_lag, "dead_time_s": s.actuator.dead_time,
                   "model_steer_lag_s": s.actuator.model_steer_lag,
                   "model_dead_time_s": s.actuator.model_dead_time}
        seed = {} if s.seed is None else {"seed": s.seed}
        return {"scenario": s.scenario.name,
                "speed_kmh": s.speed_kmh if s.speed_kmh is not None else "profile",
                "controller": s.label or s.controller.name, "schedule": s.controller.name,
                "qp_solver": s.controller.qp_solver, **seed, **act, **self.metrics.as_dict(),
                "outcome": self.trace.outcome,
                "simulated_s": float(self.trace.time[-1]) if len(self.trace.time) else 0.0,
                "wall_s": self.wall_time, "cpu_s": self.cpu_time}


def run_one(spec: RunSpec, vehicle: VehicleParams, make_plant: Callable[..., Plant],
            progress: Callable[[float], None] | None = None,
            sensing: Sensing | None = None) -> RunResult:
    """One run on a fresh plant and controller (with `sensing`: a fresh CommandLoop and
    Localizer too)."""
    sc = spec.scenario
    if spec.speed_kmh is not None:
        speed, profile = spec.speed_kmh / 3.6, None
    else:
        speed, profile = sc.speed_at(0.0), sc.speed_at
    model_vehicle, plant = vehicle, None
    if spec.actuator is not None:
        a = spec.actuator
        model_vehicle = dataclasses.replace(vehicle, steer_time_constant=a.model_steer_lag,
                                            steer_dead_time=a.model_dead_time)
        plant = make_plant(vehicle, ActuatorParams(a.steer_lag, a.dead_time))
    plant = make_plant(vehicle) if plant is None else plant
    if sensing is not None and spec.seed is not None:
        sensing = dataclasses.replace(sensing, seed=spec.seed)
    t0, c0 = time.perf_counter(), time.process_time()
    if sensing is None:
        trace = run_closed_loop(PathTrackingController(model_vehicle, spec.controller), plant,
                                sc.path, speed, speed_profile=profile, progress=progress)
    else:
        speeds = (np.full(sc.path.x.shape, speed) if profile is None
                  else np.asarray(sc.speed_profile, float))
        trace = run_sensed_loop(CommandLoop(model_vehicle, spec.controller), Localizer(), plant,
                                sc.path, speeds, sensing=sensing, progress=progress)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return RunResult(spec, trace, trace.metrics(), wall, cpu)


def run_matrix(specs: list[RunSpec], vehicle: VehicleParams,
               make_plant: Callable[..., Plant],
               progress: Callable[[int, RunSpec, float], None] | None = None,
               sensing: Sensing | None = None, workers: int = 1) -> Iterator[RunResult]:
    """The runs in the order of `specs`; with workers > 1 on that many local processes
    (`make_plant` must then be picklable, e.g. a plant class; no progress within a run)."""
    if workers <= 1 or len(specs) <= 1:
        for i, spec in enumerate(specs):
            report = None if progress is None else (lambda f, i=i, spec=spec: progress(i, spec, f))
            yield run_one(spec, vehicle, make_plant, report, sensing)
        return
    with ProcessPoolExecutor(max_workers=min(workers, len(specs))) as pool:
        futures = [pool.submit(run_one, spec, vehicle, make_plant, None, sensing)
                   for spec in specs]
        for i, (spec, fut) in enumerate(zip(specs, futures)):
            if progress is not None:
                progress(i, spec, 0.0)
            yield fut.result()
