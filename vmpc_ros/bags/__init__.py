"""Record and replay of the graph's topics as rosbag2 bags (rosbag2 version 9, mcap or sqlite3).

Pure modules (never import rclpy): `reader` (BagReader, with recovery of bags whose recorder was
killed), `topics` (the default topic list), `recorder` (BagWriter: rosbags' writer plus periodic
flushes so that a killed recorder loses at most one flush interval). The rclpy parts live in
vmpc_ros/tools/record.py and vmpc_ros/tools/replay.py.
"""
