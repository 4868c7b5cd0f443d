"""Simulation: vehicle plants, built-in roads, closed-loop runs and tracking metrics (no rclpy)."""
