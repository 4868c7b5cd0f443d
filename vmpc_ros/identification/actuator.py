"""Identify an actuator as a first-order lag plus dead time from its command and its measured
output (pure: numpy and scipy, no rclpy).

Model (continuous time, the one vmpc_ros/sim/actuators.py simulates for the steering):

    y'(t) = clip((u(t - d) - y(t)) / tau, -r, r),      y(t_0) = the first measured output,

u the command, held from each command's stamp to the next one's (zero-order hold of what the
controller published), clipped to +-`output_limit`; tau the time constant, d the dead time, r
the rate limit (the vehicle's max_steer_rate for the steering; none for the speed loop).
Before the first delayed command reaches the actuator the output holds y(t_0).

Simulation (`simulate`): exact, event by event. Between two events (a delayed command taking
effect, an output sample) the target u is constant and the solution is closed form: while
|u - y| > r tau the output ramps at +-r (for (|u - y| - r tau) / r), then
y(t) = u - (u - y_s) exp(-(t - t_s) / tau). The output at the sample times is therefore a
continuous function of (tau, d), also for a dead time that is not a multiple of any period.

Fit (`fit_first_order`):
1. start: the commands and outputs resampled on a uniform grid of the output's median period
   h; for every whole delay m h (0 .. max_dead_time) the discrete lag
   y[k+1] - u[k-m] = a (y[k] - u[k-m]) is fitted by linear least squares (a = exp(-h / tau));
   the delay with the least residual and its a give (tau, d) to start from;
2. scipy.optimize.least_squares (trust-region reflective, bounds tau in [1 ms, 5 s],
   d in [0, max_dead_time]) of r_k = y_model(t_k) - y_k over every output sample in the
   commanded span (`commanded_span`: from the last command before its first change to the
   last one), first with the squared loss, then again from there with the Cauchy loss
   rho(r) = s^2 ln(1 + (r / s)^2), s = 1.4826 MAD of the first fit's residuals: a host that
   stalls now and then (a late command, a late feedback stamp) makes a few large residuals
   that would otherwise pull the lag (measured on a loaded 2-core machine: tau 0.218 s with
   the squared loss, 0.2015 s with the Cauchy loss, true 0.2 s);
3. uncertainty, two ways: the Jacobian J at the optimum (one-sided differences) with the
   Cauchy weights w_k = 1 / (1 + (r_k / s)^2), cov = s_w^2 (J^T W J)^-1,
   s_w^2 = sum w r^2 / (sum w - 2), inflated by n / n_eff for the residuals' autocorrelation
   (n_eff = n / (1 + 2 sum_k rho_k), the sum over lags up to the first non-positive rho_k);
   and a delete-one-block jackknife: the drive cut into `jackknife_blocks` contiguous blocks,
   each fit repeated without one block's residuals, se^2 = (K - 1) / K sum (theta_i - mean)^2.
   `*_std` is the larger of the two (the jackknife also sees model mismatch, which the
   Jacobian does not).

A fit whose time constant or dead time ends at a bound of the search is refused
(IdentificationError): the model does not describe the data there.

Excitation (`check_excitation`): a drive identifies nothing when the command hardly moves.
It is refused (ExcitationError, one line) unless the commanded span has at least
`min_samples` output samples, at least `min_moves` moves of the command (`count_moves`:
monotone excursions of at least `min_move`, each the other way from the last) and an output
that moves too (standard deviation at least min_move / 4).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from vmpc_ros.errors import VmpcError
from vmpc_ros.identification.lag import advance

MIN_TIME_CONSTANT = 1e-3   # s
MAX_TIME_CONSTANT = 5.0    # s


class IdentificationError(VmpcError, ValueError):
    """Data that cannot be identified; one line naming the problem."""


class ExcitationError(IdentificationError):
    """The drive does not excite the actuator enough to identify it."""


@dataclass(frozen=True)
class Series:
    """Time-stamped samples: t (s, increasing), value (the signal's unit)."""

    t: np.ndarray
    value: np.ndarray

    @staticmethod
    def of(t, value, what: str) -> Series:
        t = np.asarray(t, dtype=float)
        v = np.asarray(value, dtype=float)
        if t.ndim != 1 or t.shape != v.shape:
            raise IdentificationError(f"{what}: times and values differ in shape "
                                      f"({t.shape} vs {v.shape})")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
            raise IdentificationError(f"{what}: non-finite time or value")
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        keep = np.concatenate(([True], np.diff(t) > 0.0))  # one sample per stamp (the first)
        return Series(t[keep], v[keep])


@dataclass(frozen=True)
class ExcitationLimits:
    min_move: float          # the signal's unit: a move at least this large counts
    min_moves: int = 4
    min_samples: int = 50


@dataclass(frozen=True)
class Excitation:
    samples: int             # output samples in the commanded span
    moves: int               # command moves of at least min_move
    command_std: float
    output_std: float
    duration: float          # s, commanded span


@dataclass(frozen=True)
class FitOptions:
    rate_limit: float = math.inf      # r: |y'| bound (the signal's unit per s)
    output_limit: float = math.inf    # |u| clip before the lag
    max_dead_time: float = 0.5        # s
    jackknife_blocks: int = 10


@dataclass(frozen=True)
class FirstOrderFit:
    time_constant: float              # s
    dead_time: float                  # s
    time_constant_std: float          # s: max(Jacobian, jackknife)
    dead_time_std: float              # s
    time_constant_std_jacobian: float
    dead_time_std_jacobian: float
    time_constant_std_jackknife: float
    dead_time_std_jackknife: float
    rms_residual: float               # the signal's unit
    fit_percent: float                # 100 (1 - |residual| / |y - mean y|)
    robust_scale: float               # the signal's unit: the Cauchy loss's scale
    samples: int
    excitation: Excitation


# -- model ----------------------------------------------------------------------------------

def simulate(command: Series, t_out: np.ndarray, time_constant: float, dead_time: float,
             y0: float, rate_limit: float = math.inf,
             output_limit: float = math.inf) -> np.ndarray:
    """The model's output at the times t_out (increasing), from y0 at t_out[0]."""
    tau = float(time_constant)
    rate = float(rate_limit) if rate_limit > 0.0 else math.inf
    te = (command.t + float(dead_time)).tolist()
    u = np.clip(command.value, -output_limit, output_limit).tolist()
    n = len(te)
    t_out = np.asarray(t_out, dtype=float)
    out = np.empty(len(t_out))
    if len(t_out) == 0:
        return out
    t = float(t_out[0])
    j = int(np.searchsorted(command.t + float(dead_time), t, side="right"))
    target = u[j - 1] if j > 0 else y0
    y = float(y0)
    for k, tk in enumerate(t_out.tolist()):
        while j < n and te[j] <= tk:
            y = advance(y, target, te[j] - t, tau, rate)
            t, target = te[j], u[j]
            j += 1
        y = advance(y, target, tk - t, tau, rate)
        t = tk
        out[k] = y
    return out


# -- excitation -----------------------------------------------------------------------------

def commanded_span(command: Series, output: Series) -> Series:
    """The output samples the commands explain: from the last command before the command's
    first change (a constant command before it tells nothing, and whatever the system did
    before it, e.g. settling from its start-up, is no response to it) to the last command."""
    if len(command.t) < 2:
        raise ExcitationError(f"{len(command.t)} command(s): nothing to identify")
    changed = np.flatnonzero(command.value != command.value[0])
    start = command.t[max(0, int(changed[0]) - 1)] if len(changed) else command.t[0]
    keep = (output.t >= start) & (output.t <= command.t[-1])
    return Series(output.t[keep], output.value[keep])


def count_moves(values: np.ndarray, min_move: float) -> int:
    """Monotone excursions of at least min_move, each the other way from the previous one
    (a zigzag with hysteresis min_move: noise smaller than it counts nothing)."""
    moves, direction, extreme = 0, 0, float(values[0])
    for v in values.tolist():
        if direction and (v - extreme) * direction > 0.0:
            extreme = v                                   # the running move goes on
        elif abs(v - extreme) >= min_move:                # a move (the first, or back)
            moves, direction, extreme = moves + 1, 1 if v > extreme else -1, v
    return moves


def check_excitation(command: Series, output: Series, limits: ExcitationLimits,
                     what: str) -> Excitation:
    span = commanded_span(command, output)
    inside = (command.t >= command.t[0]) & (command.t <= command.t[-1])
    u = command.value[inside]
    exc = Excitation(samples=len(span.t), moves=count_moves(u, limits.min_move),
                     command_std=float(np.std(u)),
                     output_std=float(np.std(span.value)) if len(span.t) else 0.0,
                     duration=float(command.t[-1] - command.t[0]))
    if exc.samples < limits.min_samples:
        raise ExcitationError(f"{what}: {exc.samples} measured samples while commanded "
                              f"(at least {limits.min_samples} needed; are both stamped by "
                              "the same clock?)")
    if exc.moves < limits.min_moves:
        raise ExcitationError(
            f"{what}: too little excitation to identify: {exc.moves} command move(s) of at "
            f"least {limits.min_move:g} in {exc.duration:.1f} s (at least {limits.min_moves} "
            f"needed; command std {exc.command_std:.3g})")
    if exc.output_std < 0.25 * limits.min_move:
        raise ExcitationError(f"{what}: the measured output hardly moves (std "
                              f"{exc.output_std:.3g} while the command moves by "
                              f"{limits.min_move:g} or more): is it the right signal?")
    return exc


# -- fit ------------------------------------------------------------------------------------

def _start(command: Series, span: Series, max_dead_time: float) -> tuple[float, float]:
    """(tau, d) from the discrete first-order lag fitted for every whole-sample delay."""
    h = float(np.median(np.diff(span.t)))
    grid = np.arange(span.t[0], span.t[-1], h)
    y = np.interp(grid, span.t, span.value)
    idx = np.clip(np.searchsorted(command.t, grid, side="right") - 1, 0, len(command.t) - 1)
    u = command.value[idx]
    best = (math.inf, 0.1, 0.0)
    for m in range(0, max(0, int(max_dead_time / h)) + 1):
        if len(grid) - 1 - m < 10:
            break
        x = y[m:-1] - u[:len(y) - 1 - m]
        z = y[m + 1:] - u[:len(y) - 1 - m]
        sxx = float(x @ x)
        if sxx <= 0.0:
            continue
        a = float(x @ z) / sxx
        sse = float(((z - a * x) ** 2).sum())
        if sse < best[0] and 0.0 < a < 1.0:
            best = (sse, -h / math.log(a), m * h)
    tau = min(max(best[1], 2 * MIN_TIME_CONSTANT), 0.9 * MAX_TIME_CONSTANT)
    return tau, min(best[2], max_dead_time)


def _autocorrelation_factor(r: np.ndarray) -> float:
    """n / n_eff of residuals r: 1 + 2 sum rho_k up to the first non-positive rho_k."""
    r = r - r.mean()
    var = float(r @ r)
    if var <= 0.0:
        return 1.0
    total = 1.0
    for k in range(1, len(r) // 4):
        rho = float(r[:-k] @ r[k:]) / var
        if rho <= 0.0:
            break
        total += 2.0 * rho
    return total


def _jacobian(residuals, theta: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """d residuals / d theta by one-sided differences (backward at an upper bound)."""
    r0 = residuals(theta)
    jac = np.empty((len(r0), len(theta)))
    for j in range(len(theta)):
        h = 1e-5 * max(1.0, abs(theta[j]))
        step = -h if theta[j] + h > upper[j] else h
        shifted = theta.copy()
        shifted[j] += step
        jac[:, j] = (residuals(shifted) - r0) / step
    return jac


def fit_first_order(command: Series, output: Series, options: FitOptions,
                    limits: ExcitationLimits, what: str = "actuator") -> FirstOrderFit:
    """Fit (tau, d) of the first-order lag plus dead time; ExcitationError when the drive
    cannot tell them."""
    excitation = check_excitation(command, output, limits, what)
    span = commanded_span(command, output)
    y0 = float(span.value[0])
    max_dead = float(options.max_dead_time)

    def residuals(theta: np.ndarray, weight: np.ndarray | None = None) -> np.ndarray:
        r = simulate(command, span.t, theta[0], theta[1], y0, options.rate_limit,
                     options.output_limit) - span.value
        return r if weight is None else r * weight

    lower = np.array([MIN_TIME_CONSTANT, 0.0])
    upper = np.array([MAX_TIME_CONSTANT, max(max_dead, 1e-6)])
    x0 = np.clip(np.array(_start(command, span, max_dead)), lower + 1e-9, upper - 1e-9)
    scale = np.array([0.1, 0.05])
    first = least_squares(residuals, x0, bounds=(lower, upper), x_scale=scale, method="trf")
    r = first.fun
    # robust scale of the residuals (1.4826 MAD = sigma for Gaussian noise); floor: a
    # noise-free signal still has rounding
    sigma = max(1.4826 * float(np.median(np.abs(r - np.median(r)))),
                1e-9 * max(1.0, float(np.max(np.abs(span.value)))))
    robust = {"loss": "cauchy", "f_scale": sigma, "x_scale": scale, "method": "trf",
              "bounds": (lower, upper)}
    sol = least_squares(residuals, np.clip(first.x, lower + 1e-9, upper - 1e-9), **robust)
    theta = sol.x
    at_bound = [f"{name} {value:g} s is at the search bound {bound:g} s"
                for name, value, bound in (("time constant", theta[0], lower[0]),
                                           ("time constant", theta[0], upper[0]),
                                           ("dead time", theta[1], upper[1]))
                if abs(value - bound) <= 1e-4 * max(1.0, bound)]
    if at_bound:
        raise IdentificationError(f"{what}: no first-order lag plus dead time fits: "
                                  f"{at_bound[0]} (is it the right signal, or the dead time "
                                  "longer than the largest searched?)")
    r = sol.fun
    n = len(r)
    w = 1.0 / (1.0 + (r / sigma) ** 2)          # the Cauchy loss's weights at the optimum
    jac = _jacobian(residuals, theta, upper)
    s2 = float((w * r * r).sum()) / max(1.0, float(w.sum()) - 2.0)
    try:
        cov = np.linalg.inv(jac.T @ (w[:, None] * jac)) * s2 \
            * _autocorrelation_factor(r * np.sqrt(w))
        std_jac = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        std_jac = np.array([math.inf, math.inf])

    k = max(2, int(options.jackknife_blocks))
    edges = np.linspace(span.t[0], span.t[-1], k + 1)
    block = np.clip(np.searchsorted(edges, span.t, side="right") - 1, 0, k - 1)
    estimates = []
    for i in range(k):
        keep = (block != i).astype(float)
        sub = least_squares(residuals, np.clip(theta, lower + 1e-9, upper - 1e-9),
                            args=(keep,), **robust)
        estimates.append(sub.x)
    est = np.array(estimates)
    std_jk = np.sqrt((k - 1) / k * ((est - est.mean(axis=0)) ** 2).sum(axis=0))

    rms = math.sqrt(float(r @ r) / n)
    spread = float(np.linalg.norm(span.value - span.value.mean()))
    fit = 100.0 * (1.0 - float(np.linalg.norm(r)) / spread) if spread > 0 else 0.0
    std = np.maximum(std_jac, std_jk)
    return FirstOrderFit(
        time_constant=float(theta[0]), dead_time=float(theta[1]),
        time_constant_std=float(std[0]), dead_time_std=float(std[1]),
        time_constant_std_jacobian=float(std_jac[0]), dead_time_std_jacobian=float(std_jac[1]),
        time_constant_std_jackknife=float(std_jk[0]), dead_time_std_jackknife=float(std_jk[1]),
        rms_residual=rms, fit_percent=fit, robust_scale=sigma, samples=n,
        excitation=excitation)
