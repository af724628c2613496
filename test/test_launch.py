"""
The command lines ``ros2 launch rvcal_ros calibration.launch.py`` makes, run as processes.

launch and launch_ros are not installable from the package index. The launch file is read
with a stand-in of the few launch classes it uses (each records its arguments), and each
node's command line is built the way launch_ros's Node action builds it in Jazzy::

    EXE [arguments] --ros-args -r __node:=NAME -r __ns:=/NS
        --params-file FILE ...        # a file given as a path, or a dict written to a
                                      # temporary file under the node's full name
        -r FROM:=TO ...               # remappings

``-r __node:=`` renames every node of a process: the helper nodes (the recorder's JointState
stream, the calibrator's inputs) must keep names of their own, and the namespace, the
remaps and the parameters must still reach every node and topic.
"""
import os
import shutil
import sys
import time
import types
from importlib.util import module_from_spec, spec_from_file_location
from pathlib import Path

import pytest
import yaml

from ros_helpers import REPO, RosClient, node_log, ros_env, stop

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

LAUNCH_FILE = REPO / 'launch' / 'calibration.launch.py'
BIN = Path(sys.executable).parent            # console scripts (colcon: lib/rvcal_ros/)
NODE_KEYWORDS = {'executable', 'package', 'name', 'namespace', 'exec_name', 'parameters',
                 'remappings', 'ros_arguments', 'arguments', 'output', 'condition',
                 'emulate_tty', 'respawn', 'respawn_delay'}


# ----- a stand-in of the launch API the launch file uses -----------------------------------
class LaunchConfiguration:
    def __init__(self, name):
        self.name = name


class DeclareLaunchArgument:
    def __init__(self, name, default_value=None, description=''):
        self.name, self.default_value, self.description = name, default_value, description


class IfCondition:
    def __init__(self, predicate):
        self.predicate = predicate


class LaunchDescription:
    def __init__(self, entities):
        self.entities = list(entities)


class Node:
    def __init__(self, **kwargs):
        unknown = set(kwargs) - NODE_KEYWORDS
        assert not unknown, f'launch_ros Node takes no {unknown}'
        assert 'executable' in kwargs
        self.kwargs = kwargs


def load_launch_file(share: Path):
    """Return the launch file's LaunchDescription, read with the stand-in modules."""
    fake = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.ModuleType('launch.actions'),
        'launch.conditions': types.ModuleType('launch.conditions'),
        'launch.substitutions': types.ModuleType('launch.substitutions'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.ModuleType('launch_ros.actions'),
        'ament_index_python': types.ModuleType('ament_index_python'),
        'ament_index_python.packages': types.ModuleType('ament_index_python.packages'),
    }
    fake['launch'].LaunchDescription = LaunchDescription
    fake['launch.actions'].DeclareLaunchArgument = DeclareLaunchArgument
    fake['launch.conditions'].IfCondition = IfCondition
    fake['launch.substitutions'].LaunchConfiguration = LaunchConfiguration
    fake['launch_ros.actions'].Node = Node

    def share_directory(package):
        assert package == 'rvcal_ros'
        return str(share)
    fake['ament_index_python.packages'].get_package_share_directory = share_directory
    saved = {k: sys.modules.get(k) for k in fake}
    sys.modules.update(fake)
    try:
        spec = spec_from_file_location('calibration_launch', LAUNCH_FILE)
        module = module_from_spec(spec)
        spec.loader.exec_module(module)
        return module.generate_launch_description()
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


def _text(value, args: dict) -> str:
    """Perform the substitutions of a value (a string, a LaunchConfiguration, a list)."""
    if isinstance(value, LaunchConfiguration):
        return args[value.name]
    if isinstance(value, (list, tuple)):
        return ''.join(_text(v, args) for v in value)
    assert isinstance(value, str), value
    return value


