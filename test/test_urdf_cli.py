"""
The three commands of a URDF user: rvcal import, calibrate, export.

The refusals of bad input (exit 2, one line, nothing written); import from stdin and
from a topic.
"""
import io
import subprocess
import sys

import numpy as np
import pytest
import yaml

from rvcal_ros.model import load_model
from rvcal_ros.model.kinematics import forward
from rvcal_ros.planning.reachable import sample_reachable

from conftest import PAPER, ROOT
from urdf_helpers import IMPORT, UR5E, joint_xml, library_fk_many, run_cli, toy_urdf

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

run = run_cli


def _pair_distances(E):
    iu = np.triu_indices(len(E), 1)
    return np.linalg.norm(E[:, None] - E[None], axis=2)[iu]


def test_import_calibrate_export_a_simulated_ur_session(tmp_path, capsys):
    model_file = tmp_path / 'ur5.yaml'
    # the geometry alone (the default would add the joints' compliance under gravity,
    # the URDF carrying inertials: 6 more, chosen by the cross-validation)
    rc, _, err = run(['import', str(UR5E), *IMPORT, '--no-compliance', '--out',
                      str(model_file)], capsys)
    assert rc == 0, err
    assert '66 free parameters' in err
    session, truth_file = tmp_path / 'session', tmp_path / 'truth.yaml'
    rc, _, err = run(['simulate', '--model', str(model_file), '--out', str(session),
                      '--poses', '80', '--rate', '50', '--hold', '1.0', '--seed', '4',
                      '--truth', str(truth_file)], capsys)
    assert rc == 0, err
    result = tmp_path / 'result.yaml'
    rc, out, err = run(['calibrate', str(session), '--model', str(model_file),
                        '--out', str(result)], capsys)
    assert rc == 0, err
    res = yaml.safe_load(result.read_text())
    assert res['identifiability']['free'] == 66
    assert 18 <= res['identifiability']['rank'] <= 26
    assert res['parameters']['pivot.x']['status'] == 'estimated'
    assert res['parameters']['elbow_joint.theta_offset']['status'] == 'estimated'
    assert res['parameters']['shoulder_pan_joint.theta_offset']['status'] == 'held'
    urdf_out = tmp_path / 'ur5_calibrated.urdf'
    rc, _, err = run(['export', str(result), '--out', str(urdf_out)], capsys)
    assert rc == 0, err
    text = urdf_out.read_text()
    # distances between ball centres over poses of the true arm: the calibrated URDF's
    # (computed by the URDF library) against the truth's, relative to the nominal's error
    truth, nominal = load_model(truth_file), load_model(model_file)
    q = sample_reachable(truth, 60, np.random.default_rng(9))
    d_true = _pair_distances(forward(truth, q, jacobians=False).E)
    d_nom = _pair_distances(forward(nominal, q, jacobians=False).E)
    E_urdf = library_fk_many(text, 'base_link', 'rvcal_ball', nominal.joint_names, q) * 1000
    d_cal = _pair_distances(E_urdf)
    before = np.sqrt(np.mean((d_nom - d_true) ** 2))
    after = np.sqrt(np.mean((d_cal - d_true) ** 2))
    assert before > 1.0 and after < 0.05 * before, (before, after)
    # and the file's kinematics are the calibrated model's, whatever was held
    cal = load_model(result)
    assert np.abs(forward(cal, q, jacobians=False).E - E_urdf).max() < 1e-6


def test_import_from_stdin(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys, 'stdin', io.TextIOWrapper(io.BytesIO(toy_urdf().encode())))
    out = tmp_path / 'toy.yaml'
    rc, _, err = run(['import', '-', '--base', 'base', '--tip', 'tool0', '--ball', '1,2,3',
                      '--pivot', '400,0,0', '--bar', '300', '--out', str(out)], capsys)
    assert rc == 0, err
    m = load_model(out)
    assert m.urdf['source'] == '<stdin>' and m.n_joints == 5 and m.tool.tolist() == [1, 2, 3]
    assert 'need --template' in err
    rc, _, err = run(['export', str(out), '--out', str(tmp_path / 'x.urdf')], capsys)
    assert rc == 2 and 'give --template' in err and not (tmp_path / 'x.urdf').exists()
    tpl = tmp_path / 't.urdf'
    tpl.write_text(toy_urdf())
    rc, _, err = run(['export', str(out), '--template', str(tpl), '--out',
                      str(tmp_path / 'x.urdf')], capsys)
    assert rc == 0, err


def test_kinematic_urdf_of_the_paper_robot(tmp_path, capsys):
    out = tmp_path / 'paper.urdf'
    rc, _, err = run(['export', str(PAPER), '--out', str(out), '--ball-frame', 'E'], capsys)
    assert rc == 0, err
    m = load_model(PAPER)
    q = sample_reachable(m, 10, np.random.default_rng(1))
    ref = library_fk_many(out.read_text(), 'base_link', 'E', m.joint_names, q)
    assert np.abs(forward(m, q, jacobians=False).E / 1000 - ref).max() < 1e-9
    rc, _, err = run(['export', str(PAPER), '--out', str(out), '--no-ball-frame'], capsys)
    assert rc == 0 and 'rvcal_ball' not in out.read_text() and '"E"' not in out.read_text()


