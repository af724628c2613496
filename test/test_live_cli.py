"""
``rvcal capture | discard | reset | calibrate``: thin clients of the live nodes' services.

Run as a user would, in a venv without the ``ros2`` command, against real node processes:
one line out, exit 0 done, 3 refused, 4 no answer.
"""
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
import pytest

from rvcal_ros.nodes.common import QOS_STATUS
from ros_helpers import (MODEL, REPO, JointFeeder, RosClient, node_log, ros_env,
                         start_node, stop, wait_stale)

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

STILL = {'J1': 10.0, 'J2': 40.0, 'J3': 60.0, 'J4': -20.0, 'J5': 30.0}


def rvcal(tmp, *args, timeout=60):
    return subprocess.run([sys.executable, '-m', 'rvcal_ros.cli', *map(str, args)],
                          cwd=str(tmp), env=ros_env(tmp), capture_output=True, text=True,
                          timeout=timeout)


def _one_line(text: str) -> str:
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert len(lines) == 1, text
    return lines[0]


def test_capture_discard_reset_calibrate_from_the_command_line(tmp_path):
    # the feeder is a thread of this process: on a loaded machine it can stall, leaving a
    # gap in the stamps the recorder rightly refuses; with still_timeout_s the capture
    # waits for a whole window after it, as a user's capture waits for the arm to settle
    rec = start_node('rvcal_ros.nodes.recorder',
                     {'model_file': MODEL, 'log_dir': str(tmp_path / 'sessions'),
                      'still_timeout_s': 10.0}, tmp_path)
    cal = start_node('rvcal_ros.nodes.calibrator',
                     {'model_file': MODEL, 'log_dir': str(tmp_path / 'results')}, tmp_path)
    try:
        with RosClient('live_cli') as c:
            status = c.collect(DiagnosticArray, '/rvcal/status', QOS_STATUS)
            feeder = JointFeeder(c, STILL)
            feeder.start()
            assert c.wait_for_service('/rvcal/capture') and \
                c.wait_for_service('/rvcal/calibrate', timeout=30.0)
            # a still window of joint states (0.5 s) and more, published
            assert c.spin_until(lambda: feeder.published >= 200, 20.0)
            p = rvcal(tmp_path, 'capture')
            assert p.returncode == 0, (p.stdout, p.stderr, node_log(rec)[-1500:])
            assert _one_line(p.stdout).startswith('pose 0 captured') and p.stderr == ''
            # the calibrator refuses with one pose: its reason, exit 3
            p = rvcal(tmp_path, 'calibrate')
            assert p.returncode == 3, (p.stdout, p.stderr)
            line = _one_line(p.stderr)
            assert line.startswith('rvcal calibrate: refused: ') and 'too few' in line, line
            p = rvcal(tmp_path, 'discard')
            assert p.returncode == 0 and 'pose 0' in _one_line(p.stdout), p.stderr
            p = rvcal(tmp_path, 'reset')
            assert p.returncode == 0, p.stderr
            # the arm data goes stale: the recorder refuses, exit 3
            feeder.stop()
            assert wait_stale(c, lambda: [{kv.key: kv.value for kv in s.values} for m in status
                                          for s in m.status if s.name == '/rvcal/recorder'])
            p = rvcal(tmp_path, 'capture')
            assert p.returncode == 3 and 'refused' in _one_line(p.stderr), p.stderr
            feeder.close()
        # nobody answers this name: exit 4 after the timeout, one line
        t0 = time.monotonic()
        p = rvcal(tmp_path, 'capture', '--service', '/nowhere/capture', '--timeout', '2')
        assert p.returncode == 4 and time.monotonic() - t0 < 20
        assert 'no /nowhere/capture service' in _one_line(p.stderr)
    finally:
        codes = [stop(rec), stop(cal)]
    assert codes == [0, 0], node_log(rec)[-2000:] + node_log(cal)[-2000:]


def test_a_relative_model_file_is_refused_naming_the_working_directory(tmp_path):
    """Started from another folder, config/rv3aj_paper.yaml is not there: say where it looked."""
    for module in ('rvcal_ros.nodes.recorder', 'rvcal_ros.nodes.calibrator',
                   'rvcal_ros.nodes.sim_arm'):
        p = subprocess.run([sys.executable, '-m', module, '--ros-args', '-p',
                            'model_file:=config/rv3aj_paper.yaml', '-p',
                            f'log_dir:={tmp_path / "logs"}'], cwd=str(tmp_path),
                           env=ros_env(tmp_path), capture_output=True, text=True, timeout=60)
        assert p.returncode == 2, (module, p.stderr)
        line = _one_line(p.stderr)
        assert 'config/rv3aj_paper.yaml' in line and 'working directory' in line, line
        assert str(tmp_path) in line, line
    # from the repository root the same relative path is found
    assert (REPO / 'config' / 'rv3aj_paper.yaml').is_file()


