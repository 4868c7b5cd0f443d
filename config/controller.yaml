# VMPC / MPC path-tracking controller (paper Sections 3-4, Table 2). SI units.
# `schedule` picks one of `schedules` (the node's default, `vmpc-eval --controller default`);
# the other entries are the baselines of the comparison.
# A schedule is a list of segments {count: steps, dt: step length in s, hold: zoh | foh}, or
# {steps: [segments], control_horizon: N} to give it its own N_c, or
# {by_speed: [{up_to: m/s, control_horizon: N, steps: [segments]}, ...]}: one horizon per speed
# band (the first band whose up_to >= v_x, with 3 % hysteresis at the edges; the last band must
# reach model.max_speed). A band may add `weights: {steer_increment: ..., ...}` (any of the
# keys of `weights` below but `outputs`): its own cost weights, in place of the global ones in
# that band (the node's weight_* parameters set the global ones, not a band's own).
schedule: vmpc_speed
schedules:
  # The default: N_s scheduled on speed (the paper's Remark 1) with free moves that reach the
  # long FOH section (N_c > N_s). Up to 60 km/h, where 0.02 s steps cover little road, 25 short
  # steps (0.5 s) plus 8 long ones (1.3 s in all, N_c = 28: three moves in the FOH section);
  # above, 16 short steps plus 12 long ones (1.52 s, N_c = 20: four FOH moves), a smaller QP.
  # Chosen on the built-in roads (README, "Results": how, and where it loses).
  vmpc_speed:
    by_speed:
      - up_to: 16.7
        control_horizon: 28
        steps:
          - {count: 25, dt: 0.02, hold: zoh}
          - {count: 8, dt: 0.10, hold: foh}
      - up_to: 45.0
        control_horizon: 20
        steps:
          - {count: 16, dt: 0.02, hold: zoh}
          - {count: 12, dt: 0.10, hold: foh}
  # vmpc_speed with the high band tuned by vmpc-tune (README, "The high speed band's weights and
  # horizon, tuned on the worst cells": trial 62 of a 63-trial study on highway 100/120 and
  # double_lane 70 km/h at lag 0.3 s, dead 0.12 s; values as the study wrote them). The low band
  # is vmpc_speed's; the high band looks 2.37 s ahead in 15 short + 9 long steps of 0.23 s, with
  # weights of its own (the global `weights` below and the node's weight_* serve the low band).
  vmpc_speed_tuned:
    by_speed:
      - up_to: 16.7
        control_horizon: 28
        steps:
          - {count: 25, dt: 0.02, hold: zoh}
          - {count: 8, dt: 0.10, hold: foh}
      - up_to: 45.0
        control_horizon: 19
        steps:
          - {count: 15, dt: 0.02, hold: zoh}
          - {count: 9, dt: 0.23, hold: foh}
        weights: {steer_increment: 7229.572193079513, lateral_error: 2021.2439029984378,
                  heading_error: 14.56915830762926, slack: 16784.30236612938}
  # Table 2: N_s = 12 short ZOH steps of T_s = 0.02 s, then N_p - N_s = 13 long FOH steps of
  # T_l = 0.1 s: N_p = 25 prediction points over 1.54 s.
  vmpc:
    - {count: 12, dt: 0.02, hold: zoh}
    - {count: 13, dt: 0.10, hold: foh}
  # standard MPC: the same 25 points, all short (0.5 s of preview)
  mpc:
    - {count: 25, dt: 0.02, hold: zoh}
  # standard MPC over the VMPC's 1.54 s (77 points, three times the QP rows)
  mpc_long:
    - {count: 77, dt: 0.02, hold: zoh}
  # VMPC whose free moves reach four FOH steps into the long section (N_c = 16 > N_s = 12, as
  # the paper's eq. (22) U vector implies). With Table 2's N_c = 10 every move lies in the first
  # 0.2 s and the last one is held for 1.34 s, which makes the controller enter curves late;
  # this one tracks 2-7x closer at about the same solve time (README, "Results").
  vmpc_nc16:
    control_horizon: 16
    steps:
      - {count: 12, dt: 0.02, hold: zoh}
      - {count: 13, dt: 0.10, hold: foh}

control_period: 0.02    # s, T_s: one controller step per tick (50 Hz)
control_horizon: 10     # N_c (Table 2): free steering increments

