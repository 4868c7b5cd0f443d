# chassis_sim (vmpc_ros.nodes.chassis_sim): the simulated vehicle. SI units.
#   ros2 run vmpc_ros chassis_sim --ros-args --params-file config/chassis_sim.yaml
# Every parameter except real_time_factor and max_catchup_steps is read-only after start-up.
/**:
  ros__parameters:
    # -- vehicle ---------------------------------------------------------------------------
    plant: st                   # st = CommonRoad single-track (any speed >= 0),
                                # mb = CommonRoad multi-body (needs >= 0.5 m/s: no standstill)
    # The E-Class sedan of the paper's Table 1 (Section 4). For the drive-by-wire platform of
    # Section 5 (15 km/h test) use `vehicle_file: vehicle_chassis.yaml` and
    # `initial_speed: 4.1667`. A path (absolute, or from the working directory if the file is
    # there), else a name in the package's config/ directory (share/vmpc_ros/config when
    # installed); every node's *_file parameter is looked up this way.
    vehicle_file: vehicle_sedan.yaml
    mu: 1.0                     # 1, tire-road friction coefficient
    # -- actuators (vmpc_ros.sim.actuators) -------------------------------------------------
    steer_time_constant: 0.05   # s, first-order lag of the steering servo
    steer_dead_time: 0.0        # s, pure delay before a steering command reaches the servo
    speed_gain: 1.0             # 1/s, speed loop a = speed_gain (v_command - v)
    max_accel: 3.0              # m/s^2, acceleration limit of the speed loop
    max_decel: 6.0              # m/s^2, deceleration limit of the speed loop
    # -- initial state (the start of the built-in roads: origin, heading +x) ----------------
    initial_x: 0.0              # m, centre of mass in map
    initial_y: 0.0              # m
    initial_yaw: 0.0            # rad, REP-103 (counter-clockwise from +x)
    initial_speed: 4.1667       # m/s (15 km/h); also the speed command until the first
                                # `command` arrives (steering is held at 0 rad until then)
    # -- time -------------------------------------------------------------------------------
    sim_step: 0.01              # s of simulated time per plant step (the plant sub-steps
                                # internally: 2 ms st, <= 1 ms mb)
    publish_clock: false        # true: publish /clock and stamp with simulated time from 0
                                # (run the other nodes with use_sim_time:=true); false: run at
                                # wall-clock rate, stamps = node clock at start + sim time
    real_time_factor: 1.0       # 1, simulated s per wall s (publish_clock: true only; on the
                                # command line write a float, -p real_time_factor:=5.0: rclpy
                                # refuses the integer 5 for a double parameter);
                                # measured here (2 cores, 10 m/s): st keeps 20x (25x at
                                # most), mb 5x (6x at most); beyond that steps are dropped
    max_catchup_steps: 10       # steps, most steps one timer callback runs to catch up after
                                # a late wake-up; a larger backlog is dropped (WARN diagnostic)
    # lockstep (needs publish_clock: true): at each multiple of control_period the simulation
    # waits for the command stamped with that time before it advances; the run then depends
    # only on its inputs, not on the host's load; real_time_factor is an upper bound
    # (100 = as fast as the graph answers). vmpc-bringup and vmpc-demo use it by default.
    lockstep: false
    control_period: 0.02        # s, the controller's period (a whole number of sim_step)
    step_timeout: 10.0          # s of wall time: a control period whose command does not
                                # come advances with the last command held (counted, WARN);
                                # 2 s was hit here by nodes stalled at a load average of 30
    start_gate: false           # free-running: wait for the graph before starting (lockstep
                                # always waits: /clock, imu, lidar_pose subscribed, command
                                # published, then the first command, re-sending t_0)
    start_timeout: 60.0         # s of wall time the start gate waits, then starts anyway
    start_ground_truth_subscribers: 0   # the gate also waits for this many ground_truth
                                        # subscribers (recorders that must see all of the run)
    # -- command transport ------------------------------------------------------------------
    command_latency: 0.0        # s, modelled delay from a command's stamp to the actuators
                                # (CAN + MCU on a real chassis: 0.02-0.1 s); stamp-ordered:
                                # the command stamped t acts from the first step >= t + latency
    # -- outputs ----------------------------------------------------------------------------
    ground_truth_rate: 100.0    # Hz, nav_msgs/Odometry on ground_truth
    diagnostics_period: 1.0     # s of simulated time
    # lidar localizer pose (geometry_msgs/PoseWithCovarianceStamped on lidar_pose, map).
    # The paper gives no sensor figures: these are typical of a 3D-lidar localizer.
    lidar_rate: 10.0            # Hz
    lidar_sigma_xy: 0.02        # m, standard deviation of the x and of the y noise
    lidar_sigma_yaw: 0.005      # rad (0.29 deg), standard deviation of the yaw noise
    lidar_latency: 0.05         # s, measurement time (= stamp) to publication
    # IMU (sensor_msgs/Imu on imu, base_link); a calibrated automotive MEMS gyro
    imu_rate: 100.0             # Hz
    imu_gyro_bias: 0.001        # rad/s (0.057 deg/s), constant yaw-rate bias
    imu_gyro_sigma: 0.005       # rad/s, white noise on the yaw rate
    imu_accel_sigma: 0.05       # m/s^2, white noise on a_x and a_y
    seed: 0                     # seed of the sensor noise (same seed, same noise sequence)
