"""
``backlash: {sign: approach}``: the flank a joint rests on is the one it approached from.

The link lags its encoder by half the play against the joint's last motion into the pose
(the poses' order, or a table's ``approach.<joint>`` columns). Analytic Jacobians against
finite differences, the shift against the physics, the model file round trip, a simulated
arm whose gears have play calibrated back (the play recovered, the held-out error better
than without the block), and the refusals.
"""
from __future__ import annotations

import numpy as np
import pytest

from rvcal_ros.errors import ModelError
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.measurement import measurement_of
from rvcal_ros.model import model_from_dict
from rvcal_ros.model.kinematics import forward
from rvcal_ros.model.robot import approach_signs, model_from_yaml, with_approach
from rvcal_ros.simulate import Unmodelled, perturb, simulate_session
from test_compliance_all_joints import backlash_model, check_jacobians
from test_urdf_mimic import poses

PLAY = {'j1': 0.05, 'j2': 0.1, 'j3': 0.08}


def approach_model(values=None, **extra):
    model, d = backlash_model(values or PLAY, sign='approach', **extra)
    return model, d


def test_the_approach_signs_follow_the_pose_order():
    q = np.array([[0.0, 1.0], [0.5, 1.0], [0.2, 1.0], [0.2, 2.0], [0.3, 1.5]])
    assert approach_signs(q).tolist() == [[0, 0], [1, 0], [-1, 0], [-1, 1], [1, -1]]


def test_the_link_lags_its_encoder_against_the_approach():
    model, _ = approach_model()
    q = poses(model, 12, seed=3)
    s = np.random.default_rng(1).choice([-1.0, 0.0, 1.0], size=q.shape)
    m = with_approach(model, q, s)
    tight = m.with_values({f'{j}.backlash': 0.0 for j in PLAY})
    qq = q.copy()
    for j, n in enumerate(model.joint_names):
        if n in PLAY:
            qq[:, j] -= 0.5 * np.radians(PLAY[n]) * s[:, j]
    assert np.allclose(forward(m, q, False).E, forward(tight, qq, False).E, atol=1e-9)
    # a pose the table does not hold is not shifted; a fold of the poses keeps its signs
    assert np.allclose(forward(model, q, False).E, forward(tight, q, False).E, atol=1e-9)
    assert np.allclose(forward(m, q[3:7], False).E, forward(tight, qq[3:7], False).E,
                       atol=1e-9)
    check_jacobians(with_approach(model, poses(model, 5, seed=6),
                                  np.ones((5, model.n_joints))))


def test_the_sign_round_trips_and_load_stays_the_default():
    model, _ = approach_model()
    again = model_from_yaml(model.to_yaml())
    assert again.compliance.sign == 'approach'
    assert again.to_dict()['backlash']['sign'] == 'approach'
    plain, _ = backlash_model()
    assert plain.compliance.sign == 'load' and 'sign' not in plain.to_dict()['backlash']


def _held_out(model, res, fresh):
    cal = res.calibrated
    if cal.compliance is not None:
        cal = with_approach(cal, fresh.hold_means())
    err = measurement_of(cal).predict(cal, fresh.hold_means()) - fresh.values
    return float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))


