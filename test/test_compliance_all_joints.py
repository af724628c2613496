"""
``compliance:`` for every joint type: prismatic joints, mimic chains, and with a column's bend.

A prismatic joint gives along its axis under the weight it carries (mm/N); a joint that
drives mimic segments carries their loads through the multipliers and its compliance
moves them all; a column that bends may have compliant joints too. Analytic Jacobians
against finite differences, the loads against the physics, the model file round trip, a
simulated compliant column calibrated back.
"""
from __future__ import annotations

import numpy as np
import pytest

from rvcal_ros.errors import ModelError
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.model import model_from_dict
from rvcal_ros.model.kinematics import forward, gravity_torques
from rvcal_ros.model.robot import model_from_yaml
from rvcal_ros.simulate import perturb, simulate_session
from test_urdf_mimic import ROBOTS, column_urdf, point_model, poses
from urdf_helpers import joint_xml, robot_xml

BODIES = {'stage0_joint': {'mass': 30.0, 'com': [0, 0, 500]},
          'stage1_joint': {'mass': 20.0, 'com': [0, 0, 400]},
          'j1': {'mass': 8.0, 'com': [0, 0, 80]}, 'j2': {'mass': 6.0, 'com': [300, 0, 0]},
          'j3': {'mass': 4.0, 'com': [150, 0, 0]}}
PAL_BODIES = {'j2': {'mass': 10.0, 'com': [0, 0, 500]}, 'j3': {'mass': 8.0, 'com': [500, 0, 0]},
              'j_elbow': {'mass': 5.0, 'com': [600, 0, 0]},
              'j4': {'mass': 2.0, 'com': [0, 0, -100]}}


def compliant(robot='column2', joints=None, bend=None, bodies=None):
    _, d = point_model(ROBOTS[robot][0]())
    d['compliance'] = {'joints': joints or {'lift': 0.002, 'j1': 0.01, 'j2': 0.02, 'j3': 0.03},
                       'gravity': [0.0, 0.0, -9.81],
                       'bodies': bodies or (BODIES if robot == 'column2' else PAL_BODIES)}
    if bend is not None:
        d['column_bending'] = {'joint': 'lift', 'at': 'top', 'value': bend}
    return model_from_dict(d, '<compliant>'), d


def check_jacobians(model, seed=4, qtol=1e-6):
    rng = np.random.default_rng(seed)
    q = poses(model, 5, seed=seed + 2)
    kin = forward(model, q)
    dp, dq = kin.jacobians()
    for i in range(len(model.vector)):
        v = model.vector.copy()
        h = 1e-6 if model.layout.names[i].endswith('compliance') else 1e-5
        v[i] += h
        ep = forward(model, q, False, vector=v).E
        v[i] -= 2 * h
        fd = (ep - forward(model, q, False, vector=v).E) / (2 * h)
        assert np.abs(fd - dp[:, :, i]).max() < 1e-4 * max(1.0, np.abs(fd).max()), \
            model.layout.names[i]
    for j in range(model.n_joints):
        qp, qm = q.copy(), q.copy()
        qp[:, j] += 1e-7
        qm[:, j] -= 1e-7
        fd = (forward(model, qp, False).E - forward(model, qm, False).E) / 2e-7
        assert np.abs(fd - dq[:, :, j]).max() < qtol * np.abs(fd).max(), model.joint_names[j]
    u = rng.normal(size=(len(q), 3))
    pp, pq = kin.project(u)
    assert np.allclose(pq, np.einsum('nkj,nk->nj', dq, u), atol=1e-8)
    assert np.allclose(pp, np.einsum('nkp,nk->np', dp, u), atol=1e-8)


@pytest.mark.parametrize('robot', ['column2', 'palletizer'])
def test_load_derivatives_match_finite_differences(robot):
    joints = None if robot == 'column2' else {'j2': 0.02, 'j_elbow': 0.01}
    model, _ = compliant(robot, joints)
    q = poses(model, 5, seed=3)
    _, d = gravity_torques(model, q)
    for k in range(model.n_joints):
        qp, qm = q.copy(), q.copy()
        qp[:, k] += 1e-6
        qm[:, k] -= 1e-6
        fd = (gravity_torques(model, qp, False)[0] - gravity_torques(model, qm, False)[0]) / 2e-6
        assert np.abs(fd - d[:, :, k]).max() < 1e-5 * max(1.0, np.abs(fd).max())


