"""Map roads without ROS: conditioning of sparse polylines, the curvature speed profile, routes
through lanelet2 OSM maps and CommonRoad scenarios, and the road loader path_server and
vmpc-eval share (`reference.load_reference`)."""
