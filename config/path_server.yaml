# path_server (vmpc_ros.nodes.path_server): the reference path, latched on `path` and
# `path_profile`. SI units.
#   ros2 run vmpc_ros path_server --ros-args --params-file config/path_server.yaml
# Every parameter can be changed on the running node; a road that does not load is refused
# (the parameter set fails with the reason) and the last good path stays published.
/**:
  ros__parameters:
    road: double_lane           # double_lane (440 m, the paper's Section 4 at 15/50/70 km/h),
                                # highway (1680 m, 100/120 km/h), a CSV file path with a
                                # header row: x, y (m, map) [, kappa (1/m), v (m/s)], a lanelet2
                                # map (.osm) or a CommonRoad scenario (.xml)
    route: ""                   # map roads: lanelet ids in driving order, "1001,1002,1003";
    route_start: 0              # or a start and a goal lanelet id, routed by the map library
    route_goal: 0               # (0 = none)
    map_origin: ""              # lanelet2 maps: "lat,lon" (deg) of the map frame's origin;
                                # empty = the map's first node
    condition: true             # CSV and map roads: smooth them (continuous curvature from the
                                # smooth result, the CSV's kappa column ignored); false = use
                                # them as they stand. Built-in roads are never conditioned.
    tolerance: 0.10             # m, [0.001, 10], every input vertex within this of the road
    spacing: 0.5                # m, [0.05, 10], distance between the conditioned road's points
    speed: 0.0                  # m/s. 0 = from the road: the CSV column v, or the paper's first
                                # speed of a built-in road (double_lane 15 km/h, highway
                                # 100 km/h); a road without a speed is then refused. > 0 = this
                                # constant speed everywhere, even over a CSV's v column.
    speed_profile: constant     # constant (the speed above) or curvature: the speed above is
                                # the cap, slowed for the curvature and the limits below
    max_lateral_acceleration: 2.0  # m/s^2, [0.1, 20], v <= sqrt(a_lat / |kappa|)
    max_acceleration: 1.0       # m/s^2, [0.05, 20]
    max_deceleration: 1.5       # m/s^2, [0.05, 20], braking before a bend (looking ahead)
    vehicle_file: ""            # vehicle YAML (a name in config/ or a path; empty:
                                # vehicle_sedan.yaml): a road tighter than its minimum turning
                                # radius L / tan(max_steer_angle) is refused (sedan 4.68 m,
                                # chassis 3.31 m)
    max_abs_curvature: 1.0      # 1/m, largest |curvature| accepted (at most 1.0, the CSV
                                # reader's own bound)
    min_points: 3               # points, fewest accepted (at least 3, the CSV reader's minimum)
    frame_id: map               # header.frame_id of path and path_profile
    publish_period: 0.0         # s, republish the latched pair this often (same stamp);
                                # 0 = publish once per load (transient local keeps it)
    diagnostics_period: 1.0     # s, period of the diagnostics status (node clock)
