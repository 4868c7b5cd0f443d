# Drive-by-wire chassis platform of the paper's Section 5: 2340 mm long, 1320 mm wide, 710 mm
# high, 15 km/h test speed. The paper gives only the outer dimensions; everything else here is
# an estimate for a platform of that size, to be replaced by measured values:
# - mass 450 kg: steel frame, battery pack and two motors of a ~2.3 m low-speed platform;
# - wheelbase 1.60 m and track 1.10 m: wheels near the corners of a 2.34 x 1.32 m body;
# - centre of mass at mid-wheelbase and 0.35 m high (battery low in the frame);
# - yaw inertia from a uniform box: m (L^2 + W^2) / 12 = 450 (2.34^2 + 1.32^2) / 12 = 271 kg m^2;
# - cornering stiffness per tire ~10 x its vertical load (a normalised stiffness of 10 /rad,
#   typical of small pneumatic tires): 10 x 450 x 9.81 / 4 = 11000 N/rad;
# - steering: +-0.45 rad front wheel angle at 0.8 rad/s (a steering motor through the MCU).
name: chassis
mass: 450.0                         # kg
yaw_inertia: 271.0                  # kg m^2
cg_to_front_axle: 0.80              # m
cg_to_rear_axle: 0.80               # m
cornering_stiffness_front: 11000.0  # N/rad, one front tire
cornering_stiffness_rear: 11000.0   # N/rad, one rear tire
track_width_front: 1.10             # m
track_width_rear: 1.10              # m
cg_height: 0.35                     # m
max_steer_angle: 0.45               # rad
max_steer_rate: 0.8                 # rad/s
# Steering actuator and speed-dependent steering bounds, estimates for a steering motor behind
# the MCU (replace by values measured with a step command on the chassis): a lag of 0.1 s
# (servo towards the target angle; the MCU emulator models 0.05 s) and 0.02 s of dead time
# (one 50 Hz CAN frame period from the bridge to the MCU). Lateral limit 6 m/s^2 (small
# pneumatic tires, mu ~ 0.6; the rollover threshold track / (2 h) g = 15 m/s^2 is higher); at
# the 15 km/h test speed neither bound binds (the angle bound is the full 0.45 rad up to
# 16.6 km/h, 0.26 rad at 22 km/h).
steer_time_constant: 0.1            # s
steer_dead_time: 0.02               # s
max_lateral_accel: 6.0              # m/s^2
max_lateral_jerk: 30.0              # m/s^3
