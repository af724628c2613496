"""
The compensator node as a process: a trajectory in, the corrected one out.

Without a calibration (and after one that cannot be used, or with a point that cannot be
compensated) nothing comes out and /diagnostics says why. The corrected trajectory is
the core's :func:`compensate_path` of the same points, the other joints and the timing
as they came.
"""
import numpy as np
import pytest
import yaml
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from rvcal_ros.compensation.solve import compensate_path
from rvcal_ros.model import load_model
from rvcal_ros.model.kinematics import forward
from rvcal_ros.nodes.common import QOS_RESULT, QOS_STATUS
from rvcal_ros.nodes.compensator import QOS_TRAJECTORY
from rvcal_ros.output.result import result_models

from conftest import SIX
from ros_helpers import REPO, RosClient, node_command, node_log, ros_env, start_node, stop

# starts node processes: one worker, one at a time (docs/testing.md)
pytestmark = pytest.mark.live

NODE = 'rvcal_ros.nodes.compensator'
NAME = '/rvcal/compensator'
TIMEOUT = 20.0


@pytest.fixture(scope='module')
def result_text():
    """Return the result YAML of a calibration of the 6-axis arm (what the calibrator latches)."""
    from rvcal_ros.estimation.calibrate import calibrate
    from rvcal_ros.output.result import result_yaml
    from rvcal_ros.planning.reachable import sample_reachable
    from rvcal_ros.simulate import perturb
    nominal = load_model(SIX)
    rng = np.random.default_rng(8)
    res = calibrate(nominal, sample_reachable(perturb(nominal, rng), 60, rng))
    return result_yaml(res)


def _trajectory(names, q, with_rates=True, gripper=True):
    """Return a JointTrajectory of these model joints (reversed, and a gripper joint)."""
    order = list(reversed(names)) + (['gripper_joint'] if gripper else [])
    msg = JointTrajectory(joint_names=order)
    msg.header.frame_id = 'base_link'
    msg.header.stamp.sec = 7
    for i, row in enumerate(q):
        values = dict(zip(names, row))
        pos = [values[n] if n in values else 0.02 for n in order]
        p = JointTrajectoryPoint(positions=pos, time_from_start=Duration(sec=i, nanosec=5))
        if with_rates:
            p.velocities = [0.1 * (k + 1) for k in range(len(order))]
            p.accelerations = [-0.05 * (k + 1) for k in range(len(order))]
        p.effort = [1.0] * len(order)
        msg.points.append(p)
    return msg


def _mine(diag):
    return [s for m in diag for s in m.status if s.name == NAME]


def _has(diag, text):
    return any(text in s.message for s in _mine(diag))


