"""
Compensation of joint targets planned with the nominal model (core and ``rvcal compensate``).

The joint Jacobians of the one forward kinematics against finite differences; the
corrected joints put the calibrated arm's tool point (and, with six joints, its tip
frame) where the nominal model puts the target, judged by the test's own kinematics
(fk_helpers: numpy and scipy's Rotation, not the product's forward or rotation vector);
limits, singularities and bad files are refused with one line that names the target.
"""
import csv
import math

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st
from scipy.spatial.transform import Rotation

from rvcal_ros.cli import main
from rvcal_ros.compensation import CompensationError, compensate
from rvcal_ros.model import load_model
from rvcal_ros.model.kinematics import forward
from rvcal_ros.model.urdf import model_from_urdf

from conftest import PAPER, SIX
from fk_helpers import angle_deg, chain
from urdf_helpers import toy_urdf

# a 6-axis target well away from singularities, and one at the wrist singularity
SAFE = np.radians([10.0, -60.0, 80.0, -100.0, 60.0, 30.0])
WRIST_SINGULAR = np.radians([0.0, -90.0, 90.0, 0.0, 0.0, 0.0])


def _toy():
    return model_from_urdf(toy_urdf(), 'base', 'tool0', (15, -7, 60), (400, 100, 0), 350)


def _calibrated(model, seed, sd_deg=0.2, sd_mm=0.5):
    """Return the model with every chain and tool parameter moved a little (a calibration)."""
    rng = np.random.default_rng(seed)
    values = {p.name: model.get(p.name) + rng.normal(0, sd_deg if p.is_angle else sd_mm)
              for p in model.layout if p.group in ('joint', 'tool')}
    return model.with_values(values, name=model.name)


def _inside(model, rng, n, margin=0.1):
    lim = model.q_limits
    lo = np.maximum(lim[:, 0], -math.pi)
    hi = np.minimum(lim[:, 1], math.pi)
    span = hi - lo
    return rng.uniform(lo + margin * span, hi - margin * span, (n, model.n_joints))


# ===================================================================== joint Jacobians
@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10**6), which=st.sampled_from(['paper', 'six', 'toy']))
def test_joint_jacobians_match_finite_differences(seed, which):
    model = {'paper': lambda: load_model(PAPER), 'six': lambda: load_model(SIX),
             'toy': _toy}[which]()
    q = _inside(model, np.random.default_rng(seed), 4)
    kin = forward(model, q)
    jp, jw = kin.joint_jacobian()
    for j in range(model.n_joints):
        h = np.zeros(model.n_joints)
        h[j] = 1e-6
        a, b = forward(model, q + h, jacobians=False), forward(model, q - h, jacobians=False)
        dp = (a.E - b.E) / 2e-6
        W = (a.R_end - b.R_end) / 2e-6 @ kin.R_end.transpose(0, 2, 1)
        dw = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
        assert np.abs(dp - jp[:, :, j]).max() < 1e-5 * (1 + np.abs(dp).max())
        assert np.abs(dw - jw[:, :, j]).max() < 1e-7


# ===================================================================== the core
def _fk(model, q, tcp=None):
    """Return (points, frames) by the test's own kinematics (fk_helpers), not forward()."""
    d = model.to_dict()
    if tcp is not None:
        d['tool'] = dict(zip('xyz', map(float, tcp)))
    return chain(d, q)


