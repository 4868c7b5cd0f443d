# can_bridge node (ros2 run vmpc_ros vmpc_can_bridge --ros-args --params-file <this file>).
# All parameters are read at start-up (the lifecycle's configure). Units in the comments; SI otherwise. README "CAN bridge".
/**:
  ros__parameters:
    interface: socketcan              # python-can interface
    channel: can0                     # vcan0 in the tests
    dbc_file: mcu_chassis.dbc         # the MCU protocol (config/ name or a path)
    command_message: VMPC_COMMAND     # DBC message names by role
    heartbeat_message: VMPC_HEARTBEAT
    feedback_message: MCU_FEEDBACK
    vehicle_file: vehicle_chassis.yaml  # max_steer_angle, max_steer_rate bound the steering
    max_speed: 5.0                    # m/s: speed target bound (Section 5 platform, 15 km/h tests)
    command_period: 0.0               # s, 0 = DBC GenMsgCycleTime (20 ms)
    heartbeat_period: 0.0             # s, 0 = DBC GenMsgCycleTime (100 ms)
    send_on_command: true             # a fresh command goes out at once
    command_timeout: 0.2              # s: older command -> stop request (speed 0, steering held)
    feedback_timeout: 0.1             # s: silent MCU -> drive disabled, ERROR
    reconnect_backoff_initial: 0.1    # s
    reconnect_backoff_max: 2.0        # s
    diagnostics_period: 0.5           # s (steady time)
    thread_priority: 50               # SCHED_FIFO priority of the node's threads (1..99; 0: the
                                      # normal policy; README Deployment: rtprio)
    autostart: true                   # lifecycle: configure + activate at start-up (false: a
                                      # lifecycle manager or `ros2 lifecycle set` drives it)
