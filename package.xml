<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>vmpc_ros</name>
  <version>0.1.0</version>
  <description>
    Variable-step model predictive path-tracking controller (VMPC) for ROS 2 Jazzy,
    after Meng et al.: a linear time-varying MPC whose prediction horizon uses
    non-uniform (variable) step lengths, solved as a sparse QP with OSQP.
  </description>
  <!-- catkin_pkg validates this address; an invalid one makes colcon silently
       build a plain Python package (no ament index entry). -->
  <maintainer email="vmpc-ros@example.org">vmpc_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- No buildtool_depend: like ros2/demos demo_nodes_py and the ament_python
       template of `ros2 pkg create`, the build type is declared in export only
       (ament_python is not a rosdep key). -->

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <!-- parameter descriptors (ros/parameters.py), /rosout logs (ros/lifecycle_client.py) -->
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- launch/vmpc_chassis.launch.py: `ros2 launch` and the Node action -->
  <exec_depend>ros2launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <!-- rosdep keys from ros/rosdistro rosdep/python.yaml -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- cantools: a pip key in rosdistro rosdep/python.yaml (python3-cantools-pip -> pip
       cantools; Ubuntu 24.04 has no python3-cantools package). crccheck comes with it. -->
  <exec_depend>python3-cantools-pip</exec_depend>
  <!-- lanelet2 maps (vmpc_ros/maps): the ROS package lanelet2_python, released into Jazzy
       (ros/rosdistro jazzy/distribution.yaml, repository lanelet2, 1.2.1; apt
       ros-jazzy-lanelet2-python); it provides the same `lanelet2` module as the PyPI wheel
       pinned in requirements.txt (1.2.3). commonroad-io has no rosdep key: pip, see README.md
       "Deployment on the chassis computer". -->
  <exec_depend>lanelet2_python</exec_depend>
  <!-- osqp (PyPI "osqp"), daqp (PyPI "daqp", the optional qp_solver daqp), commonroad-vehicle-models (PyPI, pulls omegaconf) and
       rosbags (PyPI; Ubuntu 24.04 has no python3-rosbags) have no rosdep key in
       rosdistro (neither python3-<name> nor a -pip key), so they cannot be listed
       here without breaking `rosdep install`. Install them with pip; see README.md
       "Deployment on the chassis computer". -->
  <!-- dask, distributed (the scheduler option of vmpc-eval and vmpc-tune) and optuna (vmpc-tune) have no
       rosdep key in rosdistro rosdep/python.yaml (no python3-dask, python3-distributed,
       python3-optuna nor -pip keys), and the nodes do not use them: install them with pip on
       the machines that evaluate or tune (README.md "Deployment on the chassis computer"). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
