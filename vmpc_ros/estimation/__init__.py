"""State estimation (pure: numpy only, no rclpy): the pose + IMU filter of localization_bridge."""
