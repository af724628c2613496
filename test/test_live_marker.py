"""The ``live`` marker: what starts nodes carries it, and it alone puts a test in a live group."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import LIVE_GROUPS, ROOT, live_group, starts_nodes

# (spelt so that this module's own source does not read as starting nodes)
START, NODE = 'start_' + 'node', "'rvcal_ros." + "nodes.sim_arm'"
NEWCOMER = f'''
from ros_helpers import {START}, stop


def test_forgot_the_marker(tmp_path):
    assert stop({START}({NODE}, {{}}, tmp_path)) == 0
'''


def _collect(tmp_path: Path, source: str) -> subprocess.CompletedProcess:
    """Collect one module with this suite's conftest and pytest.ini; nothing runs."""
    (tmp_path / 'test_newcomer.py').write_text(source)
    return subprocess.run(
        [sys.executable, '-m', 'pytest', '-c', str(ROOT / 'pytest.ini'), '--rootdir',
         str(tmp_path), '-p', 'conftest', '--collect-only', '-q', '-p', 'no:cacheprovider',
         str(tmp_path / 'test_newcomer.py')],
        cwd=str(tmp_path), capture_output=True, text=True, timeout=120,
        env={**os.environ, 'PYTHONPATH': str(ROOT / 'test')})


def test_a_module_that_starts_nodes_without_the_marker_is_refused(tmp_path):
    p = _collect(tmp_path, NEWCOMER)
    assert p.returncode != 0
    assert 'start ROS nodes without the live marker' in p.stderr + p.stdout
    assert 'test_newcomer.py::test_forgot_the_marker' in p.stderr + p.stdout


def test_a_helper_of_the_module_counts_too(tmp_path):
    source = NEWCOMER.replace('def test_forgot_the_marker(tmp_path):\n',
                              'def _run(tmp_path):\n')
    source += '\n\ndef test_x(tmp_path):\n    _run(tmp_path)\n'
    p = _collect(tmp_path, source)
    assert p.returncode != 0 and 'test_newcomer.py (its helpers)' in p.stderr + p.stdout


@pytest.mark.parametrize('mark', ['pytestmark = pytest.mark.live\n', None])
def test_with_the_marker_it_collects(tmp_path, mark):
    if mark is None:                                     # or on the test itself
        source = 'import pytest\n' + NEWCOMER.replace(
            'def test_forgot', '@pytest.mark.live\ndef test_forgot')
    else:
        source = 'import pytest\n' + NEWCOMER + '\n' + mark
    p = _collect(tmp_path, source)
    assert p.returncode == 0, p.stderr + p.stdout
    assert 'test_newcomer.py::test_forgot_the_marker' in p.stdout


def test_what_counts_as_starting_nodes():
    assert starts_nodes(f'    proc = {START}({NODE}, {{}}, tmp)')
    assert starts_nodes('    with Ros' 'Client() as c:')
    assert starts_nodes(f"cmd = [sys.executable, '-m', {NODE}]")
    assert starts_nodes('import rclpy\nrclpy' '.init()')
    # reading a node module's functions, or rclpy's serializer, starts nothing
    assert not starts_nodes('from rvcal_ros.nodes.recorder import learn_layout')
    assert not starts_nodes('from rclpy.serialization import serialize_message')


def test_live_items_go_to_their_module_s_live_group(request):
    """Every live test is in its module's live group, and only they are in one."""
    for item in request.session.items:
        live = item.get_closest_marker('live') is not None
        groups = [m.args[0] for m in item.iter_markers('xdist_group')]
        assert groups == ([live_group(item.path)] if live else []), item.nodeid


def test_every_module_a_live_group_names_holds_live_tests_and_is_in_one_group(request):
    """A module renamed or listed twice would silently leave its group (or run twice)."""
    listed = [m for modules in LIVE_GROUPS.values() for m in modules]
    assert len(listed) == len(set(listed)), listed
    items = request.session.items
    collected = {item.path.stem for item in items}
    live = {item.path.stem for item in items if item.get_closest_marker('live') is not None}
    for module in listed:
        assert (ROOT / 'test' / f'{module}.py').exists(), module
        assert module in live or module not in collected, module   # (a run of some files)