def test_a_prismatic_column_gives_under_the_weight_it_carries():
    model, _ = compliant(joints={'lift': 0.002})
    q = poses(model, 6, seed=1)
    F, _ = gravity_torques(model, q, False)
    total = sum(b['mass'] for b in BODIES.values())
    # each stage carries what is above it, times its multiplier 1/2: the weight of the
    # second stage and the arm, half of it, and of all, half of it
    want = -9.81 * 0.5 * (total + (total - BODIES['stage0_joint']['mass']))
    assert np.allclose(F[:, 0], want)
    stiff = model.with_values({'lift.compliance': 0.0})
    dz = forward(model, q, False).E[:, 2] - forward(stiff, q, False).E[:, 2]
    assert np.allclose(dz, 0.002 * want)          # mm/N x N along the column (+z)


@pytest.mark.parametrize('robot', ['column2', 'palletizer'])
def test_compliance_jacobians_on_mimic_chains(robot):
    joints = None if robot == 'column2' else {'j2': 0.02, 'j_elbow': 0.01, 'j4': 0.05}
    model, _ = compliant(robot, joints)
    check_jacobians(model)


def test_compliance_and_bending_together():
    model, _ = compliant(bend=0.05)
    assert model.bending is not None and model.compliance is not None
    flat, _ = compliant(bend=0.0)
    q = poses(model, 8, seed=2)
    assert np.abs(forward(model, q, False).E - forward(flat, q, False).E).max() > 0.5
    check_jacobians(model, qtol=1e-4)      # the bend's joint columns: first order in the tilt
    again = model_from_yaml(model.to_yaml())
    assert np.abs(forward(again, q, False).E - forward(model, q, False).E).max() < 1e-9
    assert again.unit('lift.compliance') == 'mm/N'
    geo = model.geometry_only()
    assert geo.compliance is None and geo.bending is None


def boom_model():
    """Return a telescoping boom on a pitching joint: its axial load changes with the pitch."""
    joints = [joint_xml('pitch', 'revolute', 'base', 'l1', (0, 0, 0.5), axis=(0, 1, 0),
                        limits=(-1.2, 1.2)),
              joint_xml('ext', 'prismatic', 'l1', 'l2', (0.2, 0, 0), axis=(1, 0, 0),
                        limits=(0.0, 0.8)),
              joint_xml('wrist', 'revolute', 'l2', 'tool', (0.3, 0, 0), axis=(0, 0, 1))]
    _, d = point_model(robot_xml(['base', 'l1', 'l2', 'tool'], joints, name='boom'))
    d['compliance'] = {'joints': {'pitch': 0.0, 'ext': 0.0},
                       'bodies': {'ext': {'mass': 40.0, 'com': [300, 0, 0]}}}
    return model_from_dict(d, '<boom>'), d


def test_a_simulated_compliant_boom_calibrates_back_and_a_column_aliases():
    model, d = boom_model()
    check_jacobians(model)
    truth = perturb(model, np.random.default_rng(3)).with_values(
        {'ext.compliance': 0.004, 'pitch.compliance': 0.03})
    sim = simulate_session(model, n_poses=80, seed=5, truth=truth)
    res = calibrate(model, sim.hold_means(), values=sim.values)
    assert res.calibrated.get('ext.compliance') == pytest.approx(0.004, abs=0.0008)
    assert res.calibrated.get('pitch.compliance') == pytest.approx(0.03, abs=0.005)
    # a vertical column always carries the same weight: its compliance is its offset's
    column, _ = compliant(joints={'lift': 0.0, 'j2': 0.0})
    sim = simulate_session(column, n_poses=40, seed=5)
    res = calibrate(column, sim.hold_means(), values=sim.values)
    assert 'lift.compliance' not in res.ident.estimated
    assert 'j2.compliance' in res.ident.estimated


def test_a_mimic_joint_is_not_a_compliance_joint():
    _, d = point_model(column_urdf(2))
    d['compliance'] = {'joints': ['stage0_joint'], 'bodies': BODIES}
    with pytest.raises(ModelError, match='a mimic joint bends with its source'):
        model_from_dict(d, '<bad>')
    d['compliance'] = {'joints': ['lift'], 'bodies': {'lift': {'mass': 1.0}}}
    with pytest.raises(ModelError, match='an off-chain joint carries no body'):
        model_from_dict(d, '<bad>')


def backlash_model(values=None, robot='column2', **extra):
    _, d = point_model(ROBOTS[robot][0]())
    d['compliance'] = {'joints': [], 'gravity': [0.0, 0.0, -9.81],
                       'bodies': BODIES if robot == 'column2' else PAL_BODIES}
    d['backlash'] = dict({'joints': values or {'j1': 0.05, 'j2': 0.1, 'j3': 0.08},
                          'width': 2.0}, **extra)
    return model_from_dict(d, '<backlash>'), d


