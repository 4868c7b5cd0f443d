"""Planar pose + IMU fusion: an extended Kalman filter with a replayable history.

Pure module (numpy only, no rclpy): `localization_bridge` converts messages into `ImuInput` /
`PoseInput` (times in seconds) and publishes `Estimate`s.

State (body frame `base_link` at the centre of mass, x forward, y left; REP-103)::

    s = [x, y, psi, v_x, v_y, r, b]
    x, y   position in `map` (m)              psi  yaw (rad, wrapped to [-pi, pi))
    v_x    longitudinal velocity (m/s)        v_y  lateral velocity (m/s)
    r      yaw rate (rad/s)                   b    gyro bias (rad/s)

Process model (continuous; the IMU's body accelerations a_x, a_y are inputs)::

    x'   = v_x cos psi - v_y sin psi          v_x' = a_x + r v_y + w_ax
    y'   = v_x sin psi + v_y cos psi          v_y' = a_y - r v_x + w_ay
    psi' = r                                  r'   = w_r          b' = w_b

i.e. a_x = v_x' - r v_y and a_y = v_y' + r v_x (the acceleration of the centre of mass in
body axes), white noises w_a (density `accel_noise_density`, m/s^2/sqrt(Hz)), w_r (yaw
acceleration, `yaw_acceleration_density`) and w_b (bias random walk, `gyro_bias_random_walk`).

Discretization over a step h (at most `max_step`; the accelerations of the most recent IMU sample
are held, zero-order, until the next one), with theta = r h and sinc(u) = sin(u) / u: the body
velocity is integrated exactly for constant r and a,

    [v_x; v_y]+ = Rot(-theta) [v_x; v_y] + h [[S, C], [-C, S]] [a_x; a_y],
    S = sinc(theta),  C = sin(theta / 2) sinc(theta / 2)      (so S = sin(theta)/theta, ...)
    psi+ = psi + theta,
    p+  = p + h/2 (Rot(psi) v + Rot(psi+) v+)   (trapezoid on the map-frame velocity),

and the covariance with the Jacobian A of the continuous model at the prior state,
F = I + A h + (A h)^2 / 2, Q_d = M D M^T h with M = I + A h / 2 and
D = diag(0, 0, 0, q_a^2, q_a^2, q_r^2, q_b^2):  P+ = F P F^T + Q_d.

Measurements (Joseph-form updates):

    gyro (every IMU sample):  z = r + b + n_g,  R_g = q_g^2 / dt_imu
                              (q_g = `gyro_noise_density`; dt_imu = the sample interval)
    pose (lidar):             z = [x, y, psi] + n_p,  R_p = the message's covariance of
                              (x, y, yaw) if it is finite and positive definite, else
                              diag(pose_position_std^2, pose_position_std^2, pose_yaw_std^2);
                              the yaw innovation is wrapped to [-pi, pi).

Observability. The poses observe x, y, psi; their rate of change through the process model
observes the map-frame velocity and hence v_x and v_y (rotated by psi), and psi against the
integrated gyro observes b (then r = gyro - b). v_y is the weak one: a heading error d_psi turns
into a lateral velocity error of about v d_psi, and only the lateral accelerometer (a_y - r v_x
integrated) ties it between poses. We add no pseudo-measurement (a kinematic v_y = l_r r or a
decay to zero is wrong exactly when the tyres slip, which is when the controller needs v_y); the
accelerometer plus the position updates make v_y converge over a few seconds (see
test/test_localization.py for the figures). An unmodelled accelerometer bias or a lever arm
shows up as a v_y bias of order b_a / (position-loop bandwidth); keep `accel_noise_density`
honest so the filter leans on the poses accordingly.

Gating. A pose whose innovation has the squared Mahalanobis distance
d^2 = nu^T (H P H^T + R_p)^-1 nu above `gate_chi2` (chi-square, 3 degrees of freedom; 16.27 is
the 99.9 % quantile) is rejected. The `reinit_after`-th consecutive rejection re-initializes the
filter to that pose instead (x, y, psi and their covariance from the pose, cross-covariances
cleared, the velocities, yaw rate and bias kept): a real relocalization is accepted after
`reinit_after` poses, a single outlier is not. A pose more than `lost_after` seconds after the
previous fused pose also re-initializes (the prediction is no longer worth gating against).

Late and out-of-order measurements. Every input is an event in a time-ordered history (the last
`history_window` seconds, plus one anchor event before them) that stores the filter's state after
it. An event stamped before the newest one (a lidar pose arriving 50-100 ms late, a pose older
than the newest fused one, an IMU sample out of order) is inserted at its stamp, and the filter
is re-propagated from the event before it: the result equals the one of processing all inputs in
stamp order (poses that passed the gate when they arrived are re-fused without gating). Events
older than the window, or a pose stamped before the last (re-)initialization, are dropped and
counted. If `reset_after_old_imu` IMU samples in a row are too old, time has jumped back (a
simulator restarted its clock, a bag looped, one input was stamped far in the future): the
filter resets to its initial, uninitialized state and starts again at the next pose.

Status from the time since the last fused pose (in filter time, i.e. the newest input's stamp):
`tracking`, `dead_reckoning` beyond `dead_reckoning_after` (IMU prediction only, covariance
growing), `lost` beyond `lost_after`.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, fields
from enum import Enum

import numpy as np

STATE_NAMES = ("x", "y", "yaw", "v_x", "v_y", "yaw_rate", "gyro_bias")
IX, IY, IYAW, IVX, IVY, IR, IB = range(7)
N_STATE = 7
CHI2_3DOF_999 = 16.27  # chi-square quantile, 3 degrees of freedom, p = 0.999

_IMU, _POSE, _RESET = 0, 1, 2  # event kinds; at equal stamps an IMU sample sorts first
_H_POSE = np.eye(3, N_STATE)
_H_GYRO = np.zeros((1, N_STATE))
_H_GYRO[0, IR] = _H_GYRO[0, IB] = 1.0
_I = np.eye(N_STATE)


def wrap_angle(a: float) -> float:
    """a wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _sinc(u: float) -> float:
    return 1.0 - u * u / 6.0 if abs(u) < 1e-4 else math.sin(u) / u