def test_withholds_then_compensates_then_withholds(tmp_path, result_text):
    proc = start_node(NODE, {}, tmp_path)
    try:
        with RosClient('compensator') as c:
            diag = c.collect(DiagnosticArray, '/diagnostics', QOS_STATUS)
            out = c.collect(JointTrajectory, f'{NAME}/trajectory_out', QOS_TRAJECTORY)
            pub = c.publisher(JointTrajectory, f'{NAME}/trajectory_in', QOS_TRAJECTORY)
            assert c.spin_until(lambda: _has(diag, 'no calibration yet'), TIMEOUT), \
                node_log(proc)
            assert c.wait_for_subscriber(pub)
            nominal = load_model(SIX)
            q = np.radians([[10.0, -60.0, 80.0, -100.0, 60.0, 30.0],
                            [12.0, -58.0, 78.0, -98.0, 62.0, 33.0],
                            [14.0, -56.0, 76.0, -96.0, 64.0, 36.0]])
            # 1. no calibration: nothing out, and /diagnostics says why
            pub.publish(_trajectory(nominal.joint_names, q))
            assert c.spin_until(lambda: _has(diag, 'withheld: no calibration on '
                                                   '/rvcal/calibration yet'), TIMEOUT)
            c.spin_for(0.5)
            assert not out
            level = [s.level for s in _mine(diag) if 'points withheld' in s.message][0]
            assert level == b'\x02'
            # 2. the latched calibration: the corrected trajectory
            latch = c.publisher(String, '/rvcal/calibration', QOS_RESULT)
            latch.publish(String(data=result_text))
            assert c.spin_until(lambda: _has(diag, 'calibration received'), TIMEOUT), \
                node_log(proc)
            msg = _trajectory(nominal.joint_names, q)
            pub.publish(msg)
            assert c.spin_until(lambda: len(out) == 1, TIMEOUT), node_log(proc)
            got = out[0]
            assert list(got.joint_names) == list(msg.joint_names)
            assert got.header.stamp.sec == 7 and got.header.frame_id == 'base_link'
            cal, nom = result_models(yaml.safe_load(result_text), 'calibration')
            cols = [list(msg.joint_names).index(j) for j in cal.joint_names]
            v = np.array([[p.velocities[k] for k in cols] for p in msg.points])
            a = np.array([[p.accelerations[k] for k in cols] for p in msg.points])
            want = compensate_path(cal, nom, q, v, a)
            q_out = np.array([[p.positions[k] for k in cols] for p in got.points])
            assert np.abs(q_out - want.comp.q).max() < 1e-12
            assert np.abs(np.array([[p.velocities[k] for k in cols] for p in got.points])
                          - want.velocities).max() < 1e-12
            assert np.abs(np.array([[p.accelerations[k] for k in cols] for p in got.points])
                          - want.accelerations).max() < 1e-12
            # the calibrated arm's ball is where the nominal model puts the planned one
            assert np.abs(forward(cal, q_out, jacobians=False).E
                          - forward(nominal, q, jacobians=False).E).max() < 1e-6
            assert np.abs(q_out - q).max() > 1e-4                 # and it did correct
            grip = list(msg.joint_names).index('gripper_joint')
            for p_in, p_out in zip(msg.points, got.points):
                assert p_out.positions[grip] == p_in.positions[grip] == 0.02
                assert p_out.velocities[grip] == p_in.velocities[grip]
                assert list(p_out.effort) == list(p_in.effort)
                assert p_out.time_from_start == p_in.time_from_start
            # 3. a point outside the limits: nothing out, the point named
            bad = q.copy()
            bad[1, 2] = np.radians(170.0)
            pub.publish(_trajectory(nominal.joint_names, bad))
            assert c.spin_until(lambda: _has(diag, 'point 1: elbow_joint = 170'), TIMEOUT)
            # 4. an empty trajectory (stop) passes as it came
            pub.publish(JointTrajectory(joint_names=['elbow_joint']))
            assert c.spin_until(lambda: len(out) == 2, TIMEOUT)
            assert not out[1].points
            # 5. a newer calibration that cannot be used: withheld, not the older one
            latch.publish(String(data='rvcal_result: 1\nmodel: {name: x}\n'))
            assert c.spin_until(lambda: _has(diag, 'cannot be used'), TIMEOUT)
            pub.publish(_trajectory(nominal.joint_names, q))
            assert c.spin_until(lambda: _has(diag, 'withheld: the latest calibration'),
                                TIMEOUT)
            # 6. a trajectory without a model joint
            latch.publish(String(data=result_text))
            assert c.spin_until(lambda: _has(diag, 'calibration received'), TIMEOUT)
            short = _trajectory(nominal.joint_names[:5], q[:, :5], gripper=False)
            pub.publish(short)
            assert c.spin_until(lambda: _has(diag, "model joint 'wrist_3_joint' is not in "
                                                   "the trajectory"), TIMEOUT)
            c.spin_for(0.5)
            assert len(out) == 2
    finally:
        assert stop(proc) == 0, node_log(proc)[-2000:]


@pytest.mark.parametrize('param, words', [
    ('tcp:=[1.0,2.0]', 'parameter tcp=[1.0, 2.0] is invalid'),
    ('tolerance_mm:=-1.0', 'parameter tolerance_mm=-1.0 is invalid'),
])
def test_bad_parameters_exit_2_in_one_line(tmp_path, param, words):
    import subprocess
    cmd = node_command(NODE) + ['-p', param]
    proc = subprocess.run(cmd, cwd=str(REPO), env=ros_env(tmp_path), capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if 'error' in ln]
    assert len(lines) == 1 and words in lines[0], proc.stderr


def test_publishers_it_cannot_match_are_named_in_its_status(tmp_path):
    """
    A volatile calibration and a best-effort trajectory publisher: both said in the status.

    (Neither ever matched, and the status said only "no calibration yet".)
    """
    from rclpy.qos import qos_profile_sensor_data
    proc = start_node(NODE, {}, tmp_path, ros_args=['-r', '__ns:=/qos'])
    try:
        with RosClient('compensator_qos') as c:
            diag = c.collect(DiagnosticArray, '/diagnostics', QOS_STATUS)
            c.publisher(String, '/qos/calibration', QOS_TRAJECTORY)          # volatile
            c.publisher(JointTrajectory, '/qos/compensator/trajectory_in',
                        qos_profile_sensor_data)                              # best effort

            def said():
                mine = [s for m in diag for s in m.status if s.name == '/qos/compensator']
                if not mine:
                    return False
                kv = {v.key: v.value for v in mine[-1].values}
                return ('cannot match' in mine[-1].message
                        and 'cannot match' in kv.get('trajectory_in', ''))
            assert c.spin_until(said, TIMEOUT), (node_log(proc), diag[-1:] and diag[-1])
            st = [s for m in diag for s in m.status if s.name == '/qos/compensator'][-1]
            assert st.message.startswith('no calibration yet') and \
                'transient_local asked: Volatile publisher and transient local ' \
                'subscription' in st.message, st.message
            kv = {v.key: v.value for v in st.values}
            assert 'best effort, volatile offered, reliable, volatile asked' in \
                kv['trajectory_in'], kv
    finally:
        assert stop(proc) == 0, node_log(proc)[-2000:]
