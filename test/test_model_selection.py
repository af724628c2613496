"""
Model selection that generalises: MAP priors, cross-validation, compliance under gravity.

The compliance model's torques against a hand computation, its Jacobians against finite
differences, its model file, ``rvcal import --compliance``'s lumped bodies against the
URDF's inertials, a compliant truth calibrated back, MAP against a plain fit on a
well-determined ball-bar calibration, and the cross-validated choice (deterministic,
reported).
"""
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rvcal_ros.cli import main as cli_main
from rvcal_ros.estimation.calibrate import Options, calibrate, fit
from rvcal_ros.estimation.estimator import estimator_for
from rvcal_ros.estimation.selection import PRIOR_SCALES, candidates
from rvcal_ros.model import ModelError, load_model, model_from_dict
from rvcal_ros.model.kinematics import forward, gravity_torques
from rvcal_ros.model.urdf import chain_bodies, chain_of, parse_urdf
from rvcal_ros.output.result import format_table, result_to_dict
from rvcal_ros.simulate import (Unmodelled, hold_captures, perturb, point_mass_bodies,
                                simulate_session)

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / 'config'
G = 9.81


def planar(m1=2.0, a1=150.0, m2=3.0, a2=120.0, L1=300.0, L2=250.0, c=(0.0, 0.0)):
    """Return a two-joint arm in a vertical plane (axes along +y) with compliance."""
    d = {'rvcal_model': 1, 'name': 'planar', 'convention': 'urdf',
         'joints': [{'name': 'j1', 'type': 'revolute', 'xyz': [0, 0, 0], 'rpy': [0, 0, 0],
                     'axis': [0, 1, 0], 'limits': [-170, 170]},
                    {'name': 'j2', 'type': 'revolute', 'xyz': [L1, 0, 0], 'rpy': [0, 0, 0],
                     'axis': [0, 1, 0], 'limits': [-170, 170]}],
         'tool': {'x': L2, 'y': 0, 'z': 0}, 'pivot': {'x': 300, 'y': 0, 'z': 300},
         'bar_length': 400.0, 'free': 'auto',
         'compliance': {'joints': {'j1': c[0], 'j2': c[1]}, 'gravity': [0, 0, -G],
                        'bodies': {'j1': {'mass': m1, 'com': [a1, 0, 0]},
                                   'j2': {'mass': m2, 'com': [a2, 0, 0]}}}}
    return model_from_dict(d, 'planar.yaml')


def test_gravity_torques_of_a_planar_arm_by_hand():
    """tau1 = g (m1 a1 cos t1 + m2 (L1 cos t1 + a2 cos(t1 + t2))), tau2 = g m2 a2 cos(t1 + t2)."""
    m = planar()
    rng = np.random.default_rng(0)
    q = rng.uniform(-2.5, 2.5, (20, 2))
    tau, _ = gravity_torques(m, q)
    t1, t12 = q[:, 0], q[:, 0] + q[:, 1]
    # a rotation about +y takes x towards -z: a body at x = a sits at a cos t, a lever g
    want1 = G * (2.0 * 0.150 * np.cos(t1) + 3.0 * (0.300 * np.cos(t1) + 0.120 * np.cos(t12)))
    want2 = G * 3.0 * 0.120 * np.cos(t12)
    assert np.allclose(tau[:, 0], want1, atol=1e-12)
    assert np.allclose(tau[:, 1], want2, atol=1e-12)


