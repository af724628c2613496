"""`rvcal demo` end to end: three node processes, real services, a session log on disk."""
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ros_helpers import DOMAIN_ID, REPO, ros_env

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

N_POSES = 12


def _run_demo(out: Path) -> subprocess.CompletedProcess:
    args = ['demo', '--poses', str(N_POSES), '--out', str(out), '--domain-id', str(DOMAIN_ID)]
    cmd = [sys.executable, '-m', 'rvcal_ros.cli', *args]
    return subprocess.run(cmd, cwd=str(REPO), env=ros_env(out), capture_output=True,
                          text=True, timeout=300)


def test_a_capture_line_numbers_poses_from_one_all_through():
    from rvcal_ros.cli.demo import capture_line
    line = capture_line('pose 3 captured: J1=1.000 deg (20 samples); warning: same as pose 2 '
                        '(every joint ...)', 4, 50)
    assert line == ('pose 4/50 captured: J1=1.000 deg (20 samples); warning: same as pose 3 '
                    '(every joint ...)')


def test_demo_end_to_end(tmp_path):
    out = tmp_path / 'demo'
    p = _run_demo(out)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    text = p.stdout
    assert f'pose {N_POSES}/{N_POSES} captured: ' in text
    # numbered from 1 all through the line ("pose 1/12: pose 0 captured" mixed the two)
    lines = [ln for ln in text.splitlines() if re.match(rf'pose \d+/{N_POSES} ', ln)]
    assert len(lines) == N_POSES and lines[0].startswith(f'pose 1/{N_POSES} captured: J1='), \
        lines[:2]
    assert not any(re.search(r'pose 0\b', ln) for ln in lines), lines
    # one placement cannot see along its sphere: the demo ends verifying live at the
    # pivot the calibrator proposes, registered there on its first captures
    assert 'verify at a new pivot: the calibrator proposes (' in text, text[-3000:]
    m = re.search(r'(\d+) captures register the pivot, (\d+) are judged', text)
    n_reg, n_judged = int(m.group(1)), int(m.group(2))
    more = [ln for ln in text.splitlines() if re.match(
        rf'pose \d+/{N_POSES + n_reg + n_judged} captured: .*, setup verify, role ', ln)]
    assert len(more) == n_reg + n_judged, more[:3]
    assert f'pivot verify: registered on {n_reg} captures' in text
    assert f'(verified on {n_judged} held-out poses at setup verify' in text
    # the paper's Table 3 layout with the truth beside
    assert re.search(r'parameter\s+nominal\s+calibrated\s+change\s+std\s+true\s+error', text)
    assert re.search(r'J2\.a \[mm\]\s+115\.000\s+\d', text)
    assert re.search(r'pivot\.x \[mm\]\s+417\.000\s+\d', text)
    m = re.search(r'max difference (\S+) from the live result', text)
    assert m and float(m.group(1)) < 1e-5
    assert 'calibrator: rank 10/10' in text
    # the session log: a bag folder the rosbags library opens
    session = Path(re.search(r'session log: (.+)', text).group(1).strip())
    assert session.is_dir() and (session / 'metadata.yaml').exists()
    from rosbags.highlevel import AnyReader
    with AnyReader([session]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts.get('/rvcal/poses', 0) >= N_POSES     # a repeated hold is discarded
        assert counts.get('/rvcal/events', 0) >= N_POSES
        assert counts.get('/joint_states', 0) > 100 * N_POSES
        conns = [c for c in reader.connections if c.topic == '/rvcal/poses']
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            assert list(msg.name) == ['J1', 'J2', 'J3', 'J4', 'J5']
    from rvcal_ros.model import load_model
    from rvcal_ros.poses.session import load_poses
    poses = load_poses(session, load_model(REPO / 'config' / 'rv3aj_paper.yaml'))
    assert poses.source == 'captured' and len(poses.q) == N_POSES + n_reg + n_judged
    assert poses.roles[N_POSES:] == ['register'] * n_reg + ['verify'] * n_judged
    results = sorted(out.glob('*_rv3aj_paper_result.yaml'))
    assert len(results) == 2                 # before and after the verify at the new pivot
    from rvcal_ros.yamlfile import read_yaml
    assert read_yaml(results[-1], 'result')['verdict']['evidence'] == 'verified'
    assert (out / 'truth.yaml').exists()


def test_demo_ur5e_writes_and_checks_the_calibrated_urdf(tmp_path):
    out = tmp_path / 'demo'
    n = 40                                   # rank 22: room for the outlier check
    cmd = [sys.executable, '-m', 'rvcal_ros.cli', 'demo', '--robot', 'ur5e', '--poses',
           str(n), '--out', str(out), '--domain-id', str(DOMAIN_ID), '--no-verify-pivot']
    p = subprocess.run(cmd, cwd=str(REPO), env=ros_env(out), capture_output=True,
                       text=True, timeout=400)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    text = p.stdout
    assert 'demo: ur5e' in text and 'calibrator: rank 22/66' in text
    m = re.search(r'max difference (\S+) mm', text)
    assert m and float(m.group(1)) < 1e-6
    m = re.search(r'nominal URDF (\S+) mm RMS, calibrated URDF (\S+) mm RMS', text)
    assert m and float(m.group(2)) < 0.1 * float(m.group(1))
    urdf = out / 'ur5e_calibrated.urdf'
    assert urdf.exists() and '<ros2_control' in urdf.read_text()


def test_demo_three_placements_changes_the_recorders_setup(tmp_path):
    """
    Run rvcal demo --setups 3: one live session over three placements of the pivot.

    The recorder's setup parameter changed between them at run time; the calibration
    groups the poses by setup, and the demo ends with one placement against three.
    """
    out = tmp_path / 'demo'
    n = 10
    cmd = [sys.executable, '-m', 'rvcal_ros.cli', 'demo', '--setups', '3', '--poses', str(n),
           '--out', str(out), '--domain-id', str(DOMAIN_ID)]
    p = subprocess.run(cmd, cwd=str(REPO), env=ros_env(out), capture_output=True,
                       text=True, timeout=400)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    text = p.stdout
    for setup in 'BC':
        assert f"the recorder's setup parameter := {setup}" in text
    assert f'pose {3 * n}/{3 * n}' in text and f'setups: A {n}/{n}, B {n}/{n}, C {n}/{n}' \
        in text
    assert 'every pivot rotated together with the J1 offset' in text
    assert re.search(r'predicted distance error .* mm RMS', text)
    assert 'one placement (A' in text
    m = re.search(r'3 placements \(30 poses\)\s+(\S+)\s+\((\w+)\)\s+(\S+)', text)
    assert m, text[-2000:]
    predicted, realised = float(m.group(1)), float(m.group(3))
    assert 0 < predicted and 0 < realised < 10 * predicted
    m = re.search(r'max difference (\S+) from the live result', text)
    assert m and float(m.group(1)) < 1e-5
