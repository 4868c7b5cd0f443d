# localization_bridge (vmpc_ros.nodes.localization_bridge): lidar pose + IMU -> odom, an EKF over
# [x, y, yaw, v_x, v_y, yaw_rate, gyro_bias] (equations: vmpc_ros/estimation/pose_imu_filter.py).
# SI units.
#   ros2 run vmpc_ros localization_bridge --ros-args --params-file config/localization_bridge.yaml
# odom_trigger, odom_rate, thread_priority, the frames and diagnostics_period are read-only; every
# other parameter can be changed on the running node (it applies to new inputs; an inconsistent set is rejected).
# The noise values are matched to the chassis_sim sensors (config/chassis_sim.yaml: gyro
# 0.005 rad/s and accelerometer 0.05 m/s^2 white noise per 100 Hz sample, lidar 0.02 m /
# 0.005 rad with its covariance in the message) with a factor of 2 of margin for a real vehicle.
/**:
  ros__parameters:
    # -- outputs (read-only) ----------------------------------------------------------------
    odom_trigger: timer             # timer: odom at odom_rate, withheld while the estimate is
                                    # unusable (the real vehicle); imu: one odom after every
                                    # IMU message, stamped with it, always, an unusable one
                                    # marked by its covariance (1e6 variances without an
                                    # estimate or when lost; the filter's v_x variance before
                                    # the speed converged): the lockstep simulation
    odom_rate: 50.0                 # Hz, nav_msgs/Odometry on odom (50..200), timer on the
                                    # node clock; stamp = the newest fused input's stamp
    map_frame: map                  # frame of the lidar poses (others are refused) and of odom
    base_frame: base_link           # child_frame_id of odom: the twist's frame (centre of mass)
    diagnostics_period: 1.0         # s, DiagnosticArray on diagnostics (0.05..60)
    thread_priority: 50             # SCHED_FIFO priority of the node's threads (1..99; 0: the
                                    # normal policy; README Deployment: rtprio)
    # -- history, gating --------------------------------------------------------------------
    history_window: 1.0             # s (0.1..10): a late or out-of-order input stamped within
                                    # this of the newest one is fused at its stamp by
                                    # re-propagation; older ones are dropped and counted.
                                    # Must exceed the lidar latency (50-100 ms).
    pose_gate_chi2: 16.27           # 1 (1..1000): Mahalanobis gate d^2 on the pose innovation,
                                    # chi-square with 3 DOF (16.27 = 99.9 %, 11.34 = 99 %)
    reinit_after_rejections: 5      # poses (1..100): this many gate rejections in a row
                                    # re-initialize the filter to the last of them (a real
                                    # relocalization is accepted after 0.5 s at 10 Hz);
                                    # 1 = every pose that fails the gate re-initializes
    # -- pose noise -------------------------------------------------------------------------
    use_pose_covariance: true       # take the (x, y, yaw) block of the message's covariance
                                    # when it is finite and positive definite; else (or when
                                    # false) the two stds below
    pose_position_std: 0.05         # m (1e-4..10), x and y
    pose_yaw_std: 0.01              # rad (1e-5..1)
    # -- IMU noise (densities: per-sample std = density / sqrt(sample interval)) ------------
    gyro_noise_density: 0.001       # rad/s/sqrt(Hz) (1e-6..1): 0.01 rad/s per 100 Hz sample
    gyro_bias_random_walk: 1.0e-4   # rad/s^2/sqrt(Hz) (0..0.1): drift of the yaw-rate bias
    accel_noise_density: 0.01       # m/s^2/sqrt(Hz) (1e-5..10): 0.1 m/s^2 per 100 Hz sample;
                                    # covers vibration, IMU lever arm and road tilt too
    yaw_acceleration_density: 0.5   # rad/s^2/sqrt(Hz) (1e-4..100): process noise of the yaw
                                    # rate state; smaller smooths the yaw rate but lags
    # -- initialization (at the first pose: v_x = v_y = yaw_rate = bias = 0) -----------------
    initial_velocity_std: 15.0      # m/s (0.01..100): lets the filter start on a moving vehicle
    initial_yaw_rate_std: 1.0       # rad/s (1e-3..10)
    initial_gyro_bias_std: 0.02     # rad/s (1e-5..1)
    # -- dropouts (the controller treats stale odom as a stop condition) ---------------------
    pose_warn_after: 0.5            # s (0.05..60) without a fused pose (filter time): WARN,
                                    # odom continues from IMU prediction, covariance growing
    pose_lost_after: 2.0            # s (0.1..600, > pose_warn_after): ERROR, odom stops; the
                                    # next valid pose re-initializes the filter
    imu_timeout: 0.2                # s (0.01..10) without an IMU message (node clock): ERROR,
                                    # odom stops
    min_imu_rate: 50.0              # Hz (0..10000): a lower IMU receive rate is a WARN
    max_velocity_std: 0.5           # m/s (0.01..100): odom withheld until the v_x std is below
                                    # (after a (re-)initialization v starts at 0)
