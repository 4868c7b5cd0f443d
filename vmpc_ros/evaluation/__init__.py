"""Closed-loop evaluation of the controllers: run matrix, report table, figures (no rclpy)."""
