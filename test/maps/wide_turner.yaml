# A vehicle that cannot steer much: the chassis of vehicle_chassis.yaml with a 0.1 rad steering
# limit, minimum turning radius 1.6 / tan(0.1) = 15.9 m (test_eval_maps.py).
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
name: wide_turner
mass: 450.0                         # kg
yaw_inertia: 271.0                  # kg m^2
cg_to_front_axle: 0.80              # m
cg_to_rear_axle: 0.80               # m
cornering_stiffness_front: 11000.0  # N/rad, one front tire
cornering_stiffness_rear: 11000.0   # N/rad, one rear tire
track_width_front: 1.10             # m
track_width_rear: 1.10              # m
cg_height: 0.35                     # m
max_steer_angle: 0.1                # rad: L / tan(0.1) = 15.9 m minimum turning radius
max_steer_rate: 0.8                 # rad/s