@pytest.mark.parametrize('source', ['block', 'simulator'])
def test_a_simulated_arm_with_play_calibrates_back(source):
    """The truth's play by approach (the block's, or the simulator's own) is recovered."""
    model, _ = approach_model({'j2': 0.0, 'j3': 0.0} if source == 'block' else
                              {'j1': 0.0, 'j2': 0.0, 'j3': 0.0})
    rng = np.random.default_rng(3)
    if source == 'block':
        truth = perturb(model, rng).with_values({'j2.backlash': 0.3, 'j3.backlash': 0.2})
        un, play = None, {'j2': 0.3, 'j3': 0.2}
        geometric = model.geometry_only()
    else:                 # every revolute joint lags by 0.3 deg: the first hold's at random
        geometric = model.geometry_only()
        truth = perturb(geometric, rng)
        un, play = Unmodelled(backlash_deg=0.3), {'j1': 0.3, 'j2': 0.3, 'j3': 0.3}
    sim = simulate_session(model if un is None else geometric, n_poses=80, seed=5,
                           truth=truth, unmodelled=un)
    fresh = simulate_session(model if un is None else geometric, n_poses=40, seed=11,
                             truth=sim.truth if un is None else truth, unmodelled=un)
    q = sim.hold_means()
    res = calibrate(with_approach(model, q), q, values=sim.values)
    for j, b in play.items():
        assert res.calibrated.get(f'{j}.backlash') == pytest.approx(b, abs=0.05), j
    without = calibrate(geometric, q, values=sim.values)
    assert _held_out(model, res, fresh) < 0.7 * _held_out(geometric, without, fresh)


@pytest.mark.parametrize('sign', ['approch', 1, None])
def test_a_bad_sign_is_refused(sign):
    _, d = backlash_model(PLAY)
    d['backlash']['sign'] = sign
    with pytest.raises(ModelError, match='backlash.sign must be load or approach'):
        model_from_dict(d, '<bad>')


def test_bad_approach_columns_are_refused():
    model, _ = approach_model()
    q = poses(model, 4, seed=1)
    s = np.zeros(q.shape)
    s[2, 1] = 0.5
    with pytest.raises(ModelError, match=r'approach.j1 of pose 2 is 0.5: a direction is \+1'):
        with_approach(model, q, s)
    with pytest.raises(ModelError, match='signs for 4 poses'):
        with_approach(model, q, s[:3])
    twice = np.vstack([q, q[:1]])
    s = np.zeros(twice.shape)
    s[4, 0] = 1.0
    with pytest.raises(ModelError, match='poses 0 and 4 are at the same joint values'):
        with_approach(model, twice, s)
    plain, _ = backlash_model(PLAY)
    with pytest.raises(ModelError, match='need a backlash block with sign: approach'):
        with_approach(plain, q)


def _tables(tmp_path, model, sim, name, signs=None):
    from rvcal_ros.poses.table import table_text
    text = table_text(model, sim.hold_means(), sim.values)
    if signs is not None:            # the directions as columns, the rows shuffled
        lines = text.splitlines()
        cols = [f'approach.{n}' for n in model.joint_names]
        lines = [lines[0] + ',' + ','.join(cols)] + [
            line + ',' + ','.join(str(int(x)) for x in s) for line, s in zip(lines[1:], signs)]
        order = [0] + [1 + i for i in np.random.default_rng(2).permutation(len(lines) - 1)]
        text = '\n'.join(lines[i] for i in order) + '\n'
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize('columns', [False, True], ids=['pose order', 'approach columns'])
def test_rvcal_calibrate_and_verify_take_the_directions(tmp_path, capsys, columns):
    """A table in recorded order, or shuffled with approach.<joint> columns: the same fit."""
    import yaml
    from urdf_helpers import run_cli
    model, _ = approach_model({'j2': 0.0, 'j3': 0.0})
    truth = perturb(model, np.random.default_rng(3)).with_values(
        {'j2.backlash': 0.3, 'j3.backlash': 0.2})
    sim = simulate_session(model, n_poses=80, seed=5, truth=truth)
    fresh = simulate_session(model, n_poses=40, seed=11, truth=sim.truth)
    (tmp_path / 'm.yaml').write_text(model.to_yaml())
    signs = [approach_signs(s.hold_means()) if columns else None for s in (sim, fresh)]
    t1 = _tables(tmp_path, model, sim, 'train.csv', signs[0])
    t2 = _tables(tmp_path, model, fresh, 'fresh.csv', signs[1])
    rc, out, err = run_cli(['calibrate', t1, '--model', str(tmp_path / 'm.yaml'),
                            '--out', str(tmp_path / 'r.yaml')], capsys)
    assert rc == 0, err
    cal = yaml.safe_load((tmp_path / 'r.yaml').read_text())['model']
    assert cal['backlash']['sign'] == 'approach'
    assert cal['backlash']['joints']['j2'] == pytest.approx(0.3, abs=0.05)
    assert cal['backlash']['joints']['j3'] == pytest.approx(0.2, abs=0.05)
    rc, out, err = run_cli(['verify', str(tmp_path / 'r.yaml'), t2,
                            '--out', str(tmp_path / 'v.yaml')], capsys)
    assert rc == 0, err
    held = yaml.safe_load((tmp_path / 'v.yaml').read_text())['all']
    assert held['rms_mm'] < 1.2 * held['noise_rms_mm']       # each pose's flank known


