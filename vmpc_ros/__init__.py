"""Variable-step MPC path-tracking controller (VMPC) for ROS 2.

Sub-packages, pure (they never import rclpy):
- `core`: model, discretization, schedule, prediction, QP (and its OSQP engine adapter),
  controller and its statuses, path geometry, parameters;
- `loop`: the controller node's tick without ROS;
- `sim`: plants, actuators, sensors, roads, scenarios, closed loops, metrics;
- `estimation`: the pose + IMU filter and the localization around it;
- `evaluation`: the run matrix, report and figures, local or Dask-cluster runs;
- `tuning`: the cost-weight tuning study (Optuna) and its report;
- `can`: the CAN side (frame codec, safety rules, received-frame bookkeeping, bus link, MCU
  model);
- `bags`: rosbag2 reading, writing, decoding, analysis, offline re-run;
- `identification`: actuator lag and dead time from a recorded drive;
- `maps`: map roads (lanelet2 / CommonRoad routes, polyline conditioning, speed profile).
With rclpy: `ros` (QoS, message builders, parameters, main(), the path intake), `nodes` (the
ROS 2 nodes), `tools` (command-line programs). Modules: `conventions` (the graph's topic names,
frames, joints, message layouts, stamps and yaw; pure), `errors` (VmpcError, the base of the
package's exceptions).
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