def command_lines(description, overrides: dict, tmp: Path) -> dict:
    """Map node name -> the command line launch_ros runs (overrides: launch arguments)."""
    args = {e.name: e.default_value for e in description.entities
            if isinstance(e, DeclareLaunchArgument)}
    assert set(overrides) <= set(args), f'no launch argument {set(overrides) - set(args)}'
    args.update(overrides)
    out = {}
    for k, e in enumerate(description.entities):
        if not isinstance(e, Node):
            continue
        kw = e.kwargs
        cond = kw.get('condition')
        if cond is not None:
            value = _text(cond.predicate, args).lower()
            assert value in ('true', 'false', '1', '0'), value
            if value in ('false', '0'):
                continue
        cmd = [str(BIN / _text(kw['executable'], args))]
        cmd += [_text(a, args) for a in kw.get('arguments') or []]
        if kw.get('ros_arguments'):
            cmd += ['--ros-args'] + [_text(a, args) for a in kw['ros_arguments']]
        cmd += ['--ros-args']
        name = _text(kw['name'], args) if kw.get('name') is not None else None
        if name is not None:
            cmd += ['-r', f'__node:={name}']
        ns = _text(kw['namespace'], args) if kw.get('namespace') is not None else None
        if ns is not None:
            ns = '/' + ns.strip('/')
            cmd += ['-r', f'__ns:={ns}']
        for i, p in enumerate(kw.get('parameters') or []):
            if isinstance(p, dict):
                # written under the node's full name when name and namespace are given
                key = f'{ns.rstrip("/")}/{name}' if name and ns is not None else '/**'
                path = tmp / f'launch_params_{k}_{i}.yaml'
                path.write_text(yaml.safe_dump(
                    {key: {'ros__parameters': {_text(n, args): _text(v, args)
                                               for n, v in p.items()}}}))
                cmd += ['--params-file', str(path)]
            else:
                cmd += ['--params-file', _text(p, args)]
        for src, dst in kw.get('remappings') or []:
            cmd += ['-r', f'{_text(src, args)}:={_text(dst, args)}']
        out[name or kw['executable']] = cmd
    return out


def start(cmd: list, tmp: Path, label: str):
    import subprocess
    log = open(tmp / f'{label}.log', 'ab')
    proc = subprocess.Popen(cmd, cwd=str(tmp), env=ros_env(tmp), stdout=log,
                            stderr=subprocess.STDOUT)
    log.close()
    proc.log_path = tmp / f'{label}.log'
    return proc


def graph_nodes(c: RosClient) -> list:
    """Return the full names of the nodes on the graph (duplicates kept), without ours."""
    return sorted(f'{ns.rstrip("/")}/{n}' for n, ns in c.node.get_node_names_and_namespaces()
                  if n != c.node.get_name())


def parameter(c: RosClient, node: str, name: str, timeout: float = 15.0):
    from rclpy.parameter import parameter_value_to_python
    from rclpy.parameter_client import AsyncParameterClient
    client = AsyncParameterClient(c.node, node)
    assert c.spin_until(lambda: client.services_are_ready(), timeout), f'{node}: no params'
    future = client.get_parameters([name])
    assert c.spin_until(future.done, timeout), f'{node}: no answer for {name}'
    return parameter_value_to_python(future.result().values[0])


def status_poses(msgs: list) -> int:
    for m in reversed(msgs):
        for s in m.status:
            kv = {v.key: v.value for v in s.values}
            if 'poses' in kv and 'min_poses' in kv:
                return int(kv['poses'])
    return -1


def topics_of(c, node: str, ns: str, publishers: bool = False) -> set:
    """Return the topics a node subscribes (or publishes), as the graph shows them now."""
    get = (c.node.get_publisher_names_and_types_by_node if publishers else
           c.node.get_subscriber_names_and_types_by_node)
    return {name for name, _ in get(node, ns)}