def test_compliance_bends_the_joint_by_c_tau():
    """The tool point of the compliant arm is the rigid arm's at theta + c tau (deg/(N m))."""
    c = (0.3, -0.7)
    m = planar(c=c)
    rigid = planar()
    q = np.array([[0.3, -0.4], [1.2, 0.5], [-0.8, 2.0]])
    tau, _ = gravity_torques(m, q)
    q_eff = q + np.radians(np.array(c)) * tau
    assert np.allclose(forward(m, q).E, forward(rigid, q_eff).E, atol=1e-9)
    assert not np.allclose(forward(m, q).E, forward(rigid, q).E, atol=1e-3)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_compliance_jacobians_match_finite_differences(seed):
    """dE/dp (the compliance columns included) and dE/dq, a paper robot with compliance."""
    base = load_model(CONFIG / 'rv3aj_paper.yaml')
    d = base.to_dict()
    rng = np.random.default_rng(seed)
    d['compliance'] = {'joints': {j: float(rng.normal(0, 0.5)) for j in ('J2', 'J3', 'J4')},
                       'bodies': {j: {'mass': float(rng.uniform(0.5, 4)),
                                      'com': [float(x) for x in rng.normal(0, 50, 3)]}
                                  for j in base.joint_names}}
    m = model_from_dict(d)
    q = rng.uniform(-1.5, 1.5, (4, 5))
    dp, dq = forward(m, q).jacobians()
    h = 1e-6
    for i in range(len(m.vector)):
        v = m.vector.copy()
        v[i] += h
        e1 = forward(m, q, jacobians=False, vector=v).E
        v[i] -= 2 * h
        e0 = forward(m, q, jacobians=False, vector=v).E
        assert np.allclose((e1 - e0) / (2 * h), dp[:, :, i], atol=1e-5), m.layout.names[i]
    kin = forward(m, q)
    jp, jw = kin.joint_jacobian()
    assert np.allclose(jp, dq, rtol=1e-12, atol=1e-12)
    for j in range(5):
        qq = q.copy()
        qq[:, j] += h
        f1 = forward(m, qq, jacobians=False)
        qq[:, j] -= 2 * h
        f0 = forward(m, qq, jacobians=False)
        assert np.allclose((f1.E - f0.E) / (2 * h), dq[:, :, j], atol=1e-4), j
        W = (f1.R_end - f0.R_end) / (2 * h) @ kin.R_end.transpose(0, 2, 1)
        dw = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
        assert np.allclose(dw, jw[:, :, j], atol=1e-7), j
    pp, pq = forward(m, q).project(np.tile([[0.3, -0.2, 0.9]], (4, 1)))
    assert np.allclose(pp, np.einsum('k,nkp->np', [0.3, -0.2, 0.9], dp), atol=1e-9)


def test_compliance_model_file_round_trip_and_refusals():
    m = planar(c=(0.25, 0.5))
    assert m.compliance_names == ['j1.compliance', 'j2.compliance']
    assert set(m.compliance_names) <= set(m.free)
    assert m.unit('j1.compliance') == 'deg/Nm'
    back = model_from_dict(m.to_dict())
    assert back.get('j2.compliance') == 0.5
    assert np.allclose(back.compliance.mass, [2.0, 3.0])
    d = m.to_dict()
    bad = [({'joints': ['nope']}, 'not a moving joint'),
           ({'joints': 'auto', 'bodies': {'j1': {'mass': -1}}}, 'must not be negative'),
           ({'joints': 'auto', 'extra': 1}, 'unknown key compliance.extra'),
           ({'joints': 3}, 'compliance.joints must be'),
           # backlash refused a repeated joint; compliance took it silently (a dict's check)
           ({'joints': ['j1', 'j1']}, "lists 'j1' twice")]
    for block, why in bad:
        with pytest.raises(ModelError, match=why):
            model_from_dict({**d, 'compliance': block})
    torso = load_model(CONFIG / 'ur5e.yaml').to_dict()
    torso['joints'][1] = {**torso['joints'][1], 'type': 'prismatic', 'limits': [0, 300]}
    torso['joints'][1].pop('theta_offset', None)
    torso['joints'][1]['offset'] = 0.0
    # a prismatic joint's compliance is along its axis, mm/N (issue 21)
    m = model_from_dict({**torso, 'compliance': {'joints': [torso['joints'][1]['name']]}})
    assert m.unit(f"{torso['joints'][1]['name']}.compliance") == 'mm/N'
    with pytest.raises(ModelError, match='prior_scale'):
        model_from_dict({**d, 'prior_scale': -1})


URDF = '''<robot name="toy">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="0.1 0 0"/><mass value="2"/>
    <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="l1b"><inertial><origin xyz="0 0.2 0"/><mass value="1"/>
    <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="l2"><inertial><origin xyz="0 0 0.05"/><mass value="3"/>
    <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="finger"><inertial><origin xyz="0.01 0 0"/><mass value="0.5"/>
    <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/></inertial></link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="f1" type="fixed"><parent link="l1"/><child link="l1b"/>
    <origin xyz="0.3 0 0" rpy="0 0 1.5707963267948966"/></joint>
  <joint name="j2" type="revolute"><parent link="l1b"/><child link="l2"/>
    <origin xyz="0 0 0.1"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="grip" type="prismatic"><parent link="l2"/><child link="finger"/>
    <origin xyz="0 0 0.2"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.04" effort="1" velocity="1"/></joint>
  <joint name="t" type="fixed"><parent link="l2"/><child link="tip"/>
    <origin xyz="0 0 0.25"/></joint>
</robot>'''


