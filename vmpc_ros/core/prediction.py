"""Prediction over an arbitrary step schedule, paper eqs. (19)-(22), built by rolling.

Increment formulation (eq. 19): the free moves are the steering increments du_0 .. du_{Nc-1};
u(j) = u_prev + du_0 + ... + du_min(j, Nc-1) is the input level at prediction point j. With the
augmented state s_j = [x(j); u(j)] every step of eq. (18) reads

    x(j+1) = A_j x(j) + (B1_j + B2_j) u(j) + B2_j du_{j+1} + W_j kappa_j
    u(j+1) = u(j) + du_{j+1}                       (du_{j+1} = 0 for j + 1 >= Nc)

i.e. s_{j+1} = Atilde_j s_j + [B2_j; 1] du_{j+1} + [W_j; 0] kappa_j, which is eq. (20) with
Atilde = [[A, B1 + B2], [0, 1]] (an FOH step couples du_{j+1} into x(j+1) through B2; for a ZOH
step B2 = 0). Rolling this over the schedule from s_0 = [x0; u_prev + du_0] expresses every s_j
as a matrix acting on the stacked vector [x0 (4), u_prev (1), du (Nc), kappa (Np)]; its output
rows (eq. 21, eta = [e_y, e_phi]) give eq. (22):

    Y = Psi [x0; u_prev] + Theta dU + Gamma kappa,

kappa_j being the reference curvature previewed for step j (the paper's W_s / W_l terms with a
per-step curvature instead of one value for the whole horizon). x has the model's n states (4, or
5 with the steering lag's wheel angle, `vmpc_ros.core.model`); x0 then includes the wheel angle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from vmpc_ros.core.discretization import DiscreteStep
from vmpc_ros.core.model import NUM_STATES, OUTPUT_ROWS
from vmpc_ros.core.schedule import Schedule


@dataclass(frozen=True)
class PredictionMatrices:
    """Eq. (22). Outputs are stacked per point: [e_y(1), e_phi(1), e_y(2), e_phi(2), ...]."""

    psi: np.ndarray     # (2 Np, n + 1): response to [x0; u_prev]
    theta: np.ndarray   # (2 Np, Nc): response to the increments
    gamma: np.ndarray   # (2 Np, Np): response to the previewed curvature

    def outputs(self, x0: np.ndarray, u_prev: float, du: np.ndarray,
                kappa: np.ndarray) -> np.ndarray:
        return self.psi @ np.append(x0, u_prev) + self.theta @ du + self.gamma @ kappa


class Predictor:
    """Rolls per-step models over one schedule; the index bookkeeping is done once."""

    def __init__(self, schedule: Schedule, control_horizon: int, num_states: int = NUM_STATES):
        np_, nc = schedule.num_steps, control_horizon
        self.num_states = n = num_states
        self.num_augmented = na = num_states + 1  # augmented state [x; u]
        if not 1 <= nc <= np_:
            raise ValueError(f"control horizon {nc} must be within 1..{np_} (prediction steps)")
        self.schedule = schedule
        self.num_steps = np_
        self.control_horizon = nc
        self.num_columns = na + nc + np_
        self.col_du = na
        self.col_kappa = na + nc
        s0 = np.zeros((na, self.num_columns))
        s0[:n, :n] = np.eye(n)
        s0[n, n] = 1.0          # u(0) = u_prev + du_0
        s0[n, self.col_du] = 1.0
        self._s0 = s0
        self._steps = np.arange(np_)
        # du_{j+1} enters at step j while j + 1 < Nc
        self._du_steps = np.arange(min(np_, nc - 1))
        self._du_cols = self.col_du + self._du_steps + 1
        self._kappa_cols = self.col_kappa + self._steps
        inj = np.zeros((np_, na, self.num_columns))
        inj[self._du_steps, n, self._du_cols] = 1.0
        self._inj = inj
        self._atilde = np.zeros((len(schedule.distinct), na, na))
        self._atilde[:, n, n] = 1.0
        self._states = np.empty((np_, na, self.num_columns))
        self._out_index = np.array(OUTPUT_ROWS)

    def matrices(self, discrete: Sequence[DiscreteStep]) -> PredictionMatrices:
        """`discrete[i]` is the model of `schedule.distinct[i]` at the current speed."""
        atilde, inj, states = self._atilde, self._inj, self._states
        n, na = self.num_states, self.num_augmented
        for i, d in enumerate(discrete):
            atilde[i, :n, :n] = d.A
            atilde[i, :n, n] = d.B1 + d.B2
        idx = self.schedule.distinct_index
        B2 = np.array([d.B2 for d in discrete])[idx]
        W = np.array([d.W_per_curvature for d in discrete])[idx]
        inj[self._du_steps, :n, self._du_cols] = B2[self._du_steps]
        inj[self._steps, :n, self._kappa_cols] = W
        prev = self._s0
        for j in range(self.num_steps):
            cur = states[j]
            np.matmul(atilde[idx[j]], prev, out=cur)
            cur += inj[j]
            prev = cur
        y = states[:, self._out_index, :].reshape(2 * self.num_steps, self.num_columns)
        return PredictionMatrices(
            psi=y[:, :na], theta=y[:, self.col_du:self.col_kappa], gamma=y[:, self.col_kappa:],
        )
