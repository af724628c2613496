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
        rows += [list(qq) + list(yy / 1000.0) + [station, 'stationing' if i < 4 else 'check']
                 for i, (qq, yy) in enumerate(zip(q, y))]
    table = tmp_path / 'tilted.csv'
    with open(table, 'w', newline='') as f:
        csv.writer(f).writerows([names + ['x', 'y', 'z', 'station', 'role']] + rows)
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
    capsys.readouterr()
    assert main(['verify', str(result), str(table), '--gravity-from-frame']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--gravity-from-frame needs --register' in err[0]
