"""Variable-step MPC path-tracking controller (VMPC) for ROS 2.

Sub-packages: `core` (model, discretization, prediction, QP, controller, path geometry,
parameters), `loop` (the controller node's tick without ROS), `sim` (plants, actuators, sensors,
roads, closed loop, metrics), `estimation` (the pose + IMU filter), `evaluation` (run matrix,
report, figures), `can` (the CAN side: frame codec, safety rules, MCU model), `bags` (rosbag2
reading, writing, analysis, re-run), `identification` (actuator lag and dead time from a
recorded drive), `maps` (map roads: lanelet2 / CommonRoad routes, polyline conditioning, speed
profile), `ros` (message conventions and node helpers; imports rclpy), `nodes` (the ROS 2
nodes), `tools` (command-line programs).
"""

import os

# The controller's matrices are tiny (5x5 .. 400x11): BLAS threads only cost here, and when the
# other cores are busy OpenBLAS's spinning threads slowed a tick's matrix exponential 6x on a
# 2-core machine. One thread, unless the user chose otherwise; this must run before numpy loads
# (every entry point imports this package first).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
del _var

__version__ = "0.1.0"