def test_import_lumps_the_bodies_below_each_joint():
    """
    j1 carries l1 and, through the fixed f1, l1b; j2 carries l2 and the finger off the chain.

    COM in the joint's child frame, mm: l1b's (0, 0.2, 0) turned 90 deg about z and moved
    0.3 m along x is (0.1, 0, 0) from l1's (x: 0.3 - 0.2), so j1's is ((2 * 0.1 + 1 * 0.1)
    / 3, 0, 0) m; j2's is (0.5 * 0.01, 0, 3 * 0.05 + 0.5 * 0.2) / 3.5 m.
    """
    doc = parse_urdf(URDF, 'toy.urdf')
    bodies = chain_bodies(doc, chain_of(doc, 'base', 'tip'))
    assert bodies['j1']['mass'] == pytest.approx(3.0)
    assert np.allclose(bodies['j1']['com'], [100.0, 0.0, 0.0], atol=1e-9)
    assert bodies['j2']['mass'] == pytest.approx(3.5)
    assert np.allclose(bodies['j2']['com'], [5.0 / 3.5, 0.0, 250.0 / 3.5], atol=1e-9)


def test_rvcal_import_compliance_writes_a_loadable_block(tmp_path):
    out = tmp_path / 'ur.yaml'
    assert cli_main(['import', str(CONFIG / 'ur5e.urdf'), '--base', 'base_link', '--tip',
                     'tool0', '--ball', '0,0,100', '--pivot', '500,0,0', '--bar', '400',
                     '--compliance', '--out', str(out)]) == 0
    m = load_model(out)
    assert len(m.compliance.joints) == 6 and m.compliance.mass.sum() > 10
    assert all(n in m.free for n in m.compliance_names)
    toy = tmp_path / 'toy.urdf'
    toy.write_text(re.sub(r'<mass value="[0-9.]+"/>', '<mass value="0"/>', URDF))
    assert cli_main(['import', str(toy), '--base', 'base', '--tip', 'tip', '--ball', '0,0,0',
                     '--pivot', '1,0,0', '--bar', '100', '--compliance', '--out',
                     str(tmp_path / 'toy.yaml')]) == 2
    assert not (tmp_path / 'toy.yaml').exists()


def test_a_compliant_truth_calibrates_back_with_the_compliance_model():
    """Simulated compliance (point masses) leaves a floor; modelled, it is estimated."""
    base = load_model(CONFIG / 'rv3aj_paper.yaml')
    d = base.to_dict()
    d['compliance'] = {'joints': ['J2', 'J3', 'J4'], 'bodies': point_mass_bodies(base)}
    model = model_from_dict(d)
    un = Unmodelled(compliance=0.004)
    truth = perturb(base, np.random.default_rng(5))
    sim = simulate_session(base, 60, seed=5, truth=truth, rate_hz=50, hold_s=1.0,
                           unmodelled=un)
    q = hold_captures(sim)
    plain = calibrate(base, q)
    res = calibrate(model, q)
    assert plain.fit.regime == 'unexplained'
    assert res.fit.regime == 'consistent' and res.fit.floor_mm == 0.0
    for n in ('J2.compliance', 'J3.compliance', 'J4.compliance'):
        assert abs(res.calibrated.get(n) - 0.004) < 4 * res.std[n] + 1e-4, n
    assert res.rms_after < 0.6 * plain.rms_after


def test_map_leaves_a_well_determined_calibration_within_its_std():
    """UR5e, 80 poses, free: auto: the default priors move no estimate beyond 0.2 std."""
    model = load_model(CONFIG / 'ur5e.yaml')
    truth = perturb(model, np.random.default_rng(11))
    sim = simulate_session(model, 80, seed=11, truth=truth, rate_hz=50, hold_s=1.0)
    q = hold_captures(sim)
    a = calibrate(model, q)
    b = calibrate(model, q, Options(prior_scale=1e6))       # priors far too wide to act
    assert a.estimator.has_priors and a.ident.estimated == b.ident.estimated
    for n in a.ident.estimated:
        assert abs(a.calibrated.get(n) - b.calibrated.get(n)) < 0.2 * b.std[n], n
    # no prior in the paper's model (dh, no uncertainty of an estimated parameter): ML
    paper = load_model(CONFIG / 'rv3aj_paper.yaml')
    assert not estimator_for(paper, paper.free).has_priors