def test_six_joints_meet_position_and_orientation():
    nominal = load_model(SIX)
    cal = _calibrated(nominal, 1)
    q_t = np.concatenate([SAFE[None], _inside(nominal, np.random.default_rng(2), 30, 0.2)])
    c = compensate(cal, nominal, q_t)
    ok = c.ok
    assert ok[0] and ok.sum() >= 20, c.why
    target_E, target_R = _fk(nominal, q_t[ok])
    got_E, got_R = _fk(cal, c.q[ok])
    assert np.abs(got_E - target_E).max() < 1e-6                          # mm
    assert angle_deg(got_R, target_R).max() < 1e-6
    assert c.orientation and np.all(c.error_mm[ok] < 1e-6)
    # the uncompensated error is what the calibration changed, and it was real
    before = _fk(cal, q_t[ok])[0]
    assert np.allclose(c.nominal_error_mm[ok], np.linalg.norm(before - target_E, axis=1))
    assert c.nominal_error_mm[ok].min() > 0.1
    # the Cartesian target for a controller's own IK is the nominal FK of the corrected
    cart_E, cart_R = _fk(nominal, c.q[ok])
    assert np.allclose(c.cartesian_mm[ok], cart_E)
    assert np.allclose(c.cartesian_R[ok], cart_R)
    assert np.all(c.q >= nominal.q_limits[:, 0]) and np.all(c.q <= nominal.q_limits[:, 1])


def test_nothing_to_correct_when_the_calibration_is_the_nominal():
    nominal = load_model(SIX)
    q_t = _inside(nominal, np.random.default_rng(3), 10, 0.2)
    c = compensate(nominal, nominal, q_t)
    assert np.array_equal(c.q, q_t) and all(w is None for w in c.why)


def test_five_joints_meet_the_position_and_improve_the_orientation():
    nominal = load_model(PAPER)
    cal = _calibrated(nominal, 4)
    q_t = _inside(nominal, np.random.default_rng(5), 40, 0.25)
    c = compensate(cal, nominal, q_t)
    assert not c.orientation                    # not checked: five joints cannot meet it
    ok = c.ok
    assert ok.sum() >= 30, c.why
    assert c.error_mm[ok].max() < 1e-6
    assert np.abs(_fk(cal, c.q[ok])[0] - _fk(nominal, q_t[ok])[0]).max() < 1e-6
    assert np.allclose(c.target_R[ok], _fk(nominal, q_t[ok])[1])
    # the orientation the met position allows can be further from the target's than the
    # planned joints' was (five joints cannot reach every orientation at a point), but
    # matching it as far as they can beats the planned joints and the position alone
    before = angle_deg(_fk(cal, q_t[ok])[1], c.target_R[ok])
    plain = compensate(cal, nominal, q_t, orientation=False)
    assert plain.error_mm[plain.ok].max() < 1e-6
    after = np.median(c.orientation_error_deg[ok])
    assert after < 0.7 * np.median(before)
    assert after < 0.5 * np.median(plain.orientation_error_deg[plain.ok])


def test_a_tcp_and_a_prismatic_joint():
    nominal = _toy()
    cal = _calibrated(nominal, 6)
    q_t = _inside(nominal, np.random.default_rng(7), 20, 0.2)
    tcp = (30.0, 10.0, 150.0)
    c = compensate(cal, nominal, q_t, tcp=tcp, orientation=False)
    ok = c.ok
    assert ok.sum() >= 15, c.why
    want = _fk(nominal, q_t[ok], tcp=tcp)[0]
    got = _fk(cal, c.q[ok], tcp=tcp)[0]
    assert np.abs(got - want).max() < 1e-6


def test_limits_and_singularities_are_named():
    nominal = load_model(SIX)
    cal = _calibrated(nominal, 1)
    lim = nominal.q_limits
    at_limit = SAFE.copy()
    at_limit[1] = lim[1, 1]                      # shoulder_lift at its upper limit (0)
    outside = SAFE.copy()
    outside[2] = lim[2, 1] + 0.1
    c = compensate(cal, nominal, np.array([SAFE, WRIST_SINGULAR, outside, at_limit]))
    assert c.why[0] is None
    assert 'near a singularity' in c.why[1] and 'wrist' in c.why[1]
    assert c.why[2].startswith('elbow_joint = 165.7') and 'outside its limits' in c.why[2]
    if c.why[3] is not None:                     # when the fix needs to pass the limit
        assert 'shoulder_lift_joint at its limit' in c.why[3]
    assert c.q[3, 1] <= lim[1, 1]
    line = c.refusal(['a', 'b', 'c', 'd'])
    assert '\n' not in line and 'target b:' in line and 'target c:' in line


