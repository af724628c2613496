"""
A robot that stands tilted: its load blocks under the gravity a levelled frame says.

The registration puts the model's load blocks under the gravity the
levelled instrument's frame says (``register(..., gravity='frame')``, ``rvcal verify
--register ... --gravity-from-frame``), or an accelerometer's; a tilted column bends under
its load's part across it too. Simulated, no ROS.
"""
from __future__ import annotations

import csv

import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main
from rvcal_ros.estimation.register import frame_gravity, register, with_gravity
from rvcal_ros.geometry import matrix_to_rpy_deg, rpy_deg_to_matrix
from rvcal_ros.measurement import measurement_of
from rvcal_ros.model.kinematics import forward
from rvcal_ros.model.robot import model_from_yaml
from test_compliance_all_joints import check_jacobians, compliant
from test_urdf_mimic import poses

FRAME = ('frame.x', 'frame.y', 'frame.z', 'frame.roll', 'frame.pitch', 'frame.yaw')


def levelled(model, roll: float, pitch: float, yaw: float = 30.0, t=(2000.0, -800.0, 300.0)):
    """Return ``model`` seen by a levelled instrument with the base tilted (roll, pitch)."""
    R = rpy_deg_to_matrix(0.0, 0.0, yaw) @ rpy_deg_to_matrix(roll, pitch, 0.0)
    m = model.with_values(dict(zip(FRAME, list(t) + list(matrix_to_rpy_deg(R)))))
    return with_gravity(m, R.T @ np.array([0.0, 0.0, -9.81])), R


def test_a_tilted_load_bends_the_column_with_exact_jacobians():
    """The load's part across a tilted column: a further bend, Jacobians still match."""
    model, _ = compliant(bend=0.05)
    g = rpy_deg_to_matrix(4.0, -3.0, 0.0).T @ np.array([0.0, 0.0, -9.81])
    tilted = with_gravity(model, g)
    assert tilted.bending.load is not None and tilted.compliance.gravity == pytest.approx(g)
    q = poses(model, 8, seed=2)
    assert np.abs(forward(tilted, q, False).E - forward(model, q, False).E).max() > 0.05
    check_jacobians(tilted, qtol=1e-4)
    # the file keeps the load's gravity; a level one is no load_gravity at all
    again = model_from_yaml(tilted.to_yaml())
    assert again.bending.load == pytest.approx(g)
    assert np.abs(forward(again, q, False).E - forward(tilted, q, False).E).max() < 1e-9
    level = with_gravity(model, [0.0, 0.0, -9.81])
    assert level.bending.load is None
    assert np.abs(forward(level, q, False).E - forward(model, q, False).E).max() == 0.0


def test_the_registration_follows_the_gravity_of_a_levelled_frame():
    """
    Tilted 5 deg: a fixed gravity errs, one following the registered frame does not.

    With the base's gravity fixed the judged points err; following the registered frame
    (or given an accelerometer's gravity) they are the truth's.
    """
    model, _ = compliant(bend=0.05)
    cal = model.with_values({n: 0.0 for n in FRAME})
    truth, R = levelled(cal, 3.0, 4.0)
    kind = measurement_of(truth)
    q = poses(model, 30, seed=3)
    y = kind.predict(truth, q)
    reg_q, reg_y, judged = q[:6], y[:6], slice(6, None)
    fixed = register(cal, reg_q, values=reg_y)
    err_fixed = np.linalg.norm(kind.predict(fixed.model, q[judged]) - y[judged], axis=1)
    assert err_fixed.max() > 0.05                       # what the fixed gravity loses
    follow = register(cal, reg_q, values=reg_y, gravity='frame')
    err = np.linalg.norm(kind.predict(follow.model, q[judged]) - y[judged], axis=1)
    assert err.max() < 1e-5 and follow.iterations > 1
    assert follow.gravity == pytest.approx(R.T @ np.array([0.0, 0.0, -9.81]), abs=1e-6)
    assert frame_gravity(follow.model) == pytest.approx(follow.gravity, abs=1e-6)
    accel = register(cal, reg_q, values=reg_y, gravity=R.T @ np.array([0.0, 0.0, -9.81]))
    assert np.abs(kind.predict(accel.model, q[judged]) - y[judged]).max() < 1e-5


