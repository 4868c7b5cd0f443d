"""ament_python package definition for vmpc_ros (same shape as ros2/demos demo_nodes_py)."""
import glob
import os

from setuptools import find_packages, setup

package_name = 'vmpc_ros'

# Every executable of the package, one line each: `name = module:function`.
# colcon installs them to lib/vmpc_ros/ (for `ros2 run vmpc_ros <name>`, see
# setup.cfg); `pip install -e .` puts them in .venv/bin/. Add new nodes here.
CONSOLE_SCRIPTS = [
    'vmpc-demo = vmpc_ros.tools.demo:main',
    'vmpc-demo-reliability = vmpc_ros.tools.demo_reliability:main',
    'vmpc-bench = vmpc_ros.tools.bench:main',
    'vmpc-eval = vmpc_ros.tools.evaluate:main',
    'vmpc-bringup = vmpc_ros.tools.bringup:main',
    'vmpc-node-bench = vmpc_ros.tools.node_bench:main',
    'vmpc-record = vmpc_ros.tools.record:main',
    'vmpc-replay = vmpc_ros.tools.replay:main',
    'vmpc-analyze = vmpc_ros.tools.analyze:main',
    'vmpc-rerun = vmpc_ros.tools.rerun:main',
    'vmpc-can-bench = vmpc_ros.tools.can_bench:main',
    'vmpc-identify = vmpc_ros.tools.identify:main',
    'vmpc-excite = vmpc_ros.tools.excite:main',
    'vmpc-identify-bench = vmpc_ros.tools.identify_bench:main',
    'vmpc-path-bench = vmpc_ros.tools.path_bench:main',
    'vmpc-tune = vmpc_ros.tools.tune:main',
    # ROS 2 nodes (ros2 run vmpc_ros <name>)
    'localization_bridge = vmpc_ros.nodes.localization_bridge:main',
    'path_server = vmpc_ros.nodes.path_server:main',
    'vmpc_controller = vmpc_ros.nodes.vmpc_controller:main',
    'chassis_sim = vmpc_ros.nodes.chassis_sim:main',
    # python-can already installs a console script named `can_bridge` (its bus-to-bus bridge)
    # into the same bin/ directory of a venv: ours is vmpc_can_bridge (node name can_bridge).
    'vmpc_can_bridge = vmpc_ros.nodes.can_bridge:main',
    'mcu_emulator = vmpc_ros.nodes.mcu_emulator:main',
]

_here = os.path.dirname(os.path.abspath(__file__))


def _rel_glob(pattern):
    """Files matching pattern (relative to this file), as sorted relative paths."""
    return sorted(os.path.relpath(p, _here)
                  for p in glob.glob(os.path.join(_here, pattern)))


data_files = [
    ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
    ('share/' + package_name, ['package.xml']),
]
_config = _rel_glob('config/*.yaml') + _rel_glob('config/*.dbc')
if _config:  # config/ may be empty or absent
    data_files.append(('share/' + package_name + '/config', _config))
_launch = _rel_glob('launch/*.launch.py')
if _launch:
    data_files.append(('share/' + package_name + '/launch', _launch))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='vmpc_ros maintainers',
    maintainer_email='vmpc-ros@example.org',
    description='Variable-step MPC path-tracking controller (Meng et al.) for ROS 2',
    license='Apache-2.0',
    entry_points={
        'console_scripts': CONSOLE_SCRIPTS,
    },
)
