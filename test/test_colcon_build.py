"""The chassis-computer deployment path: colcon builds vmpc_ros as an ament_python package.

The package is copied into a temporary colcon workspace and built with the venv's
colcon (colcon-core + colcon-python-setup-py + colcon-ros from PyPI). The test then
checks what `ros2 run vmpc_ros <exe>` and `get_package_share_directory` rely on, starts one
installed executable from the install prefix, and runs the installed controller over DDS
(its path intake is a child process that must start from the installed script).
"""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PKG = 'vmpc_ros'
EXECUTABLES = ('vmpc-demo', 'vmpc-bench')

pytestmark = pytest.mark.timeout(240)

# Not part of the package source; skipped when copying the repository.
_IGNORE = shutil.ignore_patterns(
    '.git', '.venv', 'build', 'install', 'log', 'out', '__pycache__',
    '*.egg-info', '.pytest_cache')


def _venv_prefix():
    """The virtualenv that runs this test (where the PyPI ROS wheels live)."""
    return os.environ.get('VIRTUAL_ENV') or sys.prefix


def _colcon():
    exe = shutil.which('colcon', path=os.path.dirname(sys.executable))
    if exe is None:
        exe = shutil.which('colcon', path=os.path.join(_venv_prefix(), 'bin'))
    assert exe, 'colcon not found next to %s (make venv installs it)' % sys.executable
    return exe


def _env(tmp_path):
    env = dict(os.environ)
    prefix = _venv_prefix()
    # The venv's own ROS packages are found only with the venv on AMENT_PREFIX_PATH.
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        p for p in (prefix, env.get('AMENT_PREFIX_PATH')) if p)
    env['PATH'] = os.pathsep.join(
        p for p in (os.path.dirname(sys.executable), env.get('PATH')) if p)
    env['COLCON_HOME'] = str(tmp_path / 'colcon_home')  # no user defaults/mixins
    env['PYTHONDONTWRITEBYTECODE'] = '1'
    return env


@pytest.fixture(scope='module')
def built(tmp_path_factory):
    """colcon-build a copy of the package; return (workspace, install base, env).

    The workspace holds only this package, so no --packages-select (that option
    comes from colcon-package-selection, which the venv does not have).
    """
    tmp_path = tmp_path_factory.mktemp('colcon_ws')
    ws = tmp_path / 'ws'
    shutil.copytree(REPO, ws / 'src' / PKG, ignore=_IGNORE, symlinks=True)
    env = _env(tmp_path)
    install = ws / 'install'
    cmd = [
        _colcon(), '--log-base', str(ws / 'log'),
        'build',
        '--base-paths', str(ws / 'src'),
        '--build-base', str(ws / 'build'),
        '--install-base', str(install),
        '--event-handlers', 'console_direct+',
    ]
    proc = subprocess.run(cmd, cwd=ws, env=env, stdin=subprocess.DEVNULL,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          text=True, timeout=180)
    assert proc.returncode == 0, 'colcon build failed:\n' + proc.stdout
    return ws, install, env


def test_built_as_ament_python_package(built):
    _, install, _ = built
    marker = install / PKG / 'share' / 'ament_index' / 'resource_index' / 'packages' / PKG
    assert marker.is_file(), 'no ament index marker (setup.py data_files?)'
    share = install / PKG / 'share' / PKG
    assert (share / 'package.xml').is_file()
    # setup.py installs the marker in any case; only colcon-ros' ament_python build
    # adds this hook (AMENT_PREFIX_PATH), without which get_package_share_directory
    # and `ros2 run` cannot find the package.
    assert (share / 'hook' / 'ament_prefix_path.dsv').is_file(), (
        'colcon built vmpc_ros as a plain Python package, not ament_python '
        '(package.xml invalid? e.g. a maintainer e-mail catkin_pkg rejects)')


def test_config_files_installed(built):
    _, install, _ = built
    expected = {p.name for p in (REPO / 'config').glob('*.yaml')}
    share_config = install / PKG / 'share' / PKG / 'config'
    installed = {p.name for p in share_config.glob('*.yaml')}
    assert installed == expected