# -- configuration, inputs, outputs -------------------------------------------------------------

MAX_PREDICTION_GAP = 10.0  # s, see _predict


@dataclass(frozen=True)
class FilterConfig:
    gyro_noise_density: float = 0.001        # rad/s/sqrt(Hz), white noise of the yaw rate
    gyro_bias_random_walk: float = 1e-4      # rad/s^2/sqrt(Hz)
    accel_noise_density: float = 0.01        # m/s^2/sqrt(Hz), on a_x and a_y
    yaw_acceleration_density: float = 0.5    # rad/s^2/sqrt(Hz), process noise of r
    pose_position_std: float = 0.05          # m, when a pose has no usable covariance
    pose_yaw_std: float = 0.01               # rad, idem
    initial_velocity_std: float = 15.0       # m/s, v_x and v_y at the first pose
    initial_yaw_rate_std: float = 1.0        # rad/s
    initial_gyro_bias_std: float = 0.02      # rad/s
    gate_chi2: float = CHI2_3DOF_999         # squared Mahalanobis distance, 3 DOF
    reinit_after: int = 5                    # consecutive rejections that re-initialize
    history_window: float = 1.0              # s
    dead_reckoning_after: float = 0.5        # s without a fused pose: status dead_reckoning
    lost_after: float = 2.0                  # s without a fused pose: status lost
    max_step: float = 0.02                   # s, longest prediction step
    nominal_imu_period: float = 0.01         # s, for the first gyro sample's R_g
    max_imu_period: float = 0.1              # s, clamps dt_imu in R_g (after a gap)
    reset_after_old_imu: int = 10            # IMU samples in a row too old: time jumped, reset

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{f.name} = {v!r} is not a finite number")
        positive = ("gyro_noise_density", "accel_noise_density", "yaw_acceleration_density",
                    "pose_position_std", "pose_yaw_std", "initial_velocity_std",
                    "initial_yaw_rate_std", "initial_gyro_bias_std", "gate_chi2",
                    "history_window", "dead_reckoning_after", "lost_after", "max_step",
                    "nominal_imu_period", "max_imu_period")
        for name in positive:
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} = {getattr(self, name)!r} must be > 0")
        if self.gyro_bias_random_walk < 0.0:
            raise ValueError("gyro_bias_random_walk must be >= 0")
        for name in ("reinit_after", "reset_after_old_imu"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValueError(f"{name} = {v!r} must be an integer >= 1")
        if not self.lost_after > self.dead_reckoning_after:
            raise ValueError(f"lost_after ({self.lost_after} s) must exceed "
                             f"dead_reckoning_after ({self.dead_reckoning_after} s)")


@dataclass(frozen=True)
class ImuInput:
    time: float      # s, measurement stamp
    yaw_rate: float  # rad/s, gyro z (true rate + bias + noise)
    accel_x: float   # m/s^2, body frame, centre of mass, without gravity
    accel_y: float   # m/s^2


@dataclass(frozen=True, eq=False)
class PoseInput:
    time: float      # s, measurement stamp (not arrival)
    x: float         # m, map
    y: float         # m, map
    yaw: float       # rad (any branch)
    covariance: np.ndarray | None = None  # 3x3 of (x, y, yaw); None: the configured stds


class FilterStatus(str, Enum):
    UNINITIALIZED = "uninitialized"
    TRACKING = "tracking"
    DEAD_RECKONING = "dead_reckoning"
    LOST = "lost"


class PoseResult(str, Enum):
    INITIALIZED = "initialized"          # first pose: the filter starts from it
    FUSED = "fused"
    REJECTED = "rejected"                # failed the gate, discarded
    REINITIALIZED = "reinitialized"      # reinit_after-th rejection in a row, or after `lost`
    DROPPED_OLD = "dropped_old"          # older than the history or the last (re-)init
    DROPPED_DUPLICATE = "dropped_duplicate"
    INVALID = "invalid"                  # not finite


class ImuResult(str, Enum):
    ACCEPTED = "accepted"
    BUFFERED = "buffered"                # before the first pose: kept for the replay
    DROPPED_OLD = "dropped_old"
    DROPPED_DUPLICATE = "dropped_duplicate"
    INVALID = "invalid"


@dataclass(frozen=True)
class PoseOutcome:
    result: PoseResult
    late: bool = False          # stamped before the newest input: fused by re-propagation
    out_of_order: bool = False  # stamped before the newest fused pose
    mahalanobis2: float = math.nan  # d^2 of the innovation (nan when not gated)
    replayed: int = 0           # events re-processed after it

    @property
    def accepted(self) -> bool:
        return self.result in (PoseResult.INITIALIZED, PoseResult.FUSED,
                               PoseResult.REINITIALIZED)


@dataclass(frozen=True)
class ImuOutcome:
    result: ImuResult
    replayed: int = 0
    reset: bool = False  # this sample found time jumped back and reset the filter


@dataclass(frozen=True)
class FilterCounters:
    poses_received: int = 0
    poses_fused: int = 0          # initialized + fused + reinitialized
    poses_late: int = 0           # fused by re-propagation (stamp before the newest input)
    poses_out_of_order: int = 0   # stamp before the newest fused pose (fused or dropped)
    poses_rejected: int = 0       # discarded by the gate
    reinitializations: int = 0    # after reinit_after rejections or after `lost`
    poses_dropped: int = 0        # too old or duplicate
    poses_invalid: int = 0
    pose_covariance_defaults: int = 0  # poses whose covariance was unusable (configured stds)
    imu_received: int = 0
    imu_dropped: int = 0
    imu_invalid: int = 0
    replayed_events: int = 0
    resets: int = 0               # time jumped back: history cleared, waiting for a pose


@dataclass(frozen=True, eq=False)
class Estimate:
    time: float                 # s, stamp of the newest input
    state: np.ndarray           # (7,) in STATE_NAMES order
    covariance: np.ndarray      # (7, 7)
    status: FilterStatus
    time_since_pose: float      # s, from the last fused pose's stamp to `time`

    @property
    def x(self) -> float:
        return float(self.state[IX])

    @property
    def y(self) -> float:
        return float(self.state[IY])

    @property
    def yaw(self) -> float:
        return float(self.state[IYAW])

    @property
    def v_x(self) -> float:
        return float(self.state[IVX])

    @property
    def v_y(self) -> float:
        return float(self.state[IVY])

    @property
    def yaw_rate(self) -> float:
        return float(self.state[IR])

    @property
    def gyro_bias(self) -> float:
        return float(self.state[IB])

    def std(self, name: str) -> float:
        i = STATE_NAMES.index(name)
        return math.sqrt(max(float(self.covariance[i, i]), 0.0))


# -- the filter ---------------------------------------------------------------------------------

class _Snapshot:
    """The filter after an event. s/P are None before the first pose."""
    __slots__ = ("time", "s", "P", "accel", "last_imu_time", "last_pose_time")

    def __init__(self, time, s, P, accel, last_imu_time, last_pose_time):
        self.time = time
        self.s = s
        self.P = P
        self.accel = accel
        self.last_imu_time = last_imu_time
        self.last_pose_time = last_pose_time


_EMPTY = _Snapshot(-math.inf, None, None, (0.0, 0.0), None, None)


class _Event:
    __slots__ = ("key", "kind", "data", "R", "snap")

    def __init__(self, kind, data, R=None):
        self.key = (data.time, 0 if kind == _IMU else 1)
        self.kind = kind
        self.data = data
        self.R = R
        self.snap: _Snapshot | None = None


class PoseImuFilter:
    """EKF over [x, y, yaw, v_x, v_y, yaw_rate, gyro_bias]; see the module docstring.

    Feed inputs in any order with `add_imu` / `add_pose`; read `estimate()` (None before the
    first pose) and `counters`. The outcome of every input is returned as data."""

    def __init__(self, config: FilterConfig = FilterConfig()):
        self._config = config
        self._counts = {f.name: 0 for f in fields(FilterCounters)}
        self._clear()

    def _clear(self) -> None:
        self._events: list[_Event] = []
        self._keys: list[tuple[float, int]] = []
        self._floor = -math.inf          # stamp of the last (re-)initialization
        self._newest_pose = -math.inf    # newest fused pose stamp
        self._rejections = 0             # consecutive gate failures
        self._old_imu = 0                # consecutive IMU samples too old to use

    def reset(self) -> None:
        """Forget the history and the state (the counters stay); the next pose initializes."""
        self._clear()
        self._counts["resets"] += 1

    # -- public ----------------------------------------------------------------------------------

    @property
    def config(self) -> FilterConfig:
        return self._config

    def reconfigure(self, config: FilterConfig) -> None:
        """New noise/gating/timing settings; they apply to inputs from now on (the stored
        history is not re-run)."""
        self._config = config

    @property
    def counters(self) -> FilterCounters:
        return FilterCounters(**self._counts)

    @property
    def consecutive_rejections(self) -> int:
        return self._rejections

    @property
    def initialized(self) -> bool:
        return bool(self._events) and self._events[-1].snap.s is not None

    def estimate(self) -> Estimate | None:
        if not self.initialized:
            return None
        snap = self._events[-1].snap
        since = snap.time - snap.last_pose_time
        c = self._config
        if since > c.lost_after:
            status = FilterStatus.LOST
        elif since > c.dead_reckoning_after:
            status = FilterStatus.DEAD_RECKONING
        else:
            status = FilterStatus.TRACKING
        s, P = snap.s.copy(), snap.P.copy()
        s.flags.writeable = False
        P.flags.writeable = False
        return Estimate(snap.time, s, P, status, since)

    def status(self) -> FilterStatus:
        e = self.estimate()
        return FilterStatus.UNINITIALIZED if e is None else e.status

    def add_imu(self, imu: ImuInput) -> ImuOutcome:
        n = self._counts
        n["imu_received"] += 1
        if not all(map(math.isfinite, (imu.time, imu.yaw_rate, imu.accel_x, imu.accel_y))):
            n["imu_invalid"] += 1
            return ImuOutcome(ImuResult.INVALID)
        event = _Event(_IMU, imu)
        i = self._insertion_index(event.key)
        was_reset = False
        if i is None:
            self._old_imu += 1
            if self._old_imu < self._config.reset_after_old_imu:
                n["imu_dropped"] += 1
                return ImuOutcome(ImuResult.DROPPED_OLD)
            self.reset()  # time jumped back: start again from this sample
            i, was_reset = 0, True
        self._old_imu = 0
        if i < len(self._keys) and self._keys[i] == event.key:
            n["imu_dropped"] += 1
            return ImuOutcome(ImuResult.DROPPED_DUPLICATE)
        replayed = self._insert(i, event)
        if self._events[-1].snap.s is None:
            return ImuOutcome(ImuResult.BUFFERED, replayed, was_reset)
        return ImuOutcome(ImuResult.ACCEPTED, replayed)

    def add_pose(self, pose: PoseInput) -> PoseOutcome:
        n = self._counts
        c = self._config
        n["poses_received"] += 1
        if not all(map(math.isfinite, (pose.time, pose.x, pose.y, pose.yaw))):
            n["poses_invalid"] += 1
            return PoseOutcome(PoseResult.INVALID)
        R = self._pose_noise(pose.covariance)
        event = _Event(_POSE, pose, R)
        out_of_order = pose.time < self._newest_pose
        if out_of_order:
            n["poses_out_of_order"] += 1
        i = self._insertion_index(event.key)
        if i is None or pose.time < self._floor:
            n["poses_dropped"] += 1
            return PoseOutcome(PoseResult.DROPPED_OLD, out_of_order=out_of_order)
        if i < len(self._keys) and self._keys[i] == event.key:
            n["poses_dropped"] += 1
            return PoseOutcome(PoseResult.DROPPED_DUPLICATE, out_of_order=out_of_order)
        late = bool(self._events) and event.key < self._keys[-1]
        prev = self._events[i - 1].snap if i > 0 else _EMPTY

        d2 = math.nan
        if prev.s is None:
            result = PoseResult.INITIALIZED
        elif pose.time - prev.last_pose_time > c.lost_after:
            result = PoseResult.REINITIALIZED
        else:
            s, P = self._predict(prev, pose.time)
            nu, S = self._pose_innovation(s, P, pose, R)
            d2 = float(nu @ np.linalg.solve(S, nu))
            if d2 <= c.gate_chi2:
                result = PoseResult.FUSED
            else:
                self._rejections += 1
                if self._rejections < c.reinit_after:
                    n["poses_rejected"] += 1
                    return PoseOutcome(PoseResult.REJECTED, late, out_of_order, d2)
                result = PoseResult.REINITIALIZED
        self._rejections = 0
        if result is not PoseResult.FUSED:
            event.kind = _RESET
            self._floor = max(self._floor, pose.time)
            if result is PoseResult.REINITIALIZED:
                n["reinitializations"] += 1
        n["poses_fused"] += 1
        if late:
            n["poses_late"] += 1
        self._newest_pose = max(self._newest_pose, pose.time)
        replayed = self._insert(i, event)
        return PoseOutcome(result, late, out_of_order, d2, replayed)

    # -- history ---------------------------------------------------------------------------------

    def _insertion_index(self, key) -> int | None:
        """Where an event with `key` goes, or None if it is too old to be re-propagated."""
        if not self._events:
            return 0
        i = bisect.bisect_left(self._keys, key)
        if i == 0 or key[0] < self._keys[-1][0] - self._config.history_window:
            return None
        return i

    def _insert(self, i: int, event: _Event) -> int:
        self._events.insert(i, event)
        self._keys.insert(i, event.key)
        for j in range(i, len(self._events)):
            prev = self._events[j - 1].snap if j > 0 else _EMPTY
            self._events[j].snap = self._apply(self._events[j], prev)
        replayed = len(self._events) - 1 - i
        self._counts["replayed_events"] += replayed
        cutoff = self._keys[-1][0] - self._config.history_window
        k = bisect.bisect_left(self._keys, (cutoff, -1)) - 1  # last event before the window
        if k > 0:
            del self._events[:k]
            del self._keys[:k]
        return replayed

    # -- filter steps ----------------------------------------------------------------------------

    def _apply(self, event: _Event, prev: _Snapshot) -> _Snapshot:
        d = event.data
        t = d.time
        c = self._config
        if event.kind == _IMU:
            accel = (d.accel_x, d.accel_y)
            if prev.s is None:
                return _Snapshot(t, None, None, accel, t, prev.last_pose_time)
            s, P = self._predict(prev, t)
            dt = c.nominal_imu_period if prev.last_imu_time is None else \
                min(max(t - prev.last_imu_time, 1e-4), c.max_imu_period)
            R = np.array([[c.gyro_noise_density ** 2 / dt]])
            nu = np.array([d.yaw_rate - s[IR] - s[IB]])
            s, P = _update(s, P, _H_GYRO, nu, R)
            return _Snapshot(t, s, P, accel, t, prev.last_pose_time)
        if event.kind == _POSE and prev.s is not None:
            s, P = self._predict(prev, t)
            nu, _ = self._pose_innovation(s, P, d, event.R)
            s, P = _update(s, P, _H_POSE, nu, event.R)
            s[IYAW] = wrap_angle(s[IYAW])
            return _Snapshot(t, s, P, prev.accel, prev.last_imu_time, t)
        # (re-)initialization at the pose: position and yaw from it, the rest predicted (or the
        # initial priors at the first pose)
        if prev.s is None:
            s = np.zeros(N_STATE)
            P = np.diag([0.0, 0.0, 0.0, c.initial_velocity_std ** 2, c.initial_velocity_std ** 2,
                         c.initial_yaw_rate_std ** 2, c.initial_gyro_bias_std ** 2])
        else:
            s, P = self._predict(prev, t)
            P[:3, :] = 0.0
            P[:, :3] = 0.0
        s[:3] = (d.x, d.y, wrap_angle(d.yaw))
        P[:3, :3] = event.R
        return _Snapshot(t, s, P, prev.accel, prev.last_imu_time, t)

    def _predict(self, prev: _Snapshot, t: float) -> tuple[np.ndarray, np.ndarray]:
        s, P = prev.s.copy(), prev.P.copy()
        dt = t - prev.time
        if dt <= 0.0:
            return s, P
        c = self._config
        # a gap beyond MAX_PREDICTION_GAP is integrated in at most that many steps: the filter
        # is lost by then (pose_lost_after) and re-initializes on the next pose; unbounded steps
        # would let one far-future stamp block the node
        steps = max(1, math.ceil(min(dt, MAX_PREDICTION_GAP) / c.max_step - 1e-9))
        h = dt / steps
        D = np.diag([0.0, 0.0, 0.0, c.accel_noise_density ** 2, c.accel_noise_density ** 2,
                     c.yaw_acceleration_density ** 2, c.gyro_bias_random_walk ** 2])
        for _ in range(steps):
            s, P = _predict_step(s, P, prev.accel, h, D)
        return s, P

    def _pose_innovation(self, s, P, pose, R):
        nu = np.array([pose.x - s[IX], pose.y - s[IY], wrap_angle(pose.yaw - s[IYAW])])
        return nu, P[:3, :3] + R

    def _pose_noise(self, cov) -> np.ndarray:
        if cov is not None:
            R = np.asarray(cov, dtype=float)
            if R.shape == (3, 3) and np.all(np.isfinite(R)):
                R = 0.5 * (R + R.T)
                if np.linalg.eigvalsh(R)[0] > 0.0:
                    return R
            self._counts["pose_covariance_defaults"] += 1
        c = self._config
        return np.diag([c.pose_position_std ** 2, c.pose_position_std ** 2,
                        c.pose_yaw_std ** 2])


def _predict_step(s: np.ndarray, P: np.ndarray, accel, h: float, D: np.ndarray):
    psi, vx, vy, r = s[IYAW], s[IVX], s[IVY], s[IR]
    ax, ay = accel
    th = r * h
    ct, st = math.cos(th), math.sin(th)
    S = h * _sinc(th)
    C = h * math.sin(0.5 * th) * _sinc(0.5 * th)
    vx1 = ct * vx + st * vy + S * ax + C * ay
    vy1 = -st * vx + ct * vy - C * ax + S * ay
    psi1 = psi + th
    c0, s0, c1, s1 = math.cos(psi), math.sin(psi), math.cos(psi1), math.sin(psi1)
    out = s.copy()
    out[IX] += 0.5 * h * (c0 * vx - s0 * vy + c1 * vx1 - s1 * vy1)
    out[IY] += 0.5 * h * (s0 * vx + c0 * vy + s1 * vx1 + c1 * vy1)
    out[IYAW] = wrap_angle(psi1)
    out[IVX], out[IVY] = vx1, vy1
    A = np.zeros((N_STATE, N_STATE))
    A[IX, IYAW], A[IX, IVX], A[IX, IVY] = -s0 * vx - c0 * vy, c0, -s0
    A[IY, IYAW], A[IY, IVX], A[IY, IVY] = c0 * vx - s0 * vy, s0, c0
    A[IYAW, IR] = 1.0
    A[IVX, IVY], A[IVX, IR] = r, vy
    A[IVY, IVX], A[IVY, IR] = -r, -vx
    Ah = A * h
    F = _I + Ah + 0.5 * (Ah @ Ah)
    M = _I + 0.5 * Ah
    return out, F @ P @ F.T + (M @ D @ M.T) * h


def _update(s, P, H, nu, R):
    PHt = P @ H.T
    if H.shape[0] == 1:  # the gyro: a scalar innovation covariance
        K = PHt / (H @ PHt + R)[0, 0]
    else:
        K = np.linalg.solve(H @ PHt + R, PHt.T).T
    s = s + K @ nu
    IKH = _I - K @ H
    P = IKH @ P @ IKH.T + K @ R @ K.T
    return s, 0.5 * (P + P.T)
