"""
The pose measurement type (a 6-DoF tracker probe): its rows, its fit, its bad input.

Judged against independent computations: finite differences of the rows, scipy's
Rotation for the orientation residual, a numpy forward kinematics of the tip frame.
"""
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from rvcal_ros.bag import SessionWriter
from rvcal_ros.errors import CalibrationError
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.estimation.residual import rows
from rvcal_ros.measurement import TYPES, measurement_of
from rvcal_ros.model import load_model, model_from_dict
from rvcal_ros.model.kinematics import forward
from rvcal_ros.simulate import simulate_session

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
FRAME = ('x', 'y', 'z', 'roll', 'pitch', 'yaw')


def pose_model(frame=None, tool_rpy=(0.0, 0.0, 0.0), free=None, sigma_mm=0.05,
               sigma_deg=0.02):
    """Return the paper robot measured by a pose instrument."""
    m = load_model(PAPER)
    d = m.to_dict()
    for k in ('pivot', 'bar_length', 'bars', 'setups', 'cups'):
        d.pop(k, None)
    d['uncertainty'] = {}
    d['tool'].update(dict(zip(('roll', 'pitch', 'yaw'), tool_rpy)))
    d['measurement'] = {'type': 'pose', 'sigma_mm': sigma_mm, 'sigma_deg': sigma_deg,
                        'frame': 'auto' if frame is None else dict(zip(FRAME, frame))}
    robot = [n for n in m.free if m.layout.param(n).group in ('joint', 'tool')
             and n != 'J1.theta_offset']
    d['free'] = robot + ['tool.roll', 'tool.pitch', 'tool.yaw'] if free is None else free
    return model_from_dict(d, 'paper_pose')


def _fd(model, q, V, vec, i=None, j=None, h=1e-6):
    def r(qq, vv):
        return rows(model, qq, vv, False, values=V).r
    if i is not None:
        a, b = vec.copy(), vec.copy()
        a[i] += h
        b[i] -= h
        return (r(q, a) - r(q, b)) / (2 * h)
    a, b = q.copy(), q.copy()
    a[:, j] += h
    b[:, j] -= h
    return (r(a, vec) - r(b, vec)) / (2 * h)


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_the_six_rows_and_their_jacobians_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    frame = list(rng.uniform(-500, 500, 3)) + list(rng.uniform(-60, 60, 3))
    model = pose_model(frame, tool_rpy=rng.uniform(-40, 40, 3), free='auto')
    lim = model.q_limits
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(5, model.n_joints))
    kind = measurement_of(model)
    true = kind.predict(model, q)
    # measured: off the prediction by up to a few mm and a few degrees
    off = Rotation.from_rotvec(rng.normal(0, 0.05, (len(q), 3)))
    V = np.concatenate([true[:, :3] + rng.normal(0, 2.0, (len(q), 3)),
                        (Rotation.from_quat(true[:, 3:]) * off).as_quat()], axis=1)
    vec = model.vector.copy()
    res = rows(model, q, vec, values=V)
    assert res.r.shape == (len(q), 6)
    scale = max(1.0, float(np.max(np.abs(res.dr_dp))))
    for i in range(len(vec)):
        fd = _fd(model, q, V, vec, i=i)
        assert np.allclose(res.dr_dp[:, :, i], fd, atol=2e-6 * scale), model.layout.names[i]
    for j in range(model.n_joints):
        fd = _fd(model, q, V, vec, j=j, h=1e-7)
        assert np.allclose(res.dr_dq[:, :, j], fd, atol=1e-4 * scale, rtol=1e-6), j
    idx = rng.choice(len(vec), size=6, replace=False)
    part = rows(model, q, vec, values=V, columns=idx)
    assert np.array_equal(part.dr_dp[:, :, idx], res.dr_dp[:, :, idx])


def test_the_residual_is_the_rotation_vector_of_measured_inverse_predicted():
    """Orientation rows against scipy, the tip frame against a numpy DH walk."""
    rng = np.random.default_rng(4)
    frame = [100.0, -200.0, 50.0, 10.0, -20.0, 30.0]
    model = pose_model(frame, tool_rpy=(5.0, -10.0, 15.0), free='auto')
    q = rng.uniform(-0.5, 0.5, size=(4, model.n_joints))
    # the tip frame by a modified-DH walk written here: Rx(alpha) Tx(a) Rz(theta) Tz(d)
    Rs = []
    for qi in q:
        T = np.eye(4)
        for k, j in enumerate(model.joint_names):
            al, a, d = (np.radians(model.get(f'{j}.alpha')), model.get(f'{j}.a'),
                        model.get(f'{j}.d'))
            th = qi[k] + np.radians(model.get(f'{j}.theta_offset'))
            Rx = Rotation.from_euler('x', al).as_matrix()
            Rz = Rotation.from_euler('z', th).as_matrix()
            A = np.eye(4)
            A[:3, :3] = Rx @ Rz
            A[:3, 3] = [a, -np.sin(al) * d, np.cos(al) * d]
            T = T @ A
        Rs.append(T[:3, :3])
    assert np.allclose(np.array(Rs), forward(model, q, jacobians=False).R_end, atol=1e-9)
    R_f = Rotation.from_euler('xyz', frame[3:], degrees=True).as_matrix()   # URDF rpy
    R_t = Rotation.from_euler('xyz', [5.0, -10.0, 15.0], degrees=True).as_matrix()
    R_m = Rotation.from_rotvec(rng.normal(0, 0.1, (len(q), 3))).as_matrix()
    V = np.concatenate([np.zeros((len(q), 3)), Rotation.from_matrix(R_m).as_quat()], axis=1)
    r = rows(model, q, model.vector, False, values=V).r
    want = Rotation.from_matrix(np.swapaxes(R_m, 1, 2) @ (R_f @ np.array(Rs) @ R_t))
    scale = 0.05 / 0.02                     # sigma_mm / sigma_deg: the orientation's weight
    assert np.allclose(r[:, 3:], want.as_rotvec(degrees=True) * scale, atol=1e-9)


