# path_server (vmpc_ros.nodes.path_server): the reference path, latched on `path` and
# `path_profile`. SI units.
#   ros2 run vmpc_ros path_server --ros-args --params-file config/path_server.yaml
# Every parameter can be changed on the running node; a road that does not load is refused
# (the parameter set fails with the reason) and the last good path stays published.
/**:
  ros__parameters:
    road: double_lane           # double_lane (440 m, the paper's Section 4 at 15/50/70 km/h),
                                # highway (1680 m, 100/120 km/h), or a CSV file path with a
                                # header row: x, y (m, map) [, kappa (1/m), v (m/s)]
    speed: 0.0                  # m/s. 0 = from the road: the CSV column v, or the paper's first
                                # speed of a built-in road (double_lane 15 km/h, highway
                                # 100 km/h); a CSV without v is then refused. > 0 = this
                                # constant speed everywhere, even over a CSV's v column.
    max_abs_curvature: 1.0      # 1/m, largest |curvature| accepted (at most 1.0, the CSV
                                # reader's own bound)
    min_points: 3               # points, fewest accepted (at least 3, the CSV reader's minimum)
    frame_id: map               # header.frame_id of path and path_profile
    publish_period: 0.0         # s, republish the latched pair this often (same stamp);
                                # 0 = publish once per load (transient local keeps it)
    diagnostics_period: 1.0     # s, period of the diagnostics status (node clock)