def test_a_gravity_that_is_no_direction_is_refused():
    from rvcal_ros.errors import ModelError
    from rvcal_ros.model import model_from_dict
    model, d = compliant(bend=0.05)
    d['column_bending']['load_gravity'] = [0.0, 0.0, 0.0]
    with pytest.raises(ModelError, match='load_gravity must not be zero'):
        model_from_dict(d, '<zero>')
    with pytest.raises(ValueError, match='not a direction'):
        with_gravity(model, [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="give None, 'frame' or a vector"):
        register(model, poses(model, 6), values=np.zeros((6, 3)), gravity='down')


def test_verify_per_station_with_the_gravity_from_the_frame(tmp_path, capsys):
    """
    Verify a table per station with ``--gravity-from-frame``.

    ``rvcal verify RESULT TABLE --register role=stationing --register-per station
    --gravity-from-frame``: two stations of a robot tilted 4 deg, four stationing points
    each; the figures and VERIFY.yaml's gravity per station.
    """
    model, d = compliant(bend=0.05)
    cal = model.with_values({n: 0.0 for n in FRAME})
    rng = np.random.default_rng(5)
    rows = []
    names = list(model.joint_names)
    for station, (roll, pitch, yaw) in {'A': (0.0, 4.0, 20.0), 'B': (4.0, 0.0, -60.0)}.items():
        truth, _ = levelled(cal, roll, pitch, yaw)
        q = poses(model, 16, seed=int(rng.integers(100)))
        y = measurement_of(truth).predict(truth, q)
        acc = -truth.compliance.gravity + rng.normal(0.0, 0.002, (len(q), 3))
        rows += [list(qq) + list(yy / 1000.0) + [station, 'stationing' if i < 4 else 'check']
                 + list(aa) for i, (qq, yy, aa) in enumerate(zip(q, y, acc))]
    table = tmp_path / 'tilted.csv'
    with open(table, 'w', newline='') as f:
        csv.writer(f).writerows([names + ['x', 'y', 'z', 'station', 'role', 'ax', 'ay', 'az']]
                                + rows)
    # a calibration result of the level robot: simulate, calibrate, then judge the table
    mfile = tmp_path / 'model.yaml'
    mfile.write_text(cal.to_yaml())
    sim, result = tmp_path / 'cal.csv', tmp_path / 'r.yaml'
    assert main(['simulate', '--model', str(mfile), '--true-model', str(mfile), '--out',
                 str(sim), '--poses', '40', '--seed', '2', '--rate', '20',
                 '--hold', '0.5']) == 0
    assert main(['calibrate', str(sim), '--model', str(mfile), '--out', str(result)]) == 0
    base = ['verify', str(result), str(table), '--register', 'role=stationing',
            '--register-per', 'station']
    fixed, follow = tmp_path / 'fixed.yaml', tmp_path / 'follow.yaml'
    assert main(base + ['--out', str(fixed)]) == 0
    assert main(base + ['--gravity-from-frame', '--out', str(follow)]) == 0
    a, b = yaml.safe_load(open(fixed))['all'], yaml.safe_load(open(follow))['all']
    assert b['poses'] == a['poses'] == 24
    assert b['rms_mm'] < 0.5 * a['rms_mm'], (a['rms_mm'], b['rms_mm'])
    assert a['rms_mm'] > 0.3 and b['rms_mm'] < 0.1       # 0.50 and 0.017 mm when written
    groups = yaml.safe_load(open(follow))['sessions'][0]['registered']['groups']
    assert groups['A']['tilt_deg'] == pytest.approx(4.0, abs=0.2)
    assert groups['B']['tilt_deg'] == pytest.approx(4.0, abs=0.2)
    assert 'gravity' not in yaml.safe_load(open(fixed))['sessions'][0]['registered'][
        'groups']['A']
    # the base accelerometer's columns instead: the same figure within its noise
    accel = tmp_path / 'accel.yaml'
    assert main(base + ['--gravity-columns', 'ax,ay,az', '--out', str(accel)]) == 0
    c = yaml.safe_load(open(accel))
    assert c['all']['rms_mm'] < 0.1
    assert c['sessions'][0]['registered']['groups']['B']['tilt_deg'] == pytest.approx(
        4.0, abs=0.05)
    for args, why in ((['--gravity-from-frame'], '--gravity-from-frame needs --register'),
                      (['--gravity-columns', 'ax,ay,az'], '--gravity-columns needs'),
                      (base[3:] + ['--gravity-columns', 'ax,ay'], 'give three columns'),
                      (base[3:] + ['--gravity-columns', 'ax,ay,aw'], "no column 'aw'"),
                      (base[3:] + ['--gravity-columns', 'ax,ay,x'], 'not an accelerometer'),
                      (base[3:] + ['--gravity-columns', 'ax,ay,az', '--gravity-from-frame'],
                       'give one')):
        capsys.readouterr()
        assert main(['verify', str(result), str(table)] + args) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert why in err[-1] and 'Traceback' not in '\n'.join(err), (args, err)


def _tilted_session(n=60, seed=3, roll=2.0, pitch=-5.5):
    """Return (the nominal model, the truth levelled and tilted, its R, q, prism)."""
    model, d = compliant(bend=0.05)
    truth, R = levelled(model.with_values({n: 0.0 for n in FRAME}), roll, pitch)
    nominal = model.with_values({n: 0.0 for n in model.compliance_names})
    q = poses(model, n, seed=seed)
    y = measurement_of(truth).predict(truth, q)
    y = y + np.random.default_rng(seed).normal(0.0, 0.01, y.shape)
    return nominal, truth, R, q, y


def test_a_calibration_of_a_tilted_robot_takes_the_gravity_from_its_frame():
    """A robot calibrated standing tilted 6 deg: with the fitted frame's gravity it fits."""
    from rvcal_ros.estimation.calibrate import calibrate
    from rvcal_ros.estimation.register import levelled as level
    nominal, truth, R, q, y = _tilted_session()
    fixed = calibrate(nominal, q, values=y)
    model, g = level(nominal, q, values=y)
    assert g == pytest.approx(R.T @ np.array([0.0, 0.0, -9.81]), abs=1e-3)   # 1e-4 rad
    assert model.compliance.gravity == pytest.approx(g) and model.bending.load is not None
    res = calibrate(model, q, values=y)
    rms = [float(np.sqrt(np.mean(np.sum(r.residual_after.reshape(len(q), -1) ** 2,
                                        axis=1)))) for r in (fixed, res)]
    assert rms[1] < 0.04 < 0.2 < rms[0], rms          # 0.021 and 0.34 mm when written
    for n in ('j2.compliance', 'j3.compliance', 'lift.bending'):
        assert res.calibrated.get(n) == pytest.approx(truth.get(n), rel=0.05), n


def test_rvcal_calibrate_gravity_from_frame_keeps_the_gravity_in_the_result(tmp_path, capsys):
    """``rvcal calibrate --gravity-from-frame``: the result's model is under that gravity."""
    from rvcal_ros.output.verify import Verifier
    nominal, truth, R, q, y = _tilted_session()
    mfile, table = tmp_path / 'model.yaml', tmp_path / 'tilted.csv'
    mfile.write_text(nominal.to_yaml())
    with open(table, 'w', newline='') as f:
        csv.writer(f).writerows([list(nominal.joint_names) + ['x', 'y', 'z']]
                                + [list(a) + list(b / 1000.0) for a, b in zip(q, y)])
    out = {}
    for flag in ([], ['--gravity-from-frame']):
        result = tmp_path / f'r{len(flag)}.yaml'
        capsys.readouterr()
        assert main(['calibrate', str(table), '--model', str(mfile), '--out', str(result),
                     '--no-advice'] + flag) == 0
        err = capsys.readouterr().err
        out[bool(flag)] = Verifier(yaml.safe_load(open(result)), str(result)).calibrated
        assert ('gravity from the fitted frame' in err) is bool(flag)
    g = R.T @ np.array([0.0, 0.0, -9.81])
    assert out[True].compliance.gravity == pytest.approx(g, abs=1e-3)
    assert out[True].bending.load == pytest.approx(g, abs=1e-3)
    assert out[False].compliance.gravity == pytest.approx([0.0, 0.0, -9.81])
    assert out[True].get('j3.compliance') == pytest.approx(truth.get('j3.compliance'),
                                                           rel=0.05)
    capsys.readouterr()
    assert main(['calibrate', '--gravity-from-frame', '--model', str(mfile)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'offline calibrate' in err[0], err
