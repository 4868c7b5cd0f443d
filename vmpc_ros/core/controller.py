"""The VMPC / MPC path-tracking controller: one `step()` per control tick.

Per tick (paper Sections 3.1-3.4):
1. the error model of eq. (11) at the current speed (clamped below at `min_model_speed`);
2. one exact discretization (eq. 18) per distinct (dt, hold) pair of the schedule;
3. the prediction of eq. (22) by rolling the per-step models, with the curvature previewed at
   the middle of each step (`preview_arc_lengths`: arc length the vehicle covers by then at the
   current speed);
4. the QP of eq. (25), warm-started; the command is u(k) = u(k-1) + du_0 (eq. 26).

The output reference eta_ref of eq. (23) is e_y = 0 and, with `heading_reference =
steady_state` (default), the steady-state cornering heading error of the previewed curvature at
each point (`ErrorDynamics.steady_state_heading_error`); `zero` tracks e_phi = 0 literally,
which makes the heading weight trade lateral error against the sideslip in every bend.

Steering actuator (vehicle `steer_time_constant` tau, `steer_dead_time` D; `models_actuator`
when either is positive): with tau > 0 the model carries the wheel angle as a fifth state and
the command is its input (`vmpc_ros.core.model`); the controller estimates the wheel angle from
its own commands (`vmpc_ros.core.actuator.CommandHistory`) unless the caller passes it as the
fifth entry of the state. With D > 0 the state is first rolled forward over the commands in
flight, by exact ZOH steps of eq. (18), to t + D, when the new command starts acting, and the
curvature is previewed from there (`preview_arc_lengths`). `compensate_delays` does the same
over the age of a measurement (and an extra known `actuation_delay`, added to D).

Speed-dependent steering bounds (vehicle `max_lateral_accel`, `max_lateral_jerk`;
`VehicleParams.steer_bounds_at`): the QP's angle and increment bounds and the final clamp use
them at the model speed (each speed band's at the speed of its own last build); when the speed
rises and the previous command lies beyond the new angle bound, the bound is relaxed to what
the rate limit can reach (the rate limit stays hard).

Speed-scheduled horizons (`ControllerParams.bands`, the paper's Remark 1): one schedule, N_c and
QP per speed band; a band's own cost weights (Q, R, rho of eq. 23, `SpeedBand.weights`) replace
the global ones in that band's QP, the global ones (the YAML's `weights`, or `retune`d) serve the
rest, so a retune of a weight changes only the bands without their own value of it.

Steps 1-3 and the QP's matrices depend on the speed only, so they are redone only when the speed
has moved by more than `relinearize_speed_change` (a fraction, 1 % by default; 0 re-linearizes
every tick) since the last build; otherwise a tick costs the free response and one warm-started
solve. `rebuilds` counts the re-linearizations. With `relinearize = after_command` (default)
a tick whose speed moved beyond the tolerance is still solved with the matrices of the last
build, and the build at its speed is left for `relinearize()`, which the caller runs once the
command is out (a caller that does not is served the same: the next tick's first use of the
model builds it first). So the model a tick uses is the one of the speed of the tick that last
crossed the tolerance: one tick's speed change later than with `before_solve`, which builds
before the solve (after ticks that did not reach the model, e.g. stops or fallbacks, up to
MAX_DEFERRED_SPEED_CHANGE later). A tick builds before its solve in both modes when there is
no build (the first tick, after `retune` or a failed build), when the last step ran on another
speed band's horizon (the band's matrices are as old as its last use), or when its speed
moved by more than MAX_DEFERRED_SPEED_CHANGE (10 %) since the last build (a jump in the
measured speed). `rebuilds` may differ between the two kinds of caller by the builds that a
retune made useless (diagnostics only).

Every input is checked first; a bad input or a solver failure returns a status and the safe
fallback (hold the previous steering, moved back inside the steering and rate limits), never an
exception and never a NaN command. Every returned command satisfies |u| <= steer limit, and
|u - u_prev| <= steer_rate * control_period whenever u_prev is itself within the steer limit.

Statuses (`StepResult.status`, a `vmpc_ros.core.status.StepStatus`, str-valued):
    solved, solved_inaccurate  QP solution used
    invalid_state              error state not 4 finite numbers
    speed_out_of_range         speed <= 0, non-finite or above max_speed
    invalid_curvature          curvature preview of the wrong length or not finite
    invalid_previous_steer     previous command not a finite real, or beyond 1.5 x the steering
                               limit (the controller's own last command is used instead)
    primal_infeasible, dual_infeasible, max_iter_reached, time_limit_reached, non_convex,
    interrupted, unsolved, unknown, solver_error
                               the QP gave no usable solution
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from functools import cached_property
from numbers import Real

import numpy as np

from vmpc_ros.core.actuator import CommandHistory
from vmpc_ros.core.discretization import discretize
from vmpc_ros.core.model import NUM_STATES, ErrorDynamics
from vmpc_ros.core.params import ControllerParams, VehicleParams, check_retune
from vmpc_ros.core.prediction import PredictionMatrices, Predictor
from vmpc_ros.core.propagation import ZohPropagator
from vmpc_ros.core.qp import QpLimits, QpSettings, QpWeights, TrackingQp
from vmpc_ros.core.schedule import ZOH, Step
from vmpc_ros.core.status import StepStatus

# a previous steer beyond this many times the steering limit is taken as corrupt
CORRUPT_STEER_FACTOR = 1.5
# s: measurement ages and dead times beyond this are clamped (the command history's length)
MAX_COMPENSATED_DELAY = 1.5
# a speed-scheduled controller changes its horizon once the speed is this fraction beyond a
# band's limits (no switching back and forth at a band edge)
HORIZON_HYSTERESIS = 0.03
# with relinearize = after_command, a speed that moved by more than this fraction since the last
# build is built before the solve all the same
MAX_DEFERRED_SPEED_CHANGE = 0.1
# the attributes that belong to one horizon (one speed band)
_HORIZON_ATTRS = ("schedule", "predictor", "_distinct", "_preview_times", "_move_dts", "qp",
                  "_prediction", "_prediction_speed", "_free_in", "_free_response", "_y_ref",
                  "_model", "_propagator",
                  # the speed's steering bounds of the band's QP (its last build's) and clamp
                  "_speed_steer_limit", "_speed_steer_rate", "_max_tick_change")


@dataclass(frozen=True)
class StepResult:
    steer: float                 # front wheel angle command (rad), always finite
    status: StepStatus
    used_solution: bool          # False: the fallback (hold) was returned
    iterations: int
    objective: float             # J of eq. (23) (NaN when no solution)
    slack: float                 # relaxation factor eps (NaN when no solution)
    build_time: float            # s: model, discretization, prediction, QP matrices
    solve_time: float            # s: the QP's update + solve (OSQP or DAQP)
    model_speed: float           # m/s the model was evaluated at (NaN when not evaluated)
    # what the predicted outputs and steering are computed from, when first asked for (the
    # command does not need them; the node's reports every few ticks do): Y_free, Theta, dU of
    # eq. (22) and u(k-1); None when no solution
    _prediction: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = field(
        default=None, repr=False, compare=False)

    @property
    def total_time(self) -> float:
        return self.build_time + self.solve_time

    @cached_property
    def predicted_outputs(self) -> np.ndarray:
        """(Np, 2) predicted [e_y, e_phi], Y = Y_free + Theta dU (eq. 22); empty (0, 2) when
        no solution."""
        if self._prediction is None:
            return _EMPTY_OUT
        y_free, theta, du, _ = self._prediction
        return (y_free + theta @ du).reshape(-1, 2)

    @cached_property
    def predicted_steer(self) -> np.ndarray:
        """(Nc,) planned front wheel angles u(k-1) + du_0 + ... + du_i; empty when no
        solution."""
        if self._prediction is None:
            return _EMPTY_U
        _, _, du, previous = self._prediction
        return previous + du.cumsum()


_EMPTY_OUT = np.zeros((0, 2))
_EMPTY_OUT.flags.writeable = False
_EMPTY_U = np.zeros(0)
_EMPTY_U.flags.writeable = False


class PathTrackingController:
    """VMPC when given the variable-step schedule, standard MPC with a uniform one."""

    def __init__(self, vehicle: VehicleParams, params: ControllerParams):
        self.vehicle = vehicle
        self.params = params
        self.dynamics = ErrorDynamics(vehicle)
        self.num_states = self.dynamics.num_states
        self.models_actuator = vehicle.steer_time_constant > 0.0 or vehicle.steer_dead_time > 0.0
        self.actuation_delay = 0.0  # s, extra dead time (compensate_delays; sets _dead_time)
        self.history = CommandHistory(params.control_period, vehicle.steer_time_constant,
                                      int(math.ceil(2 * MAX_COMPENSATED_DELAY
                                                    / params.control_period)) + 2)
        self._apply_limits()
        self._last_steer = 0.0
        self.rebuilds = 0  # how many ticks re-linearized (diagnostics)
        self._defers_builds = params.relinearize == "after_command"
        self._pending_speed: float | None = None  # the speed of the build relinearize() does
        self._stepped_band = 0  # the speed band of the last step that reached the model
        self._heading_gain: float | None = None  # e_phi_ss per unit curvature (steady_state)
        # one horizon (schedule, predictor, QP and their buffers) per speed band
        self._bands = params.bands
        self._band_tops = [b.up_to for b in self._bands]
        self._horizons: list[dict] = []
        for i, band in enumerate(self._bands):
            self._band = i  # (_weights reads the band's own weights)
            self._build_horizon(band.schedule, band.control_horizon)
            self._horizons.append({a: getattr(self, a) for a in _HORIZON_ATTRS})
        self._band = 0
        self._load_horizon(0)

    def _build_horizon(self, schedule, nc: int) -> None:
        """The horizon attributes (`_HORIZON_ATTRS`) of one schedule with nc free moves."""
        p = self.params
        self.schedule = schedule
        self.predictor = Predictor(schedule, nc, self.num_states)
        self._distinct = schedule.distinct
        dts = schedule.dts
        # preview at the middle of each step (midpoint rule for the held disturbance)
        self._preview_times = schedule.start_times + 0.5 * dts
        # move i changes u between points i-1 and i: its step length is dt_{i-1}; move 0 follows
        # the last applied command by one control period
        self._move_dts = np.concatenate(([p.control_period], dts[: nc - 1]))
        self.qp = TrackingQp(self._theta_pattern(), self._weights(), self._limits(),
                             QpSettings(p.solver_eps_abs, p.solver_eps_rel, p.solver_max_iter,
                                        p.solver_polish, p.solver_check_termination,
                                        p.qp_solver))
        self._prediction: PredictionMatrices | None = None
        self._prediction_speed = math.nan
        self._free_in = np.zeros(self.num_states + 1 + schedule.num_steps)  # [x0; u_prev; kappa]
        self._free_response = np.zeros((2 * schedule.num_steps, self._free_in.size))
        self._y_ref = np.zeros(2 * schedule.num_steps)  # eta_ref: [0, e_phi_ss] per point
        self._model = None  # the error model of the last build (the roll over the dead time)
        self._propagator: ZohPropagator | None = None  # its ZOH steps of any length

    def _load_horizon(self, i: int) -> None:
        for a, value in self._horizons[i].items():
            setattr(self, a, value)
        self._band = i

    def _select_horizon(self, speed: float) -> None:
        """The band of `speed`, with a hysteresis of HORIZON_HYSTERESIS around each top."""
        if len(self._bands) == 1 or not math.isfinite(speed):
            return
        i = self._band
        low = self._band_tops[i - 1] if i > 0 else -math.inf
        upper = self._band_tops[i]
        if low * (1.0 - HORIZON_HYSTERESIS) < speed <= upper * (1.0 + HORIZON_HYSTERESIS):
            return
        j = self.params.band_index(speed)
        self.relinearize()  # the build left for the band being left
        self._horizons[i] = {a: getattr(self, a) for a in _HORIZON_ATTRS}
        self._load_horizon(j)

    # -- configuration ----------------------------------------------------------------------

    def _weights(self) -> QpWeights:
        p = self.params
        factors = None
        if p.output_weighting == "per_time":
            factors = self.schedule.dts / p.control_period
        w = self._bands[self._band].weights_of(p)  # the band's own, else the global ones
        return QpWeights(w["weight_lateral_error"], w["weight_heading_error"],
                         w["weight_steer_increment"], w["weight_slack"], factors)

    def _limits(self) -> QpLimits:
        p = self.params
        return QpLimits(steer_angle=self._speed_steer_limit,
                        increment=self._speed_steer_rate * self._move_dts,
                        lateral_error=p.lateral_error_limit, heading_error=p.heading_error_limit,
                        slack_max=p.slack_max)

    def _theta_pattern(self) -> np.ndarray:
        """Structural non-zeros of Theta: roll the predictor once with dense random models."""
        rng = np.random.default_rng(0)
        model = self.dynamics.at_speed(10.0)
        steps = []
        for st in self._distinct:
            d = discretize(model, st)
            n = self.num_states
            steps.append(type(d)(d.dt, d.hold, rng.uniform(0.5, 1.0, d.A.shape),
                                 rng.uniform(0.5, 1.0, n),
                                 rng.uniform(0.5, 1.0, n) if np.any(d.B2) else np.zeros(n),
                                 rng.uniform(0.5, 1.0, n)))
        return self.predictor.matrices(steps).theta != 0.0

    def retune(self, **changes: float) -> None:
        """Change weights or limits between ticks (keys: `params.RETUNABLE`, ranges as in the
        YAML); the QP structure is kept. A weight changes the global one: a speed band with its
        own value of that weight keeps it. Raises ConfigError (a ValueError) naming a bad value,
        and then changes nothing."""
        checked = {key: check_retune(key, value) for key, value in changes.items()}
        self.params = dataclasses.replace(self.params, **checked)
        self._apply_limits()
        current = self._band
        for i in range(len(self._horizons)):
            self._load_horizon(i)
            self._set_speed_bounds(math.nan)  # the static ones until the band's next build
            self.qp.set_weights(self._weights())
            self.qp.set_limits(self._limits())
            self._prediction = None  # P and A carry the weights and bounds: refresh next tick
            self._horizons[i] = {a: getattr(self, a) for a in _HORIZON_ATTRS}
        self._load_horizon(current)
        self._pending_speed = None  # (a build of the old matrices)

    def _apply_limits(self) -> None:
        p, v = self.params, self.vehicle
        self._steer_limit = min(p.steer_angle_limit, v.max_steer_angle)
        self._steer_rate = min(p.steer_rate_limit, v.max_steer_rate)
        self._set_speed_bounds(math.nan)

    def _set_speed_bounds(self, speed: float) -> None:
        """Angle and rate bounds at `speed` (the static ones for NaN: before the first build)."""
        angle, rate = self._steer_limit, self._steer_rate
        if math.isfinite(speed):
            a, r = self.vehicle.steer_bounds_at(speed)
            angle, rate = min(angle, a), min(rate, r)
        self._speed_steer_limit, self._speed_steer_rate = angle, rate
        self._max_tick_change = rate * self.params.control_period

    @property
    def actuation_delay(self) -> float:
        """s of extra dead time (the last compensate_delays'), added to steer_dead_time."""
        return self._actuation_delay

    @actuation_delay.setter
    def actuation_delay(self, value: float) -> None:
        if value == getattr(self, "_actuation_delay", None):
            return  # (set every tick by compensate_delays)
        self._actuation_delay = value
        self._dead_time = (0.0 if not self.models_actuator else
                           min(self.vehicle.steer_dead_time + value, MAX_COMPENSATED_DELAY))
        # the preview's times after the dead time (preview_arc_lengths)
        self._preview_offsets = {}

    @property
    def dead_time(self) -> float:
        """s from a command to the actuator that the controller compensates (vehicle
        steer_dead_time plus the actuation_delay of the last compensate_delays)."""
        return self._dead_time

    # -- per tick ---------------------------------------------------------------------------

    def preview_arc_lengths(self, s: float, speed: float) -> np.ndarray:
        """Arc lengths at which to sample the reference curvature for `step()` (the schedule's
        step midpoints after the dead time; the horizon of the speed's band)."""
        self._select_horizon(speed)
        times = self._preview_offsets.get(self._band)
        if times is None:  # once per band and dead time
            times = self._preview_offsets[self._band] = self._preview_times + self._dead_time
        return s + max(speed, 0.0) * times

    def compensate_delays(self, error_state: np.ndarray, speed: float, curvature: float,
                          previous_steer: float, age: float,
                          actuation_delay: float = 0.0) -> tuple[np.ndarray, float]:
        """The state to give `step()` for an error state measured `age` seconds ago, and the
        time (s) it is ahead of the measurement (the arc length advances by speed times that).

        Both use the model of the prediction (`_prediction_at`: the speed clamped to
        [min_model_speed, max_speed], re-linearized as `step()` does) and its exact ZOH steps
        of any length (`vmpc_ros.core.propagation`: no matrix exponential per tick).
        Without an actuator model: one ZOH step over age + actuation_delay (at most 1 s),
        steering held at `previous_steer` (`predict_error_state` at the model's speed). With
        one: the state (with the wheel angle estimated from the commands) rolled over the
        commands acting from the measurement to now; `actuation_delay` is added to the
        vehicle's dead time, which `step()` compensates. An unusable input is returned as it is
        (step() then reports it)."""
        age = min(max(age, 0.0), MAX_COMPENSATED_DELAY) if math.isfinite(age) else 0.0
        extra = actuation_delay if math.isfinite(actuation_delay) else 0.0
        usable = (_is_real(speed) and math.isfinite(speed) and speed > 0.0
                  and _is_real(curvature) and math.isfinite(curvature))
        if not self.models_actuator:
            delay = age + extra
            x0 = _as_real_vector(error_state, (NUM_STATES,))
            if (x0 is None or not usable or not delay > 0.0 or not _is_real(previous_steer)
                    or not math.isfinite(previous_steer)):
                return np.asarray(error_state, dtype=float), delay
            try:
                self._prediction_at(min(max(speed, self.params.min_model_speed),
                                        self.params.max_speed))
                return self._propagator.advance(x0, min(delay, 1.0), previous_steer,
                                                curvature), delay
            except (ValueError, ArithmeticError, np.linalg.LinAlgError):
                self._drop_prediction()
                return x0, delay
        self.actuation_delay = min(max(extra, 0.0), MAX_COMPENSATED_DELAY)
        x0 = self._full_state(error_state, -age)  # the wheel angle at the measurement
        if x0 is None or age <= 0.0 or not usable:
            return np.asarray(error_state, dtype=float), 0.0
        try:
            self._prediction_at(min(max(speed, self.params.min_model_speed),
                                    self.params.max_speed))
            return self._roll(x0, -age, 0.0, curvature), age
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            self._drop_prediction()
            return np.asarray(error_state, dtype=float), 0.0

    def _full_state(self, error_state, t: float = 0.0) -> np.ndarray | None:
        """The model's state: the error state, with the wheel angle at t (relative to now)
        estimated from the commands when the model has it and the caller gave 4 entries."""
        n = self.num_states
        a = _as_real_array(error_state)  # converted and checked once
        if a is None or a.shape not in ((n,), (NUM_STATES,)) or not _bounded(a):
            return None
        if a.shape == (n,):
            return a
        x = np.empty(n)
        x[:NUM_STATES] = a
        x[NUM_STATES] = self.history.wheel_angle(t, self._dead_time)
        return x

    def _roll(self, x: np.ndarray, t_a: float, t_b: float, curvature: float) -> np.ndarray:
        """x at t_a rolled to t_b over the commands acting then (exact ZOH steps of eq. 18 of
        the current model, the path curvature held; `vmpc_ros.core.propagation`)."""
        advance = self._propagator.advance
        for duration, command in self.history.segments(t_a, t_b, self._dead_time):
            x = advance(x, duration, command, curvature)
        return x

    def predict_error_state(self, error_state: np.ndarray, speed: float, curvature: float,
                            steer: float, delay: float) -> np.ndarray:
        """The error state `delay` seconds later: one exact ZOH step of eq. (18) of that length
        with the steering held at `steer` and the path curvature at `curvature`. Compensates the
        age of a measurement (and known actuation delays) before `step()`. Returns the state
        unchanged for delay <= 0 or a non-finite input (step() then reports it)."""
        x0 = np.asarray(error_state, dtype=float)
        if not (delay > 0.0 and math.isfinite(delay) and math.isfinite(speed) and speed > 0.0
                and math.isfinite(curvature) and math.isfinite(steer)
                and x0.shape == (NUM_STATES,) and np.all(np.isfinite(x0))):
            return x0
        model = self.dynamics.at_speed(min(max(speed, self.params.min_model_speed),
                                           self.params.max_speed))
        d = discretize(model, Step(min(delay, 1.0), ZOH))
        if self.num_states > NUM_STATES:  # the wheel angle at the held command
            x = np.append(x0, steer)
            return (d.A @ x + d.B1 * steer + d.W_per_curvature * curvature)[:NUM_STATES]
        return d.A @ x0 + d.B1 * steer + d.W_per_curvature * curvature

    def reset(self, steer: float = 0.0) -> None:
        """Start again from the steering command `steer` (the command history); the
        linearization is kept."""
        self._last_steer = float(steer) if math.isfinite(steer) else 0.0
        self.history.reset(self._last_steer)

    def step(self, error_state: np.ndarray, speed: float, curvature_preview: np.ndarray,
             previous_steer: float) -> StepResult:
        t0 = time.perf_counter()
        status = self._check_previous_steer(previous_steer)
        if status is not None:
            previous_steer = self._last_steer
        real_speed = _is_real(speed)
        if real_speed:
            self._select_horizon(float(speed))
        x0 = self._full_state(error_state)
        kappa = _as_real_vector(curvature_preview, (self.schedule.num_steps,))
        if status is None:
            if x0 is None:
                status = StepStatus.INVALID_STATE
            elif not (real_speed and math.isfinite(speed)
                      and 0.0 < speed <= self.params.max_speed):
                status = StepStatus.SPEED_OUT_OF_RANGE
            elif kappa is None:
                status = StepStatus.INVALID_CURVATURE
        if status is not None:
            # the build left by the last tick first: the fallback's limits are the speed's
            # bounds of the last build, whether or not the caller ran relinearize()
            self.relinearize()
            return self._fallback(previous_steer, status, t0)
        v_model = max(speed, self.params.min_model_speed)
        try:
            pm = self._prediction_at(v_model, ends_tick=True)
            dead_time = self._dead_time
            if dead_time > 0.0:  # to the moment the new command starts acting
                x0 = self._roll(x0, 0.0, dead_time, float(kappa[0]))
            # Y_free = Psi [x0; u_prev] + Gamma kappa as one product with [x0; u_prev; kappa]
            free_in = self._free_in
            n = self.num_states
            free_in[:n] = x0
            free_in[n] = previous_steer
            free_in[n + 1:] = kappa
            y_free = self._free_response @ free_in
            y_ref = None
            if self._heading_gain is not None:
                y_ref = self._y_ref
                np.multiply(kappa, self._heading_gain, out=y_ref[1::2])
            t1 = time.perf_counter()
            sol = self.qp.solve(y_free, previous_steer, y_ref)
            t2 = time.perf_counter()
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            self._drop_prediction()
            return self._fallback(previous_steer, StepStatus.SOLVER_ERROR, t0)
        v_model = self._prediction_speed
        if not sol.accepted:
            return self._fallback(previous_steer, sol.status, t0, t1=t1, t2=t2,
                                  iterations=sol.iterations, model_speed=v_model)
        du = sol.increments
        steer = self._limit(previous_steer + du.item(0), previous_steer)  # a float
        self._last_steer = steer
        self.history.record(steer)
        return StepResult(
            steer=steer, status=sol.status, used_solution=True,
            iterations=sol.iterations, objective=sol.objective, slack=sol.slack,
            build_time=t1 - t0, solve_time=t2 - t1, model_speed=v_model,
            _prediction=(y_free, pm.theta, du, previous_steer),
        )

    def _check_previous_steer(self, previous_steer) -> StepStatus | None:
        """None if usable; a corrupt value (not a finite real, or far beyond the steering
        limit, which no actuator reaches) is replaced by the controller's own last command."""
        if not (type(previous_steer) is float or isinstance(previous_steer, Real)) \
                or not math.isfinite(previous_steer):
            return StepStatus.INVALID_PREVIOUS_STEER
        if abs(previous_steer) > CORRUPT_STEER_FACTOR * self._steer_limit:
            return StepStatus.INVALID_PREVIOUS_STEER
        return None

    def relinearize(self) -> bool:
        """The build the last `step()` left (`relinearize = after_command`, module docstring):
        run it once the command is out. True when it built; never raises (a failed build is
        dropped: the next step builds before its solve, and reports a failure then)."""
        if self._pending_speed is None:
            return False
        try:
            self._build(self._pending_speed)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            self._drop_prediction()
            return False
        return True

    def _drop_prediction(self) -> None:
        self._prediction = None
        self._pending_speed = None

    def _prediction_at(self, v_model: float, ends_tick: bool = False) -> PredictionMatrices:
        """Prediction matrices for `v_model`: the last build's while the speed is within the
        re-linearization tolerance of its speed; beyond it, a build at `v_model` now
        (`before_solve`), or left for `relinearize()` when `ends_tick` (`after_command`,
        the module docstring's rules). A build left by the previous tick is done first."""
        self.relinearize()  # a build the last tick left when the caller did not run it
        pm, v_built = self._prediction, self._prediction_speed
        same_horizon = self._stepped_band == self._band  # the last step used these matrices
        if ends_tick:
            self._stepped_band = self._band
        if pm is not None:
            change = abs(v_model - v_built)
            if change <= self.params.relinearize_speed_change * v_built:
                return pm
            if (self._defers_builds and same_horizon
                    and change <= MAX_DEFERRED_SPEED_CHANGE * v_built):
                if ends_tick:
                    self._pending_speed = v_model
                return pm
        return self._build(v_model)

    def _build(self, v_model: float) -> PredictionMatrices:
        """Re-linearize at `v_model`: model, discretization, rolling, QP matrix refresh."""
        self._pending_speed = None
        model = self.dynamics.at_speed(v_model)
        pm = self.predictor.matrices([discretize(model, st) for st in self._distinct])
        if self.params.heading_reference == "steady_state":
            self._heading_gain = self.dynamics.steady_state_heading_error(v_model)
        self._model = model
        self._propagator = ZohPropagator(model)
        bounds = (self._speed_steer_limit, self._speed_steer_rate)  # this band's QP's
        self._set_speed_bounds(v_model)
        if (self._speed_steer_limit, self._speed_steer_rate) != bounds:
            self.qp.set_limits(self._limits())
        self.qp.set_prediction(pm.theta)
        self._free_response = np.hstack((pm.psi, pm.gamma))
        self._prediction, self._prediction_speed = pm, v_model
        self.rebuilds += 1
        return pm

    def _limit(self, steer: float, previous: float) -> float:
        lim = self._max_tick_change
        steer = min(max(steer, previous - lim), previous + lim)
        # the speed-dependent bound, relaxed to what the rate limit reaches from `previous`;
        # the static bound is hard
        bound = min(self._steer_limit, max(self._speed_steer_limit, abs(previous) - lim))
        return min(max(steer, -bound), bound)

    def _fallback(self, previous_steer: float, status: StepStatus, t0: float, *,
                  t1: float | None = None, t2: float | None = None, iterations: int = 0,
                  model_speed: float = math.nan) -> StepResult:
        steer = self._limit(previous_steer, previous_steer)
        self._last_steer = steer
        self.history.record(steer)
        now = time.perf_counter()
        t1 = now if t1 is None else t1
        t2 = now if t2 is None else t2
        return StepResult(steer=steer, status=status, used_solution=False, iterations=iterations,
                          objective=math.nan, slack=math.nan, build_time=t1 - t0,
                          solve_time=t2 - t1, model_speed=model_speed)


def _is_real(value) -> bool:
    """isinstance(value, numbers.Real), a float without the ABC's check."""
    return type(value) is float or isinstance(value, Real)


# error states and curvatures beyond this magnitude (SI units) are taken as corrupt: they would
# only overflow the QP data (1e6 m of lateral error, 1e6 1/m of curvature)
MAX_ABS_INPUT = 1e6
_MAX_ABS_INPUT2 = MAX_ABS_INPUT * MAX_ABS_INPUT
_dot, _max, _min = np.dot, np.maximum.reduce, np.minimum.reduce


def _as_real_vector(values, shape: tuple[int, ...]) -> np.ndarray | None:
    """`values` as a float array of `shape` with finite entries of magnitude at most
    MAX_ABS_INPUT, else None (never raises)."""
    a = _as_real_array(values)
    if a is None or a.shape != shape or not _bounded(a):
        return None
    return a


def _as_real_array(values) -> np.ndarray | None:
    """`values` as a float64 array (itself when it is one), None when it is not real numbers."""
    if type(values) is np.ndarray and values.dtype == np.float64:
        return values
    try:
        a = np.asarray(values)
        if a.dtype.kind not in "fiu":  # real floats and integers only (no complex, str)
            return None
        return a.astype(float)
    except (TypeError, ValueError):
        return None


def _bounded(values: np.ndarray) -> bool:
    """Every entry of a 1-d float array finite and of magnitude at most MAX_ABS_INPUT."""
    # sum of squares within MAX_ABS_INPUT^2: every entry is (NaN and inf fail it; the squares
    # round monotonically); otherwise the entries one by one (NaN fails both comparisons)
    if _dot(values, values) <= _MAX_ABS_INPUT2:
        return True
    return bool(_max(values) <= MAX_ABS_INPUT and _min(values) >= -MAX_ABS_INPUT)