def test_priors_are_rows_of_the_fit():
    """fun(x) of a MAP fit ends with (x - nominal) / sigma for every parameter with a prior."""
    model = load_model(CONFIG / 'ur5e.yaml')
    sim = simulate_session(model, 30, seed=2, rate_hz=50, hold_s=1.0)
    names = ['shoulder_lift_joint.theta_offset', 'elbow_joint.x', 'tool.z']
    est = estimator_for(model, names, 2.0)
    assert np.allclose(est.prior_sigma, [10.0, 2.0, 100.0])
    x = model.vector[model.layout.indices(names)] + [0.5, -0.3, 1.0]
    _, fun = fit(model, hold_captures(sim), names, x, Options(), est=est)
    r, J = fun(x)
    assert np.allclose(r[-3:], [0.05, -0.15, 0.01])
    assert np.allclose(J[-3:], np.diag([0.1, 0.5, 0.01]))


def test_cross_validation_is_deterministic_and_reported(tmp_path):
    """prior_scale: auto chooses among the scales (and the compliance); the same twice."""
    base = load_model(CONFIG / 'ur5e.yaml')
    d = base.to_dict()
    d['prior_scale'] = 'auto'
    model = model_from_dict(d)
    assert [c.prior_scale for c in candidates(model, model.free)] == list(PRIOR_SCALES)
    sim = simulate_session(base, 40, seed=4, rate_hz=50, hold_s=1.0)
    q = hold_captures(sim)
    a = calibrate(model, q)
    b = calibrate(model, q)
    assert a.selection['method'] == 'cross-validation' and a.selection['folds'] == 10
    assert a.selection == b.selection
    assert np.array_equal(a.calibrated.vector, b.calibrated.vector)
    chosen = a.selection['chosen']['prior_scale']
    best = min(c['cv_rms_mm'] for c in a.selection['candidates'])
    assert next(c for c in a.selection['candidates']
                if c['prior_scale'] == chosen)['cv_rms_mm'] == best
    assert a.estimator.prior_scale == chosen
    data = result_to_dict(a, q)
    assert data['selection']['chosen']['prior_scale'] == chosen
    assert data['estimation']['method'] == 'MAP'
    assert any('prior' in e for e in data['parameters'].values())
    assert 'model selection (10-fold cross-validation)' in format_table(a)


def test_cross_validation_may_leave_the_compliance_out():
    """With compliance among the candidates, leaving it out holds every compliance at 0."""
    base = load_model(CONFIG / 'rv3aj_paper.yaml')
    d = base.to_dict()
    d['compliance'] = {'joints': ['J2', 'J3'], 'bodies': point_mass_bodies(base)}
    d['prior_scale'] = 'auto'
    model = model_from_dict(d)
    sim = simulate_session(base, 40, seed=8, rate_hz=50, hold_s=1.0)      # no compliance
    res = calibrate(model, hold_captures(sim))
    cands = res.selection['candidates']
    assert {c['compliance'] for c in cands} == {False, True}
    if not res.selection['chosen']['compliance']:
        assert set(model.compliance_names) <= set(res.ident.held)
        assert all(res.calibrated.get(n) == 0.0 for n in model.compliance_names)


def test_rvcal_calibrate_prior_scale(tmp_path):
    """--prior-scale auto|S overrides the model's; nothing to choose is said as much."""
    import yaml
    paper = CONFIG / 'rv3aj_paper.yaml'
    s, out = tmp_path / 's', tmp_path / 'r.yaml'
    assert cli_main(['simulate', '--model', str(paper), '--out', str(s), '--poses', '30']) == 0
    assert cli_main(['calibrate', str(s), '--model', str(paper), '--prior-scale', 'auto',
                     '--out', str(out)]) == 0
    sel = yaml.safe_load(out.read_text())['selection']
    assert sel['method'] == 'none' and 'nothing to choose' in sel['why']
    assert cli_main(['calibrate', str(s), '--model', str(paper), '--prior-scale', '-2']) == 2
