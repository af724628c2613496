"""
Issue 20: evidence decides the verdict; the floor's own bound; a placement's blind spots.

Only held-out evidence gives ``met``; a forecast within the target is ``predicted`` (to
meet, not verified); a verify above the target is ``not met`` whatever the forecast; the
unexplained part is carried (its point estimate and its 95 % bound) whatever chi^2 says;
one ball-bar placement says what it cannot see.
"""
from __future__ import annotations

import inspect
import sys
from pathlib import Path

import numpy as np

from rvcal_ros.estimation import accuracy as AC
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.model import load_model
from rvcal_ros.pipeline import CalibrationOptions, VerifyPoses, calibrate_session, judge
from rvcal_ros.simulate import Unmodelled, perturb

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'bench'))
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'


def _point(n=40, seed=1, un=None):
    from bench_honesty import Holds, instruments
    model, _ = instruments()['point']
    sim = Holds(model, n, seed, perturb(model, np.random.default_rng(seed)),
                un or Unmodelled())
    return model, sim


def test_a_floor_too_small_to_be_significant_is_carried_with_its_bound():
    """chi^2 under its 99 % point: the floor estimate in the prediction, its bound above."""
    model, sim = _point(un=Unmodelled(compliance=0.0005), seed=0)
    res = calibrate(model, sim.q, values=sim.values)
    fit = res.fit
    assert fit.regime == 'consistent' and fit.floor_mm == 0.0
    assert 0.0 < fit.floor_point_mm < fit.floor_upper_mm
    d = fit.to_dict()
    assert d['unexplained_upper_mm'] > d['unexplained_estimate_mm'] > 0
    acc = AC.predict_accuracy(res, method='linear')
    el = np.sqrt(3.0)
    assert acc.floor_mm == np.float64(el * fit.floor_point_mm) or \
        abs(acc.floor_mm - el * fit.floor_point_mm) < 1e-12
    assert abs(acc.rms_mm - np.hypot(acc.parameters_rms_mm, acc.floor_mm)) < 1e-9
    assert acc.upper_mm >= np.hypot(acc.parameters_rms_mm, el * fit.floor_upper_mm)
    assert acc.to_dict()['floor_upper_mm'] > 0


def test_a_forecast_alone_is_at_best_predicted_and_evidence_decides():
    acc = AC.Accuracy(0.03, 0.04, 40, 40, 'linear', 0.03, None, quantity='position',
                      upper_mm=0.05)
    v = AC.verdict(acc, 0.1)
    assert v.status == 'predicted' and not v.ok and v.claims
    assert v.line.startswith('predicted to meet, not verified')
    assert v.to_dict()['evidence'] == 'forecast'
    bad = AC.verdict(acc, 0.1, evidence=AC.Evidence(5, 0.13, 0.2, ['B']))
    assert bad.status == 'not_met' and not bad.claims and bad.line.startswith('not met')
    good = AC.verdict(acc, 0.1, evidence=AC.Evidence(30, 0.04, 0.06, ['B']))
    assert good.status == 'met' and good.ok
    assert good.line.startswith('met (verified on 30 held-out poses at setup B: 0.04 mm, '
                                '95 % bound 0.06)')
    d = good.to_dict()
    assert d['evidence'] == 'verified' and d['poses'] == 30 and d['setups'] == ['B']
    assert d['realised_mm'] == 0.04 and d['upper_mm'] == 0.06
    wide = AC.verdict(acc, 0.1, evidence=AC.Evidence(3, 0.08, 0.3, []))
    assert wide.status == 'not_proven' and wide.line.startswith('not proven')


