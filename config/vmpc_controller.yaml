# vmpc_controller node (ros2 run vmpc_ros vmpc_controller --ros-args --params-file <this file>).
# Structural parameters are read-only; the weights, limits, speed and watchdog settings can be
# changed on the running node (ros2 param set /vmpc_controller weight_steer_increment 800.0);
# a value out of range is rejected with its reason. Units in the comments; SI otherwise.
/**:
  ros__parameters:
    vehicle_file: vehicle_sedan.yaml        # paper Table 1 (a name in config/ or a path)
    controller_file: controller.yaml        # schedules, weights, limits (Table 2 + ours)
    schedule: vmpc_nc16                     # vmpc (Table 2 as printed), vmpc_nc16, mpc, mpc_long
    # QP solver: osqp (ADMM) or daqp (dual active-set on the dense QP: the QP's solve 3-6x
    # faster in make bench, the same solutions within OSQP's tolerance; README "QP
    # solvers"); "" = the controller file's solver.qp_solver (osqp)
    qp_solver: ""
    # odom (the default): a tick on each odometry (the command follows the odometry it
    # answers), the 0.02 s timer as the watchdog for missing odometry; timer: a tick every
    # 0.02 s (the odometry waits up to a period)
    trigger: odom
    # lockstep: with chassis_sim in lockstep (vmpc-bringup / vmpc-demo set it): tick on the
    # odometry stamped at each 0.02 s instant once /clock is there, command stamped with it
    lockstep: false
    start_path_timeout: 10.0                # s of wall time (lockstep: the first answer waits
                                            # this long for the path)
    # SCHED_FIFO priority of the node's threads (1-99; 0: the normal policy): no normal process
    # preempts a tick. Needs CAP_SYS_NICE or `rtprio` in /etc/security/limits.conf (README
    # Deployment); refused, the node warns once and runs with the normal policy
    thread_priority: 50
    # weights and limits of the QP; defaults are controller.yaml's, listed here to tune live
    weight_lateral_error: 100.0             # Q on e_y, 1/m^2
    weight_heading_error: 100.0             # Q on e_phi, 1/rad^2
    # R on each steering increment, 1/rad^2. controller.yaml's 1000 is tuned on noise-free
    # ground truth; with localization in the loop (lidar pose noise 2 cm, 50 ms latency, a
    # noisy gyro) the derivative states are noisy, and at 100 km/h on the multi-body plant
    # R = 1000 let that noise drive the steering into its rate limit until the car spun.
    # R = 5000 tracks the graph's highway demo within 5 cm and the double-lane road at 50 km/h
    # within 3 cm (README, "The ROS 2 graph").
    weight_steer_increment: 5000.0
    weight_slack: 1000.0                    # rho on the relaxation factor
    steer_angle_limit: 0.5236               # rad
    steer_rate_limit: 0.6                   # rad/s
    lateral_error_limit: 1.0                # m, soft output bound
    heading_error_limit: 0.35               # rad, soft output bound
    slack_max: 10.0                         # relaxation factor bound (fraction of the bounds)
    # speed command
    max_lateral_accel: 3.0                  # m/s^2: v <= sqrt(a / max|kappa| over the horizon)
    max_accel: 1.5                          # m/s^2
    max_decel: 3.0                          # m/s^2, also the safe-stop deceleration
    # watchdogs
    odom_timeout: 0.2                       # s: older odometry -> safe stop
    max_lateral_error: 2.0                  # m: beyond -> latched stop, ERROR
    max_heading_error: 0.8                  # rad: beyond -> latched stop, ERROR
    max_qp_failures: 10                     # consecutive failed ticks -> latched stop, ERROR
    # odometry whose standard deviations (from its covariance) exceed these is refused: stop
    # (a stand-still before the first usable odometry); localization_bridge marks an estimate
    # it has not converged or has lost (1e6 variances) this way with odom_trigger: imu. With
    # 0.5 m / 0.5 m/s a car at 100 km/h was taken over after the second pose (0.16 s) on a
    # position still 0.1-0.16 m off: up to 0.10 m of lateral error at the start (seeds 0-3,
    # multi-body plant); with these the take-over waits for the third pose (0.26 s) and the
    # start costs 0.017-0.029 m
    max_odom_position_std: 0.1              # m, the larger of the x and y stds
    max_odom_velocity_std: 0.2              # m/s, the std of v_x
    # delay compensation: predict the error state over the odometry's age plus this known
    # actuation delay (one exact ZOH step of the model, steering held) before each step
    delay_compensation: true
    actuation_delay: 0.0                    # s
    diagnostics_every: 5                    # ticks between diagnostics / predicted path