@pytest.mark.parametrize('exe', EXECUTABLES)
def test_executables_installed_for_ros2_run(built, exe):
    _, install, _ = built
    path = install / PKG / 'lib' / PKG / exe
    assert path.is_file(), '%s missing (setup.cfg script_dir/install_scripts?)' % path
    assert os.access(path, os.X_OK)


def _sourced(install, command):
    """Run `command` in sh after `. install/setup.sh`, from a cwd outside the source tree."""
    return ['sh', '-c', '. "$1/setup.sh" && shift && exec "$@"', 'sh',
            str(install)] + command


def test_installed_executable_runs_from_install_prefix(built, tmp_path):
    _, install, env = built
    outside = tmp_path / 'elsewhere'
    outside.mkdir()
    run = dict(cwd=outside, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
               stderr=subprocess.PIPE, text=True, timeout=60)

    exe = install / PKG / 'lib' / PKG / 'vmpc-bench'
    proc = subprocess.run(_sourced(install, [str(exe), '--help']), **run)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'usage' in proc.stdout.lower()

    probe = ('import vmpc_ros\n'
             'from ament_index_python.packages import get_package_share_directory\n'
             'print(vmpc_ros.__file__)\n'
             'print(get_package_share_directory("vmpc_ros"))\n')
    proc = subprocess.run(_sourced(install, [sys.executable, '-c', probe]), **run)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    module_file, share_dir = (Path(line).resolve()
                              for line in proc.stdout.strip().splitlines()[-2:])
    prefix = (install / PKG).resolve()
    assert prefix in module_file.parents, (
        'vmpc_ros imported from %s, not from the install prefix %s' % (module_file, prefix))
    assert REPO not in module_file.parents
    assert share_dir == prefix / 'share' / PKG