def test_verify_captures_above_the_target_say_not_met_whatever_the_forecast():
    """The demo's point case: forecast ok, 5 verify poses realised 0.10 mm: not met."""
    model, sim = _point(n=45, seed=3, un=Unmodelled(compliance=0.002))
    from rvcal_ros.pipeline import CalibrationPoses, PoseListing
    fit, ver = slice(0, 40), slice(40, 45)
    poses = CalibrationPoses(sim.q[fit], None, sim.values[fit],
                             PoseListing(list(range(40)), 45),
                             VerifyPoses(sim.q[ver], [None] * 5, sim.values[ver],
                                         list(range(40, 45))))
    opts = CalibrationOptions(advice=False, target_accuracy=0.1)
    report = calibrate_session(poses, model, opts)
    v = report.verdict
    figs = report.verify
    assert figs['noise_rms_mm'] > 0 and v.evidence is not None
    assert v.evidence.poses == 5
    # like with like: the noise model's part taken out of measured-minus-model
    assert v.evidence.realised_mm < figs['rms_mm']
    if v.evidence.realised_mm > 0.1:
        assert v.status == 'not_met'
    d = report.result()['verdict']
    assert d['evidence'] == 'verified' and d['poses'] == 5
    # a target the verify far exceeds: not met, though the forecast alone meets a looser
    loose = judge(report.fit, report.accuracy, v.evidence.realised_mm * 0.5, None, figs)
    assert loose.status == 'not_met'


def test_one_ball_bar_placement_says_what_it_cannot_see():
    model = load_model(PAPER)
    from bench_honesty import Holds
    sim = Holds(model, 40, 0, perturb(model, np.random.default_rng(0)), Unmodelled())
    res = calibrate(model, sim.q)
    acc = AC.predict_accuracy(res, method='linear')
    blind = AC.blind_spots(res)
    assert blind is not None and len(blind['directions']) == 2
    assert blind['tangential_rms_mm'] > 0 and 'cannot see along its sphere' in blind['line']
    v = judge(res, acc, 10.0)
    assert v.status == 'predicted' and v.to_dict()['blind'] == blind
    # verify poses at the same placement can refute, never prove
    figs = {'poses': 20, 'rms_mm': 0.001, 'noise_rms_mm': 0.0}
    same = judge(res, acc, 10.0, None, figs)
    assert same.status == 'predicted' and not same.ok
    refuted = judge(res, acc, 1e-4, None, {'poses': 20, 'rms_mm': 0.05, 'noise_rms_mm': 0.0})
    assert refuted.status == 'not_met'


def test_the_cli_and_node_calibrate_paths_are_short():
    from rvcal_ros.cli import cmd_calibrate
    from rvcal_ros.nodes.calibrator import Calibrator
    for f in (cmd_calibrate, Calibrator._calibrate):
        lines = [ln for ln in inspect.getsource(f).splitlines() if ln.strip()]
        assert len(lines) <= 30, (f.__name__, len(lines))


def test_plan_verify_proposes_a_placement_that_sees_across_the_bar(tmp_path, capsys):
    from rvcal_ros.cli import main as cli_main
    from rvcal_ros.planning.verify import seen_share
    from plan_helpers import read_pose_set
    from rvcal_ros.output.result import result_models
    import yaml
    s, r, v = tmp_path / 's', tmp_path / 'r.yaml', tmp_path / 'v.yaml'
    assert cli_main(['simulate', '--model', str(PAPER), '--out', str(s), '--poses', '30',
                     '--seed', '2']) == 0
    assert cli_main(['calibrate', str(s), '--model', str(PAPER), '--out', str(r)]) == 0
    data = yaml.safe_load(r.read_text())
    assert data['verdict']['status'] in ('predicted', 'not_proven', 'not_met')
    dirs = data['verdict']['blind']['directions']
    capsys.readouterr()
    assert cli_main(['plan', '--model', str(r), '--verify', '--out', str(v), '--poses',
                     '8']) == 0
    out = capsys.readouterr().out
    assert out.startswith('verify placement: the pivot at (')
    cal, _ = result_models(data)
    q = read_pose_set(v, cal)
    assert len(q) == 8
    # the verify placement's bars measure along what one placement cannot see
    import re
    piv = [float(x) for x in re.search(r'pivot at \(([^)]*)\)', out).group(1).split(',')]
    assert np.mean(seen_share(cal, q, piv, dirs)) > 0.6
    # not a single ball-bar placement's result: refused in one line, exit 2
    assert cli_main(['plan', '--model', str(PAPER), '--verify', '--out', str(v)]) == 2


