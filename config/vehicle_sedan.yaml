# E-Class sedan of the paper's Table 1 (Meng et al.), used in the simulation study (Section 4).
# SI units. Errata of the printed table: the yaw inertia is 4175 kg m^2 (the table prints N m^2);
# the cornering stiffnesses are per tire (the model uses 2 C per axle, eq. 2).
name: sedan
mass: 1903.0                        # kg
yaw_inertia: 4175.0                 # kg m^2
cg_to_front_axle: 1.232             # m, l_f
cg_to_rear_axle: 1.468              # m, l_r (wheelbase 2.700 m)
cornering_stiffness_front: 58228.0  # N/rad, one front tire
cornering_stiffness_rear: 49223.0   # N/rad, one rear tire
track_width_front: 1.600            # m ("wheelbase of front axle" in Table 1)
track_width_rear: 1.600             # m
cg_height: 0.460                    # m
# Not in the paper: typical passenger-car steering (front wheel angle, not hand wheel).
max_steer_angle: 0.5236             # rad (30 deg)
max_steer_rate: 0.6                 # rad/s (about 34 deg/s at the wheels, ~540 deg/s at the hand wheel for 16:1)
# Steering actuator and speed-dependent steering bounds: estimates, not in the paper (replace
# them by values measured on the vehicle). A sedan's electric power steering follows an angle
# command with a lag of some 50 ms (the simulation study's actuator, `vmpc_ros.sim.actuators`)
# and no dead time when the controller talks to it directly; a drive-by-wire gateway adds
# 20-100 ms (set steer_dead_time then). The lateral bound is the tires' limit (mu ~ 0.9 on dry
# asphalt: 9 m/s^2): at 100 km/h it bounds the wheel angle to (L / v^2 + K_us) 9 = 0.032 rad,
# where the single-track model's linear range ends; the jerk bound keeps the steering rate to
# 50 m/s^3 of lateral jerk (0.18 rad/s at 100 km/h; the full 0.6 rad/s below 50 km/h).
steer_time_constant: 0.05           # s, first-order lag of the steering actuator
steer_dead_time: 0.0                # s, command to actuator
max_lateral_accel: 9.0              # m/s^2, tires' limit: speed-dependent steering angle bound
max_lateral_jerk: 50.0              # m/s^3: speed-dependent steering rate bound