# Weights of eq. (23), one set for every schedule and condition. The paper does not give Q, R
# or rho; these were chosen on the built-in roads with the multi-body plant and the sedan's
# actuator model (README, "Results"). Without the actuator in the model R had to be 1000 (with
# R = 200 VMPC and MPC-long fell into a 1.5 Hz steering oscillation at 120 km/h, the unmodelled
# 50 ms lag); with the lag as a model state R = 200 is stable on all five conditions and tracks
# 1.2-1.5x closer than R = 1000 (double_lane 15/70 km/h, highway 120 km/h, vmpc_speed and mpc).
weights:
  lateral_error: 100.0     # Q on e_y, 1/m^2
  heading_error: 100.0     # Q on e_phi, 1/rad^2
  steer_increment: 200.0   # R on each increment du, 1/rad^2
  slack: 1000.0            # rho on eps^2 (eps is a fraction of the output bounds)
  # per_point: eq. (23) as printed, every prediction point weighs the same (VMPC's 12 short
  # points then dominate its 13 long ones); per_time: Q scaled by each step's length over the
  # control period, the cost integrated over time, so that VMPC approximates MPC-long's cost
  # (README, "Results": VMPC then tracks like MPC-long at half its solve time).
  outputs: per_point

# Output reference eta_ref of eq. (23): e_y = 0 always; the heading error either the
# steady-state cornering value of the previewed curvature (steady_state: the yaw that a vehicle
# holding the path has, -l_r kappa + l_f m v^2 kappa / (2 C_r L)) or literally 0 (zero: the paper
# does not say; with it the heading weight pulls the vehicle off the path in every bend).
reference:
  heading_error: steady_state

limits:
  steer_angle: 0.5236      # rad, |delta_f| (also capped by the vehicle's max_steer_angle)
  steer_rate: 0.6          # rad/s: |du_i| <= steer_rate * dt_i (also capped by the vehicle)
  lateral_error: 1.0       # m, soft bound on predicted |e_y| (an envelope, not the target)
  heading_error: 0.35      # rad, soft bound on predicted |e_phi|
  # Upper bound of the relaxation factor eps (a fraction of the output bounds: the predicted
  # outputs stay within bound x (1 + eps)). Table 2 lists eps = 0.0148 without defining it; used
  # as this bound it makes the QP infeasible as soon as a predicted output leaves its bound by
  # 1.5 % (e.g. a vehicle that starts 1.02 m off the path), and OSQP then spends hundreds of
  # iterations proving infeasibility before the controller can only hold the steering. We
  # therefore default to 10 (infeasible only beyond 11 m / 3.8 rad, where the node's tracking
  # watchdog has long stopped the vehicle); set 0.0148 to reproduce the paper's literal value.
  slack_max: 10.0

model:
  min_speed: 1.0           # m/s: below this the model is evaluated at 1 m/s (it divides by v_x)
  max_speed: 45.0          # m/s: above this step() refuses (status speed_out_of_range)
  # The model, its discretization, the prediction matrices and the QP matrices depend on the
  # speed only: they are rebuilt when the speed moved by more than this fraction since the
  # last build (0: every tick). 1 % of speed is far below the model's own uncertainty
  # (cornering stiffness).
  relinearize_speed_change: 0.01
  # When: after_command solves the tick that crossed the tolerance with the last build and
  # re-linearizes once its command is out (the model lags the speed by one tick's change; a
  # tick's latency never carries a build), before_solve re-linearizes before the solve.
  relinearize: after_command

solver:
  # the QP solver: osqp (ADMM on the sparse QP, warm-started from the shifted previous
  # solution) or daqp (DAQP's dual active-set method on the dense QP, warm-started from the
  # previous active set; an exact solution, within OSQP's tolerance of OSQP's; with sensor
  # noise it steers 0-2.6 % busier than osqp with these weights, README "QP solvers"). The node's
  # qp_solver parameter, when set, replaces this. eps_abs, eps_rel, check_termination and
  # polish are OSQP's; max_iter caps either (OSQP: ADMM iterations, DAQP: active-set changes)
  qp_solver: osqp
  eps_abs: 1.0e-5
  eps_rel: 1.0e-5
  # iteration cap: a warm-started tick needs ~20; a cold start far off the path up to ~1100
  # (a capped tick holds the steering and its last iterate warm-starts the next tick);
  # ~2.4 us an iteration here, so 1000 is at most ~2.5 ms of the 20 ms period
  max_iter: 1000
  check_termination: 5     # iterations between convergence checks (each check costs residuals)
  polish: false
