"""The ROS 2 nodes (thin adapters around vmpc_ros.core / vmpc_ros.sim): one module each."""
