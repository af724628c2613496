"""
``rvcal capture | discard | reset | calibrate``: thin clients of the live nodes' services.

Run as a user would, in a venv without the ``ros2`` command, against real node processes:
one line out, exit 0 done, 3 refused, 4 no answer.
"""
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray

from rvcal_ros.nodes.common import QOS_STATUS
from ros_helpers import (MODEL, REPO, JointFeeder, RosClient, node_log, ros_env,
                         start_node, stop, wait_stale)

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
