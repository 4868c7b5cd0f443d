"""The vmpc_ros graph on the chassis computer (Section 5 platform), for `ros2 launch`.

    ros2 launch vmpc_ros vmpc_chassis.launch.py [road:=double_lane] [speed:=4.1667]
        [can_channel:=can0] [can_bridge_autostart:=true]

Starts, each with its params file from the package's share/vmpc_ros/config/:
- path_server           (path_server.yaml; `road`, `speed` from the launch arguments)
- localization_bridge   (localization_bridge.yaml): lidar_pose + imu -> odom
- vmpc_controller       (vmpc_controller_chassis.yaml: the platform's vehicle file and limits)
- can_bridge            (executable vmpc_can_bridge, can_bridge.yaml; `channel` from
                         `can_channel`): command -> CAN frames to the MCU, actuator_feedback back.
                         A lifecycle node (launch_ros LifecycleNode): with
                         `can_bridge_autostart:=true` (default) it configures and activates
                         itself; with false it waits unconfigured for a lifecycle manager or
                         `ros2 lifecycle set /can_bridge configure` / `activate`.

The lidar localizer (publishing `lidar_pose`) and the IMU driver (`imu`) are the vehicle's own
and not started here. Bring the CAN interface up first:
`sudo ip link set can0 up type can bitrate 500000`.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.parameter_descriptions import ParameterValue

from launch import LaunchDescription

PACKAGE = 'vmpc_ros'


def generate_launch_description():
    config = os.path.join(get_package_share_directory(PACKAGE), 'config')

    def params(name):
        return os.path.join(config, name)

    road = LaunchConfiguration('road')
    speed = ParameterValue(LaunchConfiguration('speed'), value_type=float)
    channel = LaunchConfiguration('can_channel')
    autostart = ParameterValue(LaunchConfiguration('can_bridge_autostart'), value_type=bool)
    return LaunchDescription([
        DeclareLaunchArgument(
            'road', default_value='double_lane',
            description='built-in road (double_lane, highway) or a CSV file (x, y[, kappa, v])'),
        DeclareLaunchArgument(
            'speed', default_value=str(15.0 / 3.6),
            description='reference speed in m/s (0: from the road); Section 5 drives 15 km/h'),
        DeclareLaunchArgument(
            'can_channel', default_value='can0', description='SocketCAN channel of the MCU'),
        DeclareLaunchArgument(
            'can_bridge_autostart', default_value='true',
            description='can_bridge configures and activates itself (false: a lifecycle '
                        'manager drives its transitions)'),
        Node(package=PACKAGE, executable='path_server', name='path_server', output='screen',
             parameters=[params('path_server.yaml'), {'road': road, 'speed': speed}]),
        Node(package=PACKAGE, executable='localization_bridge', name='localization_bridge',
             output='screen', parameters=[params('localization_bridge.yaml')]),
        Node(package=PACKAGE, executable='vmpc_controller', name='vmpc_controller',
             output='screen', parameters=[params('vmpc_controller_chassis.yaml')]),
        LifecycleNode(package=PACKAGE, executable='vmpc_can_bridge', name='can_bridge',
                      namespace='', output='screen',
                      parameters=[params('can_bridge.yaml'),
                                  {'channel': channel, 'vehicle_file': 'vehicle_chassis.yaml',
                                   'autostart': autostart}]),
    ])