def test_a_limit_that_blocks_the_correction_is_refused():
    nominal = load_model(SIX)
    cal = nominal.with_values({'shoulder_lift_joint.theta_offset': -0.5})
    q = SAFE.copy()
    q[1] = nominal.q_limits[1, 1]                # at 0, and the fix needs +0.5 deg
    c = compensate(cal, nominal, q[None])
    assert c.why[0] is not None and 'shoulder_lift_joint at its limit' in c.why[0]
    assert c.q[0, 1] == nominal.q_limits[1, 1]


def test_bad_arguments_are_refused():
    nominal = load_model(SIX)
    with pytest.raises(CompensationError, match='expected 6 joint values'):
        compensate(nominal, nominal, np.zeros((2, 5)))
    with pytest.raises(CompensationError, match='other joints'):
        compensate(nominal, load_model(PAPER), np.zeros((1, 6)))
    with pytest.raises(CompensationError, match='tolerance_mm must be a positive'):
        compensate(nominal, nominal, SAFE, tolerance_mm=0.0)
    c = compensate(nominal, nominal, np.array([SAFE, SAFE * np.nan]))
    assert c.why[0] is None and 'not a finite number' in c.why[1]


# ===================================================================== rvcal compensate
@pytest.fixture(scope='module')
def result_file(tmp_path_factory):
    """Write the result file of a calibration of the 6-axis DH arm that moved it."""
    from rvcal_ros.estimation.calibrate import calibrate
    from rvcal_ros.output.result import result_yaml
    from rvcal_ros.planning.reachable import sample_reachable
    from rvcal_ros.simulate import perturb
    nominal = load_model(SIX)
    rng = np.random.default_rng(8)
    truth = perturb(nominal, rng)
    res = calibrate(nominal, sample_reachable(truth, 60, rng))
    path = tmp_path_factory.mktemp('compensate') / 'result.yaml'
    path.write_text(result_yaml(res))
    return path


def _run(argv, capsys):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def _targets_yaml(path, q):
    nominal = load_model(SIX)
    rows = [{'name': f'p{i}', **dict(zip(nominal.joint_names, map(float, np.degrees(qi))))}
            for i, qi in enumerate(q)]
    path.write_text(yaml.safe_dump(rows))


def test_yaml_in_yaml_out(tmp_path, capsys, result_file):
    cal = load_model(result_file)
    nominal = load_model(SIX)
    q_t = np.concatenate([SAFE[None], _inside(nominal, np.random.default_rng(9), 5, 0.3)])
    q_t[:, 4] = np.radians(60.0)                 # away from the wrist singularity
    targets = tmp_path / 'program.yaml'
    _targets_yaml(targets, q_t)
    out = tmp_path / 'corrected.yaml'
    rc, _, err = _run(['compensate', str(result_file), '--targets', str(targets), '--out',
                       str(out)], capsys)
    assert rc == 0, err
    assert '6 targets of ur_like_6axis compensated' in err
    data = yaml.safe_load(out.read_text())
    assert data['rvcal_compensation'] == 1 and data['orientation'] == 'matched'
    assert [t['name'] for t in data['targets']] == [f'p{i}' for i in range(6)]
    q_c = np.radians([[t['corrected'][j] for j in cal.joint_names] for t in data['targets']])
    want_E, want_R = _fk(nominal, q_t)
    got_E, got_R = _fk(cal, q_c)
    assert np.abs(got_E - want_E).max() < 1e-5            # the file keeps 1e-9 deg
    assert angle_deg(got_R, want_R).max() < 1e-6
    cart = np.array([[t['cartesian'][c] for c in 'xyz'] for t in data['targets']])
    assert np.abs(cart - _fk(nominal, q_c)[0]).max() < 1e-5
    t0 = data['targets'][0]['cartesian']
    # URDF's rpy: fixed axes X, Y, Z (scipy's lower-case 'xyz')
    R = Rotation.from_euler('xyz', [t0['roll'], t0['pitch'], t0['yaw']], degrees=True)
    assert np.abs(R.as_matrix() - _fk(nominal, q_c[:1])[1][0]).max() < 1e-8
    assert data['summary']['compensated_error_mm']['max'] < 1e-6