def test_the_launch_files_command_lines_give_every_node_its_own_name(tmp_path):
    """Recorder, calibrator and sim arm as launch_ros starts them: names, params, remaps."""
    from diagnostic_msgs.msg import DiagnosticArray
    share = tmp_path / 'share'
    shutil.copytree(REPO / 'config', share / 'config')
    # a value that differs from the default: proves the package's params file is read
    rec = share / 'config' / 'recorder.yaml'
    rec.write_text(rec.read_text().replace('still_tolerance_deg: 0.1 ',
                                           'still_tolerance_deg: 0.25'))
    assert 'still_tolerance_deg: 0.25' in rec.read_text()
    logs = tmp_path / 'logs'
    lines = command_lines(load_launch_file(share),
                          {'sim': 'true', 'log_dir': str(logs),
                           'joint_states': '/arm/joint_states'}, tmp_path)
    assert set(lines) == {'sim_arm', 'recorder', 'calibrator'}
    assert lines['recorder'][1:6] == ['--ros-args', '-r', '__node:=recorder', '-r',
                                      '__ns:=/rvcal']
    procs = [start(cmd, tmp_path, name) for name, cmd in lines.items()]
    expected = ['/rvcal/calibrator', '/rvcal/calibrator_inputs', '/rvcal/recorder',
                '/rvcal/recorder_stream', '/rvcal/sim_arm']
    try:
        with RosClient() as c:
            status = c.collect(DiagnosticArray, '/rvcal/status', 10)
            assert c.spin_until(lambda: graph_nodes(c) == expected, 60.0), \
                f'{graph_nodes(c)}\n' + '\n'.join(node_log(p)[-1500:] for p in procs)
            # the remap reached the helper (recorder) and the sim arm; nothing else listens.
            # A node's topics can be discovered after the node itself: wait for them.
            assert c.spin_until(lambda: '/arm/joint_states' in topics_of(
                c, 'recorder_stream', '/rvcal'), 20.0)
            assert '/joint_states' not in topics_of(c, 'recorder_stream', '/rvcal')
            assert '/arm/joint_states' not in dict(
                c.node.get_subscriber_names_and_types_by_node('recorder', '/rvcal'))
            assert c.spin_until(lambda: '/arm/joint_states' in topics_of(
                c, 'sim_arm', '/rvcal', publishers=True), 20.0)
            assert c.spin_until(lambda: {'/rvcal/poses', '/rvcal/events'} <= topics_of(
                c, 'calibrator_inputs', '/rvcal'), 20.0)
            # parameters: the launch arguments (dict file) and the package's params file
            assert parameter(c, '/rvcal/recorder', 'log_dir') == str(logs)
            assert parameter(c, '/rvcal/recorder', 'model_file') == \
                str(share / 'config' / 'rv3aj_paper.yaml')
            assert parameter(c, '/rvcal/recorder', 'still_tolerance_deg') == 0.25
            assert parameter(c, '/rvcal/calibrator', 'log_dir') == str(logs)
            assert [p.name for p in logs.iterdir()], 'no session folder in log_dir'
            # the stream reaches the recorder through its helper, the pose the calibrator
            deadline = time.monotonic() + 90.0
            reply = None
            while time.monotonic() < deadline:
                reply = c.call_trigger('/rvcal/capture', 15.0)
                if reply.success:
                    break
                c.spin_for(0.3)
            assert reply is not None and reply.success, reply
            assert c.spin_until(lambda: status_poses(status) >= 1, 20.0), \
                'the calibrator never counted the captured pose'
    finally:
        codes = [stop(p, timeout=20.0) for p in procs]
    assert codes == [0, 0, 0], '\n'.join(node_log(p)[-2000:] for p in procs)


def test_a_renamed_recorder_in_another_namespace_names_its_helper_after_itself(tmp_path):
    """``-r __node:=rec2 -r __ns:=/cell2`` and a node-specific remap reach the helper."""
    params = tmp_path / 'params.yaml'
    params.write_text(yaml.safe_dump({'/cell2/rec2': {'ros__parameters': {
        'model_file': str(REPO / 'config' / 'rv3aj_paper.yaml'),
        'log_dir': str(tmp_path / 'logs')}}}))
    cmd = [str(BIN / 'rvcal_recorder'), '--ros-args', '-r', '__node:=rec2', '-r',
           '__ns:=/cell2', '--params-file', str(params), '-r', 'rec2:/joint_states:=/arm2/js']
    proc = start(cmd, tmp_path, 'rec2')
    try:
        with RosClient() as c:
            expected = ['/cell2/rec2', '/cell2/rec2_stream']
            assert c.spin_until(lambda: graph_nodes(c) == expected, 30.0), \
                f'{graph_nodes(c)}\n{node_log(proc)[-2000:]}'
            assert c.spin_until(lambda: '/arm2/js' in topics_of(c, 'rec2_stream', '/cell2'),
                                20.0), topics_of(c, 'rec2_stream', '/cell2')
            assert c.wait_for_service('/cell2/capture')
            reply = c.call_trigger('/cell2/capture')
            assert not reply.success and 'joint' in reply.message.lower(), reply.message
    finally:
        code = stop(proc)
    assert code == 0, node_log(proc)[-2000:]
    assert os.listdir(tmp_path / 'logs')