def test_backlash_shifts_each_joint_by_half_its_play_toward_the_load():
    model, _ = backlash_model()
    tight = model.with_values({'j1.backlash': 0.0, 'j2.backlash': 0.0, 'j3.backlash': 0.0})
    q = poses(model, 30, seed=2)
    F, _ = gravity_torques(model, q, False)
    big = np.abs(F[:, 2]) > 20.0                 # j2: the flank the load pushes it to
    assert big.sum() > 5
    for i in np.flatnonzero(big)[:5]:
        qq = q[i:i + 1].copy()
        qq[0, 2] += 0.5 * np.radians(0.1) * np.sign(F[i, 2])
        for j, n in ((1, 'j1'), (3, 'j3')):
            qq[0, j] += 0.5 * np.radians(model.get(f'{n}.backlash')) * np.tanh(F[i, j] / 2.0)
        assert np.allclose(forward(model, q[i:i + 1], False).E, forward(tight, qq, False).E,
                           atol=1e-6)
    check_jacobians(model)
    both, _ = compliant(bend=0.05)
    d = both.to_dict()
    d['backlash'] = {'joints': {'lift': 0.3, 'j2': 0.1}}
    check_jacobians(model_from_dict(d, '<all>'), qtol=1e-4)


def test_backlash_round_trips_is_dropped_by_geometry_only_and_calibrates_back():
    model, d = backlash_model({'j2': 0.0, 'j3': 0.0})
    again = model_from_yaml(model.with_values({'j2.backlash': 0.2}).to_yaml())
    assert again.get('j2.backlash') == 0.2 and again.compliance.width == 2.0
    assert again.unit('j2.backlash') == 'deg'
    assert 'j2.backlash' in model.free                 # free by itself, as a compliance
    assert 'j2.backlash' not in model.geometry_only().layout.names
    truth = perturb(model, np.random.default_rng(3)).with_values(
        {'j2.backlash': 0.15, 'j3.backlash': 0.1})
    sim = simulate_session(model, n_poses=80, seed=5, truth=truth)
    res = calibrate(model, sim.hold_means(), values=sim.values)
    assert res.calibrated.get('j2.backlash') == pytest.approx(0.15, abs=0.03)
    assert res.calibrated.get('j3.backlash') == pytest.approx(0.1, abs=0.03)


@pytest.mark.parametrize('block, words', [
    ({'joints': ['nope']}, 'not a measured joint'),
    ({'joints': ['stage0_joint']}, 'not a measured joint'),
    ({'joints': 'auto', 'width': 0}, 'width must be positive'),
    ({'joints': 'auto', 'play': 1}, 'backlash must be a mapping'),
    ({'joints': 3}, 'backlash.joints must be'),
])
def test_bad_backlash_blocks_are_refused(block, words):
    _, d = point_model(column_urdf(2))
    d['compliance'] = {'joints': [], 'bodies': BODIES}
    d['backlash'] = block
    with pytest.raises(ModelError, match=words):
        model_from_dict(d, '<bad>')
    d.pop('compliance')
    d['backlash'] = {'joints': 'auto'}
    with pytest.raises(ModelError, match='backlash needs a compliance block'):
        model_from_dict(d, '<bad>')


def test_import_compliance_on_a_mimic_chain_writes_bodies_per_segment(tmp_path, capsys):
    from urdf_helpers import run_cli
    text = column_urdf(2)
    for link, mass in (('stage0', 30.0), ('stage1', 20.0), ('l1', 8.0), ('l2', 6.0),
                       ('tool', 4.0)):
        text = text.replace(f'<link name="{link}"/>', f'<link name="{link}"><inertial>'
                            f'<origin xyz="0.1 0 0.2"/><mass value="{mass}"/></inertial>'
                            f'</link>')
    urdf = tmp_path / 'column.urdf'
    urdf.write_text(text)
    rc, _, err = run_cli(['import', str(urdf), '--base', 'base', '--tip', 'tool', '--measure',
                          'point', '--ball', '10,-20,80', '--sigma-mm', '0.1', '--compliance',
                          '--out', str(tmp_path / 'm.yaml')], capsys)
    assert rc == 0, err
    model = model_from_yaml((tmp_path / 'm.yaml').read_text())
    c = model.compliance
    assert c.joints == ('j1', 'j2', 'j3')          # auto: the measured revolute joints
    assert c.segments == ('stage0_joint', 'stage1_joint', 'j1', 'j2', 'j3')
    assert list(c.mass) == [30.0, 20.0, 8.0, 6.0, 4.0]