def test_csv_in_csv_out_with_a_tcp(tmp_path, capsys, result_file):
    cal = load_model(result_file)
    nominal = load_model(SIX)
    q_t = _inside(nominal, np.random.default_rng(10), 4, 0.3)
    q_t[:, 4] = np.radians(-70.0)
    targets = tmp_path / 'program.csv'
    with open(targets, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['name', *nominal.joint_names, 'speed'])
        for i, row in enumerate(q_t):
            w.writerow([f'pick{i}', *(repr(float(v)) for v in row), '0.5'])
    out = tmp_path / 'corrected.csv'
    rc, _, err = _run(['compensate', str(result_file), '--targets', str(targets), '--out',
                       str(out), '--tcp', '0,0,150'], capsys)
    assert rc == 0, err
    assert 'columns ignored: speed' in err
    rows = list(csv.DictReader(out.open()))
    assert [r['name'] for r in rows] == [f'pick{i}' for i in range(4)]
    q_c = np.array([[float(r[j]) for j in cal.joint_names] for r in rows])
    want = _fk(nominal, q_t, tcp=(0, 0, 150))[0]
    assert np.abs(_fk(cal, q_c, tcp=(0, 0, 150))[0] - want).max() < 1e-6
    xyz = np.array([[float(r[c]) for c in 'xyz'] for r in rows])       # metres
    assert np.abs(xyz * 1000 - _fk(nominal, q_c, tcp=(0, 0, 150))[0]).max() < 1e-6


@pytest.mark.parametrize('content, suffix, words', [
    ('- {shoulder_pan_joint: 0, shoulder_lift_joint: -60}\n', '.yaml',
     ["target 0 lacks joint 'elbow_joint'"]),
    ('- {shoulder_pan_joint: 0, shoulder_lift_joint: -60, elbow_joint: 80, wrist_1_joint: 0, '
     'wrist_2_joint: 60, wrist_3_joint: x}\n', '.yaml',
     ['target 0 wrist_3_joint must be a number', "'x'"]),
    ('- {shoulder_pan_joint: 0, shoulder_lift_joint: -60, elbow_joint: 80, wrist_1_joint: 0, '
     'wrist_2_joint: 60, wrist_3_joint: 0, wrist_4_joint: 1}\n', '.yaml',
     ["names joint 'wrist_4_joint'", 'which model', 'did you mean']),
    ('shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint\n'
     '0,0,0,0,0\n', '.csv', ["no column 'wrist_3_joint'"]),
    ('shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,'
     'wrist_3_joint\n0,-1,1,0,1,0\n0,-1,one,0,1,0\n', '.csv',
     ["line 3 (target 1), column 'elbow_joint': 'one' is not a finite number (rad)"]),
    ('shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,'
     'wrist_3_joint,name\n0,-1,1,0,1,0,"first\ntarget"\n0,-1,1,0,1,,second\n', '.csv',
     ["line 4 (target 1), column 'wrist_3_joint': '' is not a finite number (rad)"]),
    ('shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,'
     'wrist_3_joint,elbow_joint\n0,-1,1,0,1,0,1\n', '.csv',
     ["the header names column 'elbow_joint' twice"]),
    ('shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,'
     'wrist_3_joint\n', '.csv', ['no target (a header row only)']),
    ('shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,'
     'wrist_3_joint\n0,-1.5708,1.5708,0,0,0\n0.17,-1.05,1.40,-1.75,1.05,0.52\n', '.csv',
     ['2 of 2 targets cannot be compensated', 'target 0:', 'target 1:',
      'more than max_correction 0.001', 'nothing written']),
    ('shoulder_pan_joint,shoulder_lift_joint,elbow_joint,wrist_1_joint,wrist_2_joint,'
     'wrist_3_joint\n0,-1,3.0,0,1,0\n', '.csv',
     ["target 0: elbow_joint = 171.887 is outside its limits [-160, 160]"]),
    ('[]\n', '.txt', ['must end in .yaml, .yml or .csv']),
])
def test_bad_targets_are_one_line_and_write_nothing(tmp_path, capsys, result_file, content,
                                                    suffix, words):
    targets = tmp_path / f'targets{suffix}'
    targets.write_text(content)
    out = tmp_path / 'corrected.yaml'
    rc, _, err = _run(['compensate', str(result_file), '--targets', str(targets), '--out',
                       str(out), '--max-correction-deg', '0.001'], capsys)
    assert rc == 2 and not out.exists()
    assert err.count('\n') == 1 and all(w in err for w in words), err


