# vmpc_controller on the Section 5 drive-by-wire platform (2340 x 1320 mm, 15 km/h tests).
# Vehicle data are estimates (config/vehicle_chassis.yaml); the steering limits are the
# platform's (0.45 rad, 0.8 rad/s). The rest as config/vmpc_controller.yaml.
/**:
  ros__parameters:
    vehicle_file: vehicle_chassis.yaml
    controller_file: controller.yaml
    schedule: vmpc_nc16
    # QP solver: osqp (ADMM) or daqp (dual active-set on the dense QP: the QP's solve 3-6x
    # faster in make bench, the same solutions within OSQP's tolerance; README "QP
    # solvers"); "" = the controller file's solver.qp_solver (osqp)
    qp_solver: ""
    weight_steer_increment: 5000.0          # 1/rad^2, as config/vmpc_controller.yaml
    steer_angle_limit: 0.45                 # rad
    steer_rate_limit: 0.8                   # rad/s
    max_lateral_accel: 2.0                  # m/s^2: a light platform on small tires
    max_accel: 1.0                          # m/s^2
    max_decel: 2.0                          # m/s^2
    odom_timeout: 0.25                      # s: lidar localization at 10 Hz through the bridge
    max_lateral_error: 1.0                  # m
    max_heading_error: 0.6                  # rad