def test_rvcal_verify_uses_the_same_verdict(tmp_path):
    """VERIFY.yaml's verdict: the sessions' evidence against the result's target."""
    from instrument_helpers import instrument_model
    from rvcal_ros.output.verify import Verifier, format_verify, verify_document
    from rvcal_ros.pipeline import CalibrationPoses, PoseListing
    from rvcal_ros.simulate import simulate_session
    model = load_model(instrument_model(tmp_path, 'point', sigma_mm=0.02))
    sim = simulate_session(model, 60, seed=5, rate_hz=20.0, hold_s=0.5)
    q, V = sim.hold_means(), sim.values
    poses = CalibrationPoses(q[:30], None, V[:30], PoseListing(list(range(30)), 30))
    data = calibrate_session(poses, model, CalibrationOptions(advice=False)).result()
    assert data['verdict']['evidence'] == 'forecast'
    # a verify session that disagrees by 0.3 mm per axis (an instrument moved): not met
    for shift, status in ((0.0, 'met'), (0.3, 'not_met')):
        data['verdict']['target_mm'] = 0.2
        doc = verify_document(Verifier(data, 'r.yaml'),
                              [('s2', q[30:], None, V[30:] + shift)])
        v = doc['verdict']
        assert v['status'] == status and v['evidence'] == 'verified', v
        assert v['poses'] == 30 and v['upper_mm'] > 0 and v['upper_mm'] >= v['realised_mm']
        assert doc['all']['noise_rms_mm'] > 0
        assert format_verify(doc).splitlines()[-1].startswith(f'verdict: {status[:3]}')


def test_ball_bar_verify_poses_at_one_placement_never_prove():
    """Three placements fitted, verify poses at one: the bar sees nothing across it."""
    from bench_honesty import Holds
    from rvcal_ros.estimation.verify import proves
    model = load_model(ROOT / 'config' / 'rv3aj_paper_cells.yaml')
    sim = Holds(model, 20, 0, perturb(model, np.random.default_rng(0)), Unmodelled())
    res = calibrate(model, sim.q, setup=sim.setup)
    acc = AC.predict_accuracy(res, method='linear')
    assert AC.blind_spots(res) is None              # three placements
    figs = {'poses': 30, 'rms_mm': 0.001, 'noise_rms_mm': 0.0}
    assert judge(res, acc, 100.0, None, figs, ['A']).status == 'predicted'
    assert judge(res, acc, 100.0, None, figs, ['A', 'B']).status == 'met'
    assert not proves(model, ['A']) and proves(model, ['A'], registered=True)
    assert proves(load_model(ROOT / 'config' / 'rv3aj_paper_point.yaml'), [])


def test_the_live_status_says_whether_the_session_is_verified():
    from rvcal_ros.output.status import status_text, status_values
    model = load_model(PAPER)
    q = np.radians(np.random.default_rng(0).uniform(-60, 60, (30, model.n_joints)))
    free = model.free
    targets = {n: 1e3 for n in free}
    values = status_values(model, q, free, targets, 5)
    assert values['ready']
    base = {'accuracy_mm': 0.04, 'method': 'linear', 'met': False}
    said = status_text(model, values, [], targets, None, 0.1, dict(
        base, status='predicted', claims=True, verified=False, line='predicted to meet, '
        'not verified: ...'))
    assert said.ready and said.message.startswith('ready, not verified: 30 poses')
    assert 'role verify' in said.message
    kv = dict(said.values)
    assert kv['verdict_status'] == 'predicted' and kv['verified'] == 'false'
    said = status_text(model, values, [], targets, None, 0.1, dict(
        base, met=True, status='met', claims=True, verified=True, line='met (verified on '
        '10 held-out poses: 0.03 mm, 95 % bound 0.05) ...'))
    assert said.ready and said.message.startswith('ready, verified: 30 poses; met (verified')
    said = status_text(model, values, [], targets, None, 0.1, dict(
        base, status='not_met', claims=False, verified=True, line='not met (verified ...'))
    assert not said.ready and said.message.startswith('calibrated, not ready')