def test_a_simulated_pose_session_calibrates_back_to_its_true_model():
    m = pose_model()
    sim = simulate_session(m, 40, seed=3, rate_hz=50, hold_s=1.0)
    res = calibrate(m, sim.hold_means(), values=sim.values)
    assert not res.rejected
    for name, sd in res.std.items():
        err = res.calibrated.get(name) - sim.truth.get(name)
        assert abs(err) < 5.0 * sd + 1e-9, (name, err, sd)
    # the probe's orientation on the tip came from nowhere (frame: auto): found
    for c in ('roll', 'pitch', 'yaw'):
        assert abs(res.calibrated.get(f'tool.{c}') - sim.truth.get(f'tool.{c}')) < 0.05
    assert 0.6 < res.sigma_scale < 1.5


def test_a_pose_model_file_round_trips_sigma_deg_and_the_tool_orientation():
    m = pose_model(frame=[1, 2, 3, 4, 5, 6], tool_rpy=(7.0, 8.0, 9.0))
    d = m.to_dict()
    assert d['measurement']['sigma_deg'] == 0.02
    assert d['tool'] == {'x': 0.0, 'y': 0.0, 'z': m.get('tool.z'), 'roll': 7.0,
                         'pitch': 8.0, 'yaw': 9.0}
    back = model_from_dict(d, 'again')
    assert np.array_equal(back.vector, m.vector)
    assert back.measurement == m.measurement
    d['measurement'].pop('sigma_deg')
    with pytest.raises(Exception, match='measurement.sigma_deg is required'):
        model_from_dict(d, 'no sigma_deg')


@pytest.mark.parametrize('quat, words', [
    ((0.0, 0.0, 0.0, 0.5), r'pose 2 is not a unit quaternion \(\|q\| = 0.5;'),
    ((np.nan, 0.0, 0.0, 1.0), 'measured values of pose 2 are NaN or infinite')])
def test_a_malformed_orientation_is_refused_in_one_line(quat, words):
    m = pose_model()
    sim = simulate_session(m, 12, seed=1, rate_hz=50, hold_s=1.0)
    V = sim.values.copy()
    V[2, 3:] = quat
    with pytest.raises(CalibrationError, match=words) as e:
        calibrate(m, sim.hold_means(), values=V)
    assert '\n' not in str(e.value)


def test_a_malformed_posestamped_is_skipped_and_counted_by_the_log_reader(tmp_path):
    """The wire side: a NaN and a non-unit quaternion are not readings."""
    from rvcal_ros.bag.measurements import read_measurements
    kind = TYPES['pose']
    good = (0.1, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0)
    path = tmp_path / 'p.mcap'
    with SessionWriter(path) as w:
        w.add_topic('/instrument/pose', kind.message_type)
        for i, fields in enumerate([good, good[:3] + (0.0, 0.0, 0.0, 0.5),
                                    good[:3] + (np.nan, 0.0, 0.0, 1.0), good]):
            data = kind.encode(1000 + i, kind.values_of(fields), 'tracker')
            w.write('/instrument/pose', data, 1000 + i, 1000 + i)
    s = read_measurements(path, '/instrument/pose', kind)
    assert s.skipped == {'malformed': 1, 'nan_or_inf': 1}
    assert np.allclose(s.values, [[100.0, 200.0, 300.0, 0, 0, 0, 1]] * 2)
    assert kind.problem(kind.values_of(good[:3] + (0.0, 0.0, 0.0, 0.5))) == \
        'a non-unit quaternion (|q| = 0.5)'


def test_the_cdr_of_a_posestamped_is_rclpys():
    pytest.importorskip('rclpy')
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message
    kind = TYPES['pose']
    data = kind.encode(3_000_000_004, [100.0, -200.0, 300.0, 0.0, 0.6, 0.0, 0.8], 'mocap')
    msg = deserialize_message(data, PoseStamped)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (3, 4)
    assert msg.header.frame_id == 'mocap'
    assert (msg.pose.position.x, msg.pose.position.y, msg.pose.position.z) == (0.1, -0.2, 0.3)
    o = msg.pose.orientation
    assert (o.x, o.y, o.z, o.w) == (0.0, 0.6, 0.0, 0.8)
    back = kind.decode(data)
    assert back.stamp_ns == 3_000_000_004 and back.frame_id == 'mocap'
    assert np.allclose(back.value, [100.0, -200.0, 300.0, 0.0, 0.6, 0.0, 0.8])


def test_a_still_window_averages_the_orientation_sign_aligned():
    kind = TYPES['pose']
    q = Rotation.from_euler('z', [9.0, 10.0, 11.0], degrees=True).as_quat()
    q[1] = -q[1]                                   # the same orientation, other sign
    v = np.concatenate([np.ones((3, 3)), q], axis=1)
    mean = kind.mean(v)
    want = Rotation.from_euler('z', 10.0, degrees=True).as_quat()
    assert np.allclose(np.abs(mean[3:] @ want), 1.0, atol=1e-9)
    assert kind.motion(v) == (0.0, 0.0)             # judged on the positions
