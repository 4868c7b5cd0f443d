"""Continuous path-tracking error model of the paper, eqs. (10)-(11), with the errata applied.

State x = [e_y, e_y', e_phi, e_phi'] (lateral error, its rate, heading error, its rate), input
u = delta_f (front wheel angle), disturbance the reference yaw rate phi_ref' = v_x kappa (eq. 4):

    x' = A(v_x) x + B u + W,                                                        (11)

    A = [[0, 1,                         0,                     0                          ],
         [0, -(2C_f + 2C_r)/(m v),       (2C_f + 2C_r)/m,       (-2 l_f C_f + 2 l_r C_r)/(m v)],
         [0, 0,                         0,                     1                          ],
         [0, (-2 l_f C_f + 2 l_r C_r)/(I v), (2 l_f C_f - 2 l_r C_r)/I,
             -(2 l_f^2 C_f + 2 l_r^2 C_r)/(I v)]]
    B = [0, 2 C_f / m, 0, 2 l_f C_f / I]
    W = [0, (-2 l_f C_f + 2 l_r C_r)/(m v) - v, 0, -(2 l_f^2 C_f + 2 l_r^2 C_r)/(I v)] * phi_ref'

(Rajamani, Vehicle Dynamics and Control, eq. 2.45; the paper's eq. (10) prints l_f twice in the
numerator of the e_phi'' <- e_y' term, eq. (11) is right.) C_f and C_r are per tire, so 2 C is the
axle's stiffness (Table 1, eq. 2).

On a curve the vehicle cannot hold e_phi = 0 and e_y = 0 together: in steady cornering its yaw
differs from the path heading by its sideslip. `steady_state_heading_error` gives that e_phi per
unit curvature; the controller uses it as the heading reference (eta_ref of eq. 23) so that the
heading weight does not pull the vehicle off the path in long bends.

Known limitation (inherited from the paper, which drops the phi_ref'' term of eq. 8 on the way
to eq. 10): with a curvature that changes along the horizon, W switches the reference yaw rate
step by step while the vehicle's yaw rate cannot jump, so the predicted e_phi' misses a
-v_x (kappa_{j+1} - kappa_j) jump at each step boundary. Open loop this mispredicts a clothoid
entry at 50 km/h by ~0.28 m at the end of the 1.54 s horizon; adding the term did not improve
the closed loop (max |e_y| 6.4 -> 7.6 mm at 50 km/h on the demo road), so the model stays as
published.

Steering actuator (a vehicle with `steer_time_constant` tau > 0): the wheel angle delta becomes
a fifth state, the commanded angle u the input, through a first-order lag:

    delta' = (u - delta) / tau,
    [x; delta]' = [[A, B], [0, -1/tau]] [x; delta] + [0; 1/tau] u + [W; 0],

so that the discretization (eq. 18, any hold) and the prediction (eq. 22) run unchanged on the
five-state model. A vehicle with tau = 0 keeps the four-state model (the command is the wheel
angle). The actuator's dead time is not part of A: the controller predicts the state over the
commands in flight (`vmpc_ros.core.actuator`).

The disturbance is returned per unit curvature, `w_per_curvature = g(v) * v`, so that
W = w_per_curvature * kappa for any previewed curvature kappa.

Low speed: A and W divide by v_x. The model is only evaluated for v_x >= `min_speed` (a config
value, 1 m/s by default: walking pace); the controller evaluates it at max(v_x, min_speed), i.e.
below walking pace it predicts with the dynamics of a vehicle at walking pace. Zero, negative
and non-finite speeds are rejected here with ValueError (the controller turns them into a status).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vmpc_ros.core.params import VehicleParams

NUM_STATES = 4  # the tracking error state x; the model may add the wheel angle (`num_states`)
STATE_NAMES = ("e_y", "e_y_dot", "e_phi", "e_phi_dot")
STEER_STATE = 4  # row of the wheel angle in a model with an actuator lag
# Rows of the state that are the outputs eta = [e_y, e_phi] (eq. 21).
OUTPUT_ROWS = (0, 2)


@dataclass(frozen=True)
class ErrorModel:
    """A(v), B and the disturbance per unit curvature at one speed (eq. 11)."""

    speed: float
    A: np.ndarray
    B: np.ndarray
    w_per_curvature: np.ndarray

    @property
    def num_states(self) -> int:
        return self.A.shape[0]


class ErrorDynamics:
    """Builds `ErrorModel`s of one vehicle; the speed-independent coefficients are computed once."""

    def __init__(self, vehicle: VehicleParams):
        m, iz = vehicle.mass, vehicle.yaw_inertia
        lf, lr = vehicle.cg_to_front_axle, vehicle.cg_to_rear_axle
        cf, cr = 2.0 * vehicle.cornering_stiffness_front, 2.0 * vehicle.cornering_stiffness_rear
        self.vehicle = vehicle
        self._a22 = -(cf + cr) / m            # times 1/v
        self._a23 = (cf + cr) / m
        self._a24 = (-lf * cf + lr * cr) / m  # times 1/v
        self._a42 = (-lf * cf + lr * cr) / iz  # times 1/v
        self._a43 = (lf * cf - lr * cr) / iz
        self._a44 = -(lf * lf * cf + lr * lr * cr) / iz  # times 1/v
        self._B = np.array([0.0, cf / m, 0.0, lf * cf / iz])
        self._B.flags.writeable = False
        self.steer_time_constant = vehicle.steer_time_constant
        self.num_states = NUM_STATES + (1 if self.steer_time_constant > 0.0 else 0)
        if self.num_states > NUM_STATES:
            inv_tau = 1.0 / self.steer_time_constant
            self._B = np.zeros(self.num_states)
            self._B[STEER_STATE] = inv_tau
            self._B.flags.writeable = False
            self._B_wheel = np.array([0.0, cf / m, 0.0, lf * cf / iz])
        self._ss_heading_const = -lr
        self._ss_heading_v2 = lf * m / (cr * (lf + lr))

    def at_speed(self, speed: float) -> ErrorModel:
        if not (math.isfinite(speed) and speed > 0.0):
            raise ValueError(
                f"the error model needs a positive finite speed, got v_x = {speed!r} m/s")
        inv_v = 1.0 / speed
        A = np.array([
            [0.0, 1.0, 0.0, 0.0],
            [0.0, self._a22 * inv_v, self._a23, self._a24 * inv_v],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, self._a42 * inv_v, self._a43, self._a44 * inv_v],
        ])
        # W = g(v) phi_ref' with phi_ref' = v kappa  ->  per unit curvature: g(v) v
        w = np.array([0.0, self._a24 - speed * speed, 0.0, self._a44])
        if self.num_states > NUM_STATES:  # [x; delta] with the lag
            A5 = np.zeros((self.num_states, self.num_states))
            A5[:NUM_STATES, :NUM_STATES] = A
            A5[:NUM_STATES, STEER_STATE] = self._B_wheel
            A5[STEER_STATE, STEER_STATE] = -1.0 / self.steer_time_constant
            return ErrorModel(speed=speed, A=A5, B=self._B, w_per_curvature=np.append(w, 0.0))
        return ErrorModel(speed=speed, A=A, B=self._B, w_per_curvature=w)

    def steady_state_heading_error(self, speed: float) -> float:
        """e_phi per unit curvature when cornering steadily on the path (e_y = 0, all rates 0).

        Rows 2 and 4 of A x + B delta + W = 0 with x = [0, 0, e_phi, 0] give a 2x2 system in
        (e_phi, delta); the result is e_phi_ss = -l_r kappa + l_f m v^2 kappa / (2 C_r L)
        (Rajamani eq. 3.13; computed in that closed form): the yaw differs from the path heading
        by the sideslip.
        """
        return self._ss_heading_const + self._ss_heading_v2 * speed * speed
