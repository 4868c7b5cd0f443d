"""The vmpc_ros graph on the chassis computer (Section 5 platform), for `ros2 launch`.

    ros2 launch vmpc_ros vmpc_chassis.launch.py [road:=double_lane] [speed:=4.1667]
        [can_channel:=can0] [can_bridge_autostart:=false]

Starts, each with its params file from the package's share/vmpc_ros/config/:
- path_server           (path_server.yaml; `road`, `speed` from the launch arguments)
- localization_bridge   (localization_bridge.yaml): lidar_pose + imu -> odom
- vmpc_controller       (vmpc_controller_chassis.yaml: the platform's vehicle file and limits)
- can_bridge            (executable vmpc_can_bridge, can_bridge.yaml; `channel` from
                         `can_channel`): command -> CAN frames to the MCU, actuator_feedback back.
                         A lifecycle node (launch_ros LifecycleNode, below).

can_bridge's lifecycle, `can_bridge_autostart:=false` (default): this launch file drives it with
launch_ros's lifecycle events. The bridge starts with `autostart: false`; a ChangeState event
(configure) is emitted at start (launch_ros waits for the bridge's ~/change_state service), and
an OnStateTransition handler (configuring -> inactive, once) emits the activate. A configure the
bridge refuses (a file, a bus that is down) leaves it unconfigured, with launch_ros's "Failed to
make transition" line and the bridge's reason; `ros2 lifecycle set /can_bridge configure` then
`activate` once mended. After that first bring-up the transitions are the operator's (`ros2
lifecycle set /can_bridge deactivate` stays deactivated). `can_bridge_autostart:=true`: the
bridge configures and activates itself (a bus that is down retried with backoff) and the events
are skipped. launch_ros 0.26.7 and later also offer `LifecycleNode(autostart=True)`; the events
here work on every Jazzy release.

Shutdown (Ctrl-C): launch has no lifecycle step on shutdown. Its processes get SIGINT at once
(a terminal's Ctrl-C reaches them directly too), and a ChangeState emitted while launch shuts
down is abandoned by launch_ros (its service call gives up once the launch context is shutting
down), so this file requests no deactivate then: it would race the signal. The bridge's SIGINT
is its shutdown transition: from active it sends the same two stop frames a deactivate sends,
then closes the bus. For a deactivate first, run `ros2 lifecycle set /can_bridge deactivate`
before Ctrl-C (vmpc-bringup does that itself).

The lidar localizer (publishing `lidar_pose`) and the IMU driver (`imu`) are the vehicle's own
and not started here. Bring the CAN interface up first:
`sudo ip link set can0 up type can bitrate 500000`.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, RegisterEventHandler
from launch.conditions import UnlessCondition
from launch.events import matches_action
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from launch_ros.parameter_descriptions import ParameterValue
from lifecycle_msgs.msg import Transition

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
    bridge = LifecycleNode(package=PACKAGE, executable='vmpc_can_bridge', name='can_bridge',
                           namespace='', output='screen',
                           parameters=[params('can_bridge.yaml'),
                                       {'channel': channel, 'vehicle_file': 'vehicle_chassis.yaml',
                                        'autostart': autostart}])
    managed = UnlessCondition(LaunchConfiguration('can_bridge_autostart'))

    def change_state(transition_id, **kwargs):
        return EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(bridge),
                                           transition_id=transition_id), **kwargs)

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
            'can_bridge_autostart', default_value='false',
            description='true: can_bridge configures and activates itself; false: this launch '
                        'file drives its configure and activate (lifecycle events)'),
        Node(package=PACKAGE, executable='path_server', name='path_server', output='screen',
             parameters=[params('path_server.yaml'), {'road': road, 'speed': speed}]),
        Node(package=PACKAGE, executable='localization_bridge', name='localization_bridge',
             output='screen', parameters=[params('localization_bridge.yaml')]),
        Node(package=PACKAGE, executable='vmpc_controller', name='vmpc_controller',
             output='screen', parameters=[params('vmpc_controller_chassis.yaml')]),
        # configured -> activate (registered before the bridge starts: no event is missed)
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=bridge, start_state='configuring', goal_state='inactive',
            handle_once=True,
            entities=[LogInfo(msg='can_bridge configured: activating'),
                      change_state(Transition.TRANSITION_ACTIVATE)]), condition=managed),
        bridge,
        change_state(Transition.TRANSITION_CONFIGURE, condition=managed),
    ])