def test_a_model_file_is_not_a_calibration(tmp_path, capsys, result_file):
    targets = tmp_path / 't.yaml'
    _targets_yaml(targets, SAFE[None])
    out = tmp_path / 'c.yaml'
    rc, _, err = _run(['compensate', str(SIX), '--targets', str(targets), '--out', str(out)],
                      capsys)
    assert rc == 2 and 'not a calibration result' in err and not out.exists()
    rc, _, err = _run(['compensate', str(result_file), '--targets', str(targets), '--out',
                       str(tmp_path / 'c.txt')], capsys)
    assert rc == 2 and 'must end in .yaml' in err


@pytest.mark.parametrize('which', ['six', 'paper'])
def test_velocities_and_accelerations_are_mapped_with_the_positions(which):
    from rvcal_ros.compensation.solve import compensate_path
    nominal = load_model(SIX if which == 'six' else PAPER)
    cal = _calibrated(nominal, 1)
    rng = np.random.default_rng(5)
    t = np.linspace(0.0, 1.0, 41)
    q0 = _inside(nominal, rng, 1, 0.3)[0]
    dq = rng.normal(0, 0.3, nominal.n_joints)
    q = q0 + np.outer(np.sin(t), dq)
    qd, qdd = np.outer(np.cos(t), dq), np.outer(-np.sin(t), dq)
    path = compensate_path(cal, nominal, q, qd, qdd)
    assert path.comp.ok.all(), path.comp.why
    # the corrected positions' own rates along the path
    rate = np.gradient(path.comp.q, t, axis=0)
    assert np.abs(rate[2:-2] - path.velocities[2:-2]).max() < 2e-3 * np.abs(qd).max()
    curv = np.gradient(rate, t, axis=0)
    assert np.abs(curv[4:-4] - path.accelerations[4:-4]).max() < 2e-2 * np.abs(qdd).max()
    assert compensate_path(cal, nominal, q).velocities is None


def test_a_path_through_a_singularity_is_refused_where_the_correction_swings():
    from rvcal_ros.compensation.solve import compensate_path
    nominal = load_model(SIX)
    cal = _calibrated(nominal, 1)
    rng = np.random.default_rng(6)                 # this path passes near the shoulder
    t = np.linspace(0.0, 1.0, 41)                  # singularity at t ~ 0.45
    q0 = _inside(nominal, rng, 1, 0.3)[0]
    q = q0 + np.outer(np.sin(t), rng.normal(0, 0.3, nominal.n_joints))
    plain = compensate(cal, nominal, q)
    assert plain.ok.all()                          # each point alone is within 10 deg
    swing = np.abs(np.diff(np.degrees(plain.q - q), axis=0)).max()
    assert swing > 10                              # but the correction flips between two
    path = compensate_path(cal, nominal, q)
    bad = path.comp.failed
    assert bad and all(10 <= i <= 25 for i in bad)
    assert 'near a singularity: the correction changes' in path.comp.why[bad[0]]
    assert compensate_path(cal, nominal, q[:8]).comp.ok.all()
