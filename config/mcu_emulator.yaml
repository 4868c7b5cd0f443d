# mcu_emulator node: a stand-in MCU on the CAN bus (ros2 run vmpc_ros mcu_emulator
# --ros-args --params-file <this file>). README "CAN bridge".
/**:
  ros__parameters:
    interface: socketcan
    channel: can0                     # vcan0 in the tests
    dbc_file: mcu_chassis.dbc
    feedback_period: 0.0              # s, 0 = DBC GenMsgCycleTime (20 ms)
    vehicle_file: vehicle_chassis.yaml  # servo angle and rate limits
    steer_time_constant: 0.05         # s, servo lag
    steer_dead_time: 0.0              # s, from a steering target to the servo
    max_accel: 1.5                    # m/s^2
    stop_decel: 3.0                   # m/s^2
    coast_decel: 0.5                  # m/s^2, drive disabled
    command_timeout: 0.1              # s: no good command -> the MCU stops by itself
    plant: internal                   # internal or chassis_sim (actuator_command / ground_truth)
    faults: ""                        # fault bits to report, comma-separated (tests)
    mute: false                       # no feedback (tests)
