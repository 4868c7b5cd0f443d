"""Variable-step MPC path-tracking controller (VMPC) for ROS 2."""