def test_a_bad_approach_cell_is_refused_in_one_line(tmp_path, capsys):
    from urdf_helpers import run_cli
    model, _ = approach_model()
    sim = simulate_session(model, n_poses=12, seed=5)
    signs = approach_signs(sim.hold_means())
    signs[3, 2] = 2.0          # written 2
    t = _tables(tmp_path, model, sim, 'bad.csv', signs)
    (tmp_path / 'm.yaml').write_text(model.to_yaml())
    rc, out, err = run_cli(['calibrate', t, '--model', str(tmp_path / 'm.yaml')], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "column 'approach.j2': '2' is not a direction (+1, -1 or 0)" in err


def test_a_ball_bar_keeps_the_directions_of_its_poses_moved_onto_the_loop():
    """The identifiability is judged at poses moved onto the sphere: same flanks there."""
    from conftest import PAPER
    from rvcal_ros.model import load_model
    geometric = load_model(PAPER)
    d = geometric.to_dict()
    d['compliance'] = {'joints': [], 'bodies': {n: {'mass': 2.0, 'com': [0, 0, 0]}
                                                for n in geometric.joint_names}}
    d['backlash'] = {'joints': 'auto', 'sign': 'approach'}
    model = model_from_dict(d, '<paper, approach>')
    sim = simulate_session(geometric, n_poses=120, seed=5,
                           unmodelled=Unmodelled(backlash_deg=0.2))
    q = sim.hold_means()
    res = calibrate(with_approach(model, q), q)
    for j in ('J1', 'J2', 'J3', 'J4'):
        assert f'{j}.backlash' in res.ident.estimated
        assert res.calibrated.get(f'{j}.backlash') == pytest.approx(0.2, abs=0.03), j
    plain = calibrate(geometric, q)
    assert np.sqrt(np.mean(res.residual_after ** 2)) < 0.5 * np.sqrt(
        np.mean(plain.residual_after ** 2))


def test_the_live_calibrator_reads_the_flanks_from_the_capture_order():
    """The live path (live_parts, calibrate_live) gives each pose its flank as offline does."""
    import yaml
    from rvcal_ros.pipeline import calibrate_live, live_parts
    model, _ = approach_model({'j2': 0.0, 'j3': 0.0})
    truth = perturb(model, np.random.default_rng(3)).with_values(
        {'j2.backlash': 0.3, 'j3.backlash': 0.2})
    sim = simulate_session(model, n_poses=60, seed=5, truth=truth)
    q = sim.hold_means()
    n = len(q)
    part = live_parts(q, [''] * n, list(range(n)), [], list(range(n)), {}, sim.values)
    live = calibrate_live(model, None, n, part, 0.1)
    cal = yaml.safe_load(live.text)['model']['backlash']['joints']
    offline = calibrate(with_approach(model, q), q, values=sim.values).calibrated
    for j in ('j2', 'j3'):
        assert cal[j] == pytest.approx(offline.get(f'{j}.backlash'), abs=1e-6), j
        assert cal[j] == pytest.approx(truth.get(f'{j}.backlash'), abs=0.05), j
