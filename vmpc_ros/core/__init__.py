"""Pure-Python core of vmpc_ros: path geometry, vehicle model, MPC (never imports rclpy)."""