def test_param_status_and_ros_args_of_the_live_clients(tmp_path):
    """
    ``rvcal param get|set``, ``rvcal status`` and ``--ros-args -r __ns:=`` on real nodes.

    The nodes run in /cell2: the clients reach them with ``--ros-args -r __ns:=/cell2``
    or by full name. A set the node refuses prints its reason (exit 3); a parameter it
    does not have, exit 3; no node, exit 4; ``--ros-args`` for an offline command, exit 2.
    """
    ns = ['-r', '__ns:=/cell2']
    logs = str(tmp_path / 'logs')
    nodes = [start_node('rvcal_ros.nodes.recorder', {'model_file': MODEL, 'log_dir': logs},
                        tmp_path, ros_args=ns),
             start_node('rvcal_ros.nodes.calibrator', {'model_file': MODEL,
                                                       'log_dir': logs}, tmp_path,
                        ros_args=ns),
             start_node('rvcal_ros.nodes.compensator', {}, tmp_path, ros_args=ns)]
    into = ['--ros-args', *ns]
    try:
        p = rvcal(tmp_path, 'param', 'get', 'recorder', 'role', *into)
        assert p.returncode == 0 and _one_line(p.stdout) == 'calibrate', (p.stdout, p.stderr)
        p = rvcal(tmp_path, 'param', 'set', 'recorder', 'role', 'verify', *into)
        assert p.returncode == 0, p.stderr
        assert _one_line(p.stdout) == '/cell2/recorder: role = verify'
        p = rvcal(tmp_path, 'param', 'get', '/cell2/recorder', 'role')
        assert _one_line(p.stdout) == 'verify'
        # refused by the node: its own reason, one line, exit 3 (with role calibrate: with
        # role verify an unlisted setup names a new pivot)
        p = rvcal(tmp_path, 'param', 'set', 'recorder', 'role', 'calibrate', *into)
        assert p.returncode == 0, p.stderr
        p = rvcal(tmp_path, 'param', 'set', '/cell2/recorder', 'setup', 'B')
        assert p.returncode == 3, (p.stdout, p.stderr)
        assert _one_line(p.stderr).startswith("rvcal param set: refused: parameter "
                                              "setup='B' is invalid"), p.stderr
        p = rvcal(tmp_path, 'param', 'set', 'recorder', 'role', 'verify', *into)
        assert p.returncode == 0, p.stderr
        p = rvcal(tmp_path, 'param', 'set', '/cell2/recorder', 'model_file', 'x.yaml')
        assert p.returncode == 3 and 'read-only' in _one_line(p.stderr), p.stderr
        p = rvcal(tmp_path, 'param', 'set', '/cell2/calibrator', 'target_accuracy', '-1')
        assert p.returncode == 3 and 'target_accuracy' in _one_line(p.stderr), p.stderr
        p = rvcal(tmp_path, 'param', 'set', '/cell2/calibrator', 'target_accuracy', '1')
        assert p.returncode == 0 and p.stdout.strip().endswith('target_accuracy = 1.0')
        p = rvcal(tmp_path, 'param', 'get', 'compensator', 'tolerance_mm', *into)
        assert p.returncode == 0 and float(p.stdout) > 0, p.stderr
        p = rvcal(tmp_path, 'param', 'get', '/cell2/recorder', 'no_such_name')
        assert p.returncode == 3 and 'no_such_name' in _one_line(p.stderr)
        p = rvcal(tmp_path, 'param', 'get', 'recorder', 'role', '--timeout', '2')
        assert p.returncode == 4 and 'no node /rvcal/recorder' in _one_line(p.stderr)
        # the Trigger clients follow the namespace too: the recorder answers (no data)
        p = rvcal(tmp_path, 'capture', *into)
        assert p.returncode == 3 and 'no data yet' in _one_line(p.stderr), p.stderr
        # the status of both nodes, newest
        p = rvcal(tmp_path, 'status', *into)
        assert p.returncode == 0, p.stderr
        assert '/cell2/recorder [' in p.stdout and '  role: verify' in p.stdout, p.stdout
        assert 'rvcal calibrator [' in p.stdout and '  min_poses: ' in p.stdout, p.stdout
        # --follow: as it comes, until Ctrl-C
        f = subprocess.Popen([sys.executable, '-m', 'rvcal_ros.cli', 'status', '--follow',
                              *into], cwd=str(tmp_path), env=ros_env(tmp_path),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        seen = [f.stdout.readline() for _ in range(3)]
        assert any('[' in ln and ']: ' in ln for ln in seen), seen
        f.send_signal(signal.SIGINT)
        assert f.wait(15) == 0, f.stderr.read()
        f.stdout.close()
        f.stderr.close()
        p = rvcal(tmp_path, 'status', '--timeout', '2')            # nothing in /rvcal
        assert p.returncode == 4 and 'no status on /rvcal/status' in _one_line(p.stderr)
        p = rvcal(tmp_path, 'info', 'x', '--ros-args', '-r', '__ns:=/a')
        assert p.returncode == 2 and 'live commands' in _one_line(p.stderr)
    finally:
        codes = [stop(n) for n in nodes]
    assert codes == [0, 0, 0], ''.join(node_log(n)[-1500:] for n in nodes)
