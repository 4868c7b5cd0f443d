"""Controller tuning studies (pure: no rclpy)."""
