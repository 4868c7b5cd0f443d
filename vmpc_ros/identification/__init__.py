"""System identification from recorded drives (pure, no rclpy): actuator lag and dead time."""