# `ros2 launch` (launch, launch_ros) has no PyPI wheel (neither imports in the venv): the
# installed launch file is executed with stand-ins for those two packages that record what it
# declares, and everything it names is checked against the install prefix; so is the wiring of
# can_bridge's lifecycle events (which action each event targets, which transition, which
# condition, in which order). That the real launch_ros runs them is for a real install.
_LAUNCH_PROBE = r'''
import json, runpy, sys, types

class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs

class LaunchConfiguration(_Recorded):
    pass

class ParameterValue(_Recorded):
    pass

def _module(name, **attrs):
    m = types.ModuleType(name)
    m.__dict__.update(attrs)
    sys.modules[name] = m
    return m

class Node(_Recorded):
    pass

class LifecycleNode(Node):
    pass

class DeclareLaunchArgument(_Recorded):
    pass

class LaunchDescription(_Recorded):
    pass

class EmitEvent(_Recorded):
    pass

class RegisterEventHandler(_Recorded):
    pass

class LogInfo(_Recorded):
    pass

class UnlessCondition(_Recorded):
    pass

class OnStateTransition(_Recorded):
    pass

class ChangeState(_Recorded):
    pass

class _Matcher(_Recorded):
    pass

_module('launch', LaunchDescription=LaunchDescription)
_module('launch.actions', DeclareLaunchArgument=DeclareLaunchArgument, EmitEvent=EmitEvent,
        RegisterEventHandler=RegisterEventHandler, LogInfo=LogInfo)
_module('launch.conditions', UnlessCondition=UnlessCondition)
_module('launch.events', matches_action=lambda action: _Matcher(action))
_module('launch.substitutions', LaunchConfiguration=LaunchConfiguration)
_module('launch_ros')
_module('launch_ros.actions', Node=Node, LifecycleNode=LifecycleNode)
_module('launch_ros.event_handlers', OnStateTransition=OnStateTransition)
_module('launch_ros.events')
_module('launch_ros.events.lifecycle', ChangeState=ChangeState)
_module('launch_ros.parameter_descriptions', ParameterValue=ParameterValue)

def _value(v):
    if isinstance(v, LaunchConfiguration):
        return {'launch_argument': v.args[0]}
    if isinstance(v, ParameterValue):
        return {'launch_argument': v.args[0].args[0], 'type': v.kwargs['value_type'].__name__}
    return v

def _condition(action):
    c = action.kwargs.get('condition')
    return None if c is None else {type(c).__name__: c.args[0].args[0]}

def _emit(action):
    event = action.kwargs['event']
    assert isinstance(event, ChangeState), event
    matcher = event.kwargs['lifecycle_node_matcher']
    return {'kind': 'emit', 'transition_id': event.kwargs['transition_id'],
            'target': matcher.args[0].kwargs['name'], 'condition': _condition(action)}

description = runpy.run_path(sys.argv[1])['generate_launch_description']()
out = {'arguments': {}, 'nodes': [], 'order': [], 'lifecycle': []}
for entity in description.args[0]:
    if isinstance(entity, Node):
        out['order'].append(entity.kwargs['name'])
    if isinstance(entity, EmitEvent):
        out['lifecycle'].append(_emit(entity))
        out['order'].append('emit')
    elif isinstance(entity, RegisterEventHandler):
        handler = entity.args[0]
        assert isinstance(handler, OnStateTransition), handler
        k = handler.kwargs
        out['lifecycle'].append({
            'kind': 'on_state_transition', 'target': k['target_lifecycle_node'].kwargs['name'],
            'start_state': k.get('start_state'), 'goal_state': k.get('goal_state'),
            'handle_once': k.get('handle_once', False), 'condition': _condition(entity),
            'emits': [_emit(e) for e in k['entities'] if isinstance(e, EmitEvent)]})
        out['order'].append('handler')
    elif isinstance(entity, DeclareLaunchArgument):
        out['arguments'][entity.args[0]] = entity.kwargs.get('default_value')
    elif isinstance(entity, Node):
        k = entity.kwargs
        files = [p for p in k.get('parameters', []) if isinstance(p, str)]
        overrides = {}
        for p in k.get('parameters', []):
            if isinstance(p, dict):
                overrides.update({name: _value(v) for name, v in p.items()})
        out['nodes'].append({'package': k['package'], 'executable': k['executable'],
                             'name': k.get('name'), 'files': files, 'overrides': overrides,
                             'lifecycle': isinstance(entity, LifecycleNode),
                             'namespace': k.get('namespace')})
print(json.dumps(out))
'''


def _declared_parameters(node_name):
    """The parameter names a node declares (its PARAMS table), None if it has no such table."""
    import importlib
    module = importlib.import_module(f'vmpc_ros.nodes.{node_name}')
    table = getattr(module, 'PARAMS', None)
    return None if table is None else {p.name for p in table}