def _bad(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize('case', ['not_xml', 'no_base', 'not_below', 'floating', 'planar',
                                  'mimic', 'zero_axis', 'ball', 'bar'])
def test_import_refuses_bad_input(tmp_path, capsys, case):
    urdf = str(UR5E)
    args = list(IMPORT)
    expect = {
        'not_xml': 'line 2', 'no_base': "nearest: base_link", 'not_below': 'is not below',
        'floating': 'floating: unsupported', 'planar': 'planar: unsupported',
        'mimic': "mimics 'j9', which does not exist", 'zero_axis': 'zero axis',
        'ball': '--ball must be three numbers', 'bar': '--bar must be a positive'}[case]
    if case == 'not_xml':
        urdf = _bad(tmp_path, 'r.urdf', '<robot name="r">\n<link name="a">\n</robot>\n')
    elif case == 'no_base':
        args[1] = 'base_lnk'
    elif case == 'not_below':
        args[1], args[3] = 'tool0', 'base_link'
    elif case in ('floating', 'planar', 'mimic', 'zero_axis'):
        j = {'floating': joint_xml('j2', 'floating', 'l1b', 'l2'),
             'planar': joint_xml('j2', 'planar', 'l1b', 'l2', axis=(0, 0, 1)),
             'mimic': joint_xml('j2', 'revolute', 'l1b', 'l2', axis=(0, 1, 0),
                                extra='<mimic joint="j9" multiplier="2"/>'),
             'zero_axis': joint_xml('j2', 'revolute', 'l1b', 'l2', axis=(0, 0, 0))}[case]
        urdf = _bad(tmp_path, 'r.urdf', toy_urdf(j2=j))
        args[1] = 'base'
    elif case == 'ball':
        args[5] = '0,120'
    elif case == 'bar':
        args[9] = '-4'
    out = tmp_path / 'model.yaml'
    rc, _, err = run(['import', urdf, *args, '--out', str(out)], capsys)
    assert rc == 2 and expect in err, err
    assert len(err.strip().splitlines()) == 1 and 'Traceback' not in err
    assert not out.exists() and not list(tmp_path.glob('.model.yaml*'))


def test_export_refuses_a_template_without_the_models_joints(tmp_path, capsys):
    out = tmp_path / 'x.urdf'
    rc, _, err = run(['export', str(PAPER), '--template', str(UR5E), '--out', str(out)],
                     capsys)
    assert rc == 2 and "no joint 'J1'" in err and not out.exists()
    other = _bad(tmp_path, 'other.urdf', UR5E.read_text().replace(
        '"wrist_2_joint" type="revolute"', '"wrist_2_joint" type="continuous"'))
    rc, _, err = run(['export', str(ROOT / 'config' / 'ur5e.yaml'), '--template', other,
                      '--out', str(out)], capsys)
    assert rc == 2 and "'wrist_2_joint' is continuous in the template" in err
    assert not out.exists()


# ===================================================================== --topic
def test_import_from_a_latched_topic(tmp_path):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from ros_helpers import RosClient, ros_env
    env = ros_env(tmp_path)
    out = tmp_path / 'm.yaml'
    cmd = [sys.executable, '-m', 'rvcal_ros.cli', 'import', '--topic', '/robot_description',
           *IMPORT, '--out', str(out), '--timeout', '20']
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    with RosClient() as c:
        pub = c.publisher(String, '/robot_description', qos)
        pub.publish(String(data=UR5E.read_text()))
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        assert c.spin_until(lambda: proc.poll() is not None, 30.0)
    err = proc.stderr.read().decode()
    assert proc.returncode == 0, err
    m = load_model(out)
    assert m.urdf['source'] == 'topic:/robot_description' and m.n_joints == 6
    # nothing on the topic: one line after the timeout, exit 2, nothing written
    empty = subprocess.run(cmd[:5] + ['/nobody_publishes', *IMPORT, '--out',
                                      str(tmp_path / 'n.yaml'), '--timeout', '1'],
                           env=env, capture_output=True, text=True, timeout=60)
    assert empty.returncode == 2
    assert 'no URDF arrived on /nobody_publishes within 1 s' in empty.stderr
    assert not (tmp_path / 'n.yaml').exists()


def test_import_names_a_robot_description_publisher_it_cannot_match(tmp_path):
    """A volatile /robot_description publisher: the refusal says so (it said only "none")."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from ros_helpers import RosClient, ros_env
    cmd = [sys.executable, '-m', 'rvcal_ros.cli', 'import', '--topic', '/volatile_urdf',
           *IMPORT, '--out', str(tmp_path / 'm.yaml'), '--timeout', '5']
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    with RosClient('volatile_urdf') as c:
        c.publisher(String, '/volatile_urdf', qos)
        proc = subprocess.Popen(cmd, env=ros_env(tmp_path), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        assert c.spin_until(lambda: proc.poll() is not None, 60.0)
    err = proc.stderr.read()
    assert proc.returncode == 2, err
    assert 'no URDF arrived on /volatile_urdf within 5 s' in err, err
    assert 'publishes with a QoS this subscription cannot match (reliable, volatile ' \
        'offered, reliable, transient_local asked' in err, err
    assert not (tmp_path / 'm.yaml').exists()
