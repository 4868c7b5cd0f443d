"""The controller node's loop without ROS (never imports rclpy).

`command_loop.CommandLoop` is one tick of the node (watchdogs, tracking error, delay
compensation, the controller step, the speed command). The `vmpc_controller` node, the offline
re-run of a recorded drive (`vmpc_ros.bags.rerun`) and the in-process closed loop of the
evaluation all run this code, so that they compute the same commands from the same inputs.
`params_file.read_ros_parameters` reads a node's values from a ROS 2 params file (the offline
re-run and the in-process loop set up as the graph is).
"""