def test_launch_file_names_only_what_the_install_has(built, tmp_path):
    import json

    import yaml
    _, install, env = built
    launch_file = install / PKG / 'share' / PKG / 'launch' / 'vmpc_chassis.launch.py'
    assert launch_file.is_file(), 'launch/ not installed (setup.py data_files)'
    outside = tmp_path / 'elsewhere'
    outside.mkdir()
    proc = subprocess.run(_sourced(install, [sys.executable, '-c', _LAUNCH_PROBE,
                                             str(launch_file)]),
                          cwd=outside, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    described = json.loads(proc.stdout.strip().splitlines()[-1])
    names = {n['name'] for n in described['nodes']}
    assert names == {'path_server', 'localization_bridge', 'vmpc_controller', 'can_bridge'}
    share = (install / PKG / 'share' / PKG).resolve()
    for node in described['nodes']:
        assert node['package'] == PKG
        exe = install / PKG / 'lib' / PKG / node['executable']
        assert exe.is_file() and os.access(exe, os.X_OK), f'{node["name"]}: no {exe}'
        assert node['files'], f'{node["name"]} gets no params file'
        for f in node['files']:
            path = Path(f).resolve()
            assert share in path.parents and path.is_file(), f'{node["name"]}: {f} not installed'
            doc = yaml.safe_load(path.read_text())
            key = next(iter(doc))
            assert key in ('/**', node['name']), f'{f}: top-level key {key!r}'
            assert 'ros__parameters' in doc[key], f'{f}: no ros__parameters'
        declared = _declared_parameters(node['name'])
        for name, value in node['overrides'].items():
            assert declared is None or name in declared, f'{node["name"]} has no parameter {name}'
            if isinstance(value, dict) and 'launch_argument' in value:
                assert value['launch_argument'] in described['arguments'], value
    assert float(described['arguments']['speed']) == pytest.approx(15.0 / 3.6)  # Section 5
    # the hardware driver is a managed node; launch_ros's LifecycleNode needs a namespace
    managed = {n['name']: n for n in described['nodes'] if n['lifecycle']}
    assert set(managed) == {'can_bridge'} and managed['can_bridge']['namespace'] == ''
    assert managed['can_bridge']['overrides']['autostart'] == {
        'launch_argument': 'can_bridge_autostart', 'type': 'bool'}
    # the launch file drives the bridge's lifecycle by default (launch/vmpc_chassis.launch.py's
    # docstring); can_bridge_autostart:=true skips its events and the bridge starts itself
    assert described['arguments']['can_bridge_autostart'] == 'false'
    from lifecycle_msgs.msg import Transition
    unless_autostart = {'UnlessCondition': 'can_bridge_autostart'}
    configure = {'kind': 'emit', 'transition_id': Transition.TRANSITION_CONFIGURE,
                 'target': 'can_bridge', 'condition': unless_autostart}
    activate = {'kind': 'emit', 'transition_id': Transition.TRANSITION_ACTIVATE,
                'target': 'can_bridge', 'condition': None}
    assert described['lifecycle'] == [
        {'kind': 'on_state_transition', 'target': 'can_bridge', 'start_state': 'configuring',
         'goal_state': 'inactive', 'handle_once': True, 'condition': unless_autostart,
         'emits': [activate]},
        configure]
    # the handler is registered before the bridge starts, the configure emitted after it
    order = described['order']
    assert order.index('handler') < order.index('can_bridge') < order.index('emit')


def test_installed_controller_takes_its_path_in_a_child_process(built, tmp_path):
    """The installed vmpc_controller (what `ros2 run vmpc_ros vmpc_controller` starts): its
    path intake, a child interpreter that imports vmpc_ros from where the installed script
    found it, starts and takes a path (the node's "new path" log line), and Ctrl-C (SIGINT)
    ends both with exit code 0."""
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import PointCloud2

    from ros_graph import new_domain_id, test_node, wait_for
    from vmpc_ros.ros import interfaces as ifc
    from vmpc_ros.sim.scenarios import built_in
    from vmpc_ros.tools.path_bench import _end
    _, install, env = built
    domain = new_domain_id()
    env = dict(env, ROS_DOMAIN_ID=str(domain))
    outside = tmp_path / 'elsewhere'
    outside.mkdir()
    exe = install / PKG / 'lib' / PKG / 'vmpc_controller'
    log = tmp_path / 'vmpc_controller.log'
    with log.open('w') as out:
        proc = subprocess.Popen(_sourced(install, [str(exe)]), cwd=outside, env=env,
                                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    try:
        with test_node(domain) as node:
            pub_path = node.create_publisher(PathMsg, ifc.TOPIC_PATH, ifc.QOS_LATCHED)
            pub_prof = node.create_publisher(PointCloud2, ifc.TOPIC_PATH_PROFILE,
                                             ifc.QOS_LATCHED)
            assert wait_for(lambda: pub_path.get_subscription_count() > 0, 60.0), \
                log.read_text()
            path = built_in('double_lane').path
            m, c = ifc.path_to_msgs(path, 5.0, node.get_clock().now().to_msg())
            pub_path.publish(m)
            pub_prof.publish(c)
            assert wait_for(lambda: f'new path: {len(path.x)} poses' in log.read_text(),
                            60.0), log.read_text()
    finally:
        _end(proc)       # SIGINT, as Ctrl-C
    assert proc.returncode == 0, log.read_text()
    assert 'Traceback' not in log.read_text(), log.read_text()
