"""
Remaps as ROS users write them, through a shell, on every node: the names on the graph.

Each documented command line (docs/handover.md, docs/ros-interface.md, README.md) is run
as a user types it, by ``bash -c`` from the repository root with the venv's executables
on the PATH, and the node's publishers, subscriptions and services are read back from the
graph (rclpy's ``get_*_names_and_types_by_node``), waiting with a deadline.
"""
from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from ros_helpers import MODEL, REPO, VENV, RosClient, ros_env

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

TIMEOUT = 25.0


def rvcal(tmp, *args):
    return subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', *args], cwd=str(tmp),
                          env=ros_env(tmp), capture_output=True, text=True, timeout=60)


def documented(page: str, start: str) -> str:
    """Return the command of ``page`` that begins with ``start`` (continuation lines joined)."""
    lines = (REPO / page).read_text(encoding='utf-8').splitlines()
    for i, line in enumerate(lines):
        if line.strip().startswith(start):
            cmd = []
            for ln in lines[i:]:
                cmd.append(ln.strip().removesuffix('\\').strip())
                if not ln.rstrip().endswith('\\'):
                    break
            return ' '.join(cmd)
    raise AssertionError(f'{page} has no command starting with {start!r}')


class Shell:
    """Node processes started from a command line through bash, as a user does."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.env = ros_env(tmp, PATH=f'{VENV / "bin"}{os.pathsep}{os.environ["PATH"]}',
                           HOME=str(tmp))
        self.procs: list[subprocess.Popen] = []
        self.logs: list[Path] = []

    def start(self, command: str) -> int:
        log = self.tmp / f'node{len(self.logs)}.log'
        with open(log, 'wb') as f:
            # exec: the shell becomes the node, so that the signal reaches it
            proc = subprocess.Popen(['bash', '-c', f'exec {command}'], cwd=str(REPO),
                                    env=self.env, stdout=f, stderr=subprocess.STDOUT)
        self.procs.append(proc)
        self.logs.append(log)
        return len(self.logs) - 1

    def log(self, k: int) -> str:
        return self.logs[k].read_text(errors='replace')

    def stop_all(self) -> list[int]:
        codes = []
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                codes.append(proc.wait(15))
            except subprocess.TimeoutExpired:
                proc.kill()
                codes.append(proc.wait(5))
        self.procs = []
        return codes


def names_of(c: RosClient, fqn: str) -> dict | None:
    """Return {'pub', 'sub', 'srv'} name sets of node ``fqn`` on the graph (None: not there)."""
    ns, _, name = fqn.rpartition('/')
    ns = ns or '/'
    n = c.node
    if (name, ns) not in n.get_node_names_and_namespaces():
        return None
    try:
        return {'pub': {t for t, _ in n.get_publisher_names_and_types_by_node(name, ns)},
                'sub': {t for t, _ in n.get_subscriber_names_and_types_by_node(name, ns)},
                'srv': {t for t, _ in n.get_service_names_and_types_by_node(name, ns)}}
    except Exception:               # noqa: BLE001 - the node left between the two calls
        return None


def wait_names(c: RosClient, shell: Shell, k: int, fqn: str, **want) -> dict:
    """Wait until node ``fqn`` has every name of ``want`` (kind -> names); return its names."""
    got: list = [None]

    def ok() -> bool:
        got[0] = names_of(c, fqn)
        return got[0] is not None and all(set(v) <= got[0][kind] for kind, v in want.items())
    assert c.spin_until(ok, TIMEOUT), f'{fqn}: {got[0]}, wanted {want}\n{shell.log(k)[-2000:]}'
    return got[0]


@pytest.fixture
def shell(tmp_path):
    s = Shell(tmp_path)
    yield s
    codes = s.stop_all()
    assert all(code == 0 for code in codes), codes


def test_the_compensator_remap_of_the_handover_page_reaches_the_controller(tmp_path, shell):
    """
    docs/handover.md's command, as written, then unquoted (the issue's): on the controller.

    Unquoted, bash makes ``~/trajectory_out`` ``$HOME/trajectory_out``: the rule used to
    rename nothing and the node published on /rvcal/compensator/trajectory_out.
    """
    controller = '/scaled_joint_trajectory_controller/joint_trajectory'
    page = documented('docs/handover.md', 'rvcal_compensator --ros-args')
    assert controller in page, page
    unquoted = page.replace("'", '')
    assert '-r ~/trajectory_out:=' in unquoted
    for command in (page, unquoted, 'rvcal_compensator --ros-args -r __ns:=/rvcal '
                                    '-r ~/trajectory_in:=/planner/trajectory'):
        with RosClient('remap_comp') as c:
            k = shell.start(command)
            wanted = ({'sub': ['/planner/trajectory', '/rvcal/calibration']}
                      if 'planner' in command else
                      {'pub': [controller], 'sub': ['/rvcal/compensator/trajectory_in']})
            got = wait_names(c, shell, k, '/rvcal/compensator', **wanted)
            assert '/rvcal/compensator/trajectory_out' not in got['pub'] or \
                'planner' in command, got
        assert shell.stop_all() == [0]
        if command == unquoted:
            assert "is taken as '~/trajectory_out:=" in shell.log(k), shell.log(k)


def test_recorder_calibrator_and_sim_arm_remap_as_documented(tmp_path, shell):
    """
    Remaps of the README and docs/ros-interface.md, and relative ones, on the graph.

    Absolute (``/joint_states``), node-specific (``recorder:``), ``__node``/``__ns`` and
    relative rules; a rule that renames nothing is warned about.
    """
    logs = {k: shlex.quote(str(tmp_path / k)) for k in ('a', 'b', 'c', 'd', 'e')}
    readme = documented('README.md', 'rvcal_recorder   --ros-args')
    readme = readme.replace('work/sessions', logs['a'])
    jsr = re.search(r'-r\s+(/joint_states:=\S+?)`', ' '.join(
        (REPO / 'README.md').read_text().split())).group(1)
    assert jsr == '/joint_states:=/my_arm/joint_states'
    model = shlex.quote(MODEL)
    with RosClient('remap_nodes') as c:
        k_readme = shell.start(f'{readme} -r {jsr}')
        k_ns = shell.start(f'rvcal_recorder --ros-args -p model_file:={model} '
                           f'-p log_dir:={logs["b"]} -r __node:=rec2 -r __ns:=/cell2')
        k_own = shell.start(f'rvcal_recorder --ros-args -p model_file:={model} '
                            f'-p log_dir:={logs["c"]} -r __ns:=/cell3 '
                            '-r recorder:/joint_states:=/arm3/joint_states')
        k_bad = shell.start(f'rvcal_recorder --ros-args -p model_file:={model} '
                            f'-p log_dir:={logs["e"]} -r __ns:=/cell4 '
                            '-r joint_states:=/arm/js')
        k_cal = shell.start(f'rvcal_calibrator --ros-args -p model_file:={model} '
                            f'-p log_dir:={logs["d"]} -r poses:=poses_a')
        k_sim = shell.start(f'rvcal_sim_arm --ros-args -p model_file:={model} '
                            '-r __ns:=/cell2 -r /joint_states:=/arm2/joint_states')
        wait_names(c, shell, k_readme, '/rvcal/recorder_stream',
                   sub=['/my_arm/joint_states'])
        wait_names(c, shell, k_readme, '/rvcal/recorder',
                   srv=['/rvcal/capture', '/rvcal/reset'], pub=['/rvcal/poses'])
        wait_names(c, shell, k_ns, '/cell2/rec2_stream', sub=['/joint_states'])
        wait_names(c, shell, k_ns, '/cell2/rec2', srv=['/cell2/capture'],
                   pub=['/cell2/poses', '/cell2/events', '/cell2/status', '/diagnostics'])
        wait_names(c, shell, k_own, '/cell3/recorder_stream', sub=['/arm3/joint_states'])
        wait_names(c, shell, k_cal, '/rvcal/calibrator_inputs',
                   sub=['/rvcal/poses_a', '/rvcal/events'])
        wait_names(c, shell, k_cal, '/rvcal/calibrator', srv=['/rvcal/calibrate'])
        wait_names(c, shell, k_sim, '/cell2/sim_arm',
                   pub=['/arm2/joint_states', '/cell2/holding', '/cell2/hold_index'])
        # a rule that renames nothing is said, with the name it probably meant
        assert c.spin_until(lambda: 'renames nothing' in shell.log(k_bad), TIMEOUT)
        line = next(ln for ln in shell.log(k_bad).splitlines() if 'renames nothing' in ln)
        assert "'joint_states:=/arm/js'" in line and 'is /cell4/joint_states' in line and \
            'write -r /joint_states:=/arm/js' in line, line
        rest = ''.join(shell.log(k) for k in (k_readme, k_ns, k_own, k_cal, k_sim))
        assert 'renames nothing' not in rest, rest


def test_the_instrument_topics_remap_as_the_others(tmp_path, shell):
    """A tracker model: its topic remapped by full name, /NS/measurements with __ns."""
    from instrument_helpers import POINT_TOPIC, instrument_model
    model = shlex.quote(instrument_model(tmp_path, 'point'))
    logs = shlex.quote(str(tmp_path / 'logs'))
    with RosClient('remap_instrument') as c:
        k_rec = shell.start(f'rvcal_recorder --ros-args -p model_file:={model} '
                            f'-p log_dir:={logs} -r __ns:=/cell5 '
                            f'-r {POINT_TOPIC}:=/laser/point')
        k_cal = shell.start(f'rvcal_calibrator --ros-args -p model_file:={model} '
                            f'-p log_dir:={logs} -r __ns:=/cell5')
        k_sim = shell.start(f'rvcal_sim_arm --ros-args -p model_file:={model} '
                            '-r __ns:=/cell5 -r /joint_states:=/cell5/joint_states '
                            f'-r {POINT_TOPIC}:=/laser/point')
        wait_names(c, shell, k_rec, '/cell5/recorder_stream', sub=['/laser/point'])
        wait_names(c, shell, k_rec, '/cell5/recorder', pub=['/cell5/measurements'])
        wait_names(c, shell, k_cal, '/cell5/calibrator_inputs',
                   sub=['/cell5/measurements', '/cell5/poses'])
        wait_names(c, shell, k_sim, '/cell5/sim_arm',
                   pub=['/laser/point', '/cell5/joint_states'])
        logs_text = ''.join(shell.log(k) for k in (k_rec, k_cal, k_sim))
        assert 'renames nothing' not in logs_text, logs_text
        # rvcal param reaches the simulated arm and the instrument's parameters too
        into = ['--ros-args', '-r', '__ns:=/cell5']
        got = rvcal(tmp_path, 'param', 'get', 'sim_arm', 'measurement_rate_hz', *into)
        assert got.returncode == 0 and float(got.stdout) == 100.0, got.stderr
        got = rvcal(tmp_path, 'param', 'set', 'sim_arm', 'measurement_publish', 'false',
                    *into)
        assert got.returncode == 0, got.stderr
        assert got.stdout.strip() == '/cell5/sim_arm: measurement_publish = false'
        got = rvcal(tmp_path, 'param', 'set', 'recorder', 'measurement_still_mm', '0',
                    *into)
        assert got.returncode == 3 and 'measurement_still_mm' in got.stderr, got.stderr
