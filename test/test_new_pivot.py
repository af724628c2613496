"""
A single ball-bar placement verified at a new pivot, the core alone (no ROS).

The live guidance proposes the verify pivot (``pipeline.verify_guidance``); the recorder's
``setup`` names it with role verify (``poses/setups.py``); its first captures register
the pivot (bar and robot kept), the next are judged, and the one verdict takes them as
evidence that proves (``pipeline.judge``). ``rvcal verify --register`` of the same
captures gives the same figures.
"""
import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main
from rvcal_ros.errors import CaptureRefusal
from rvcal_ros.model import load_model
from rvcal_ros.pipeline import (CalibrationOptions, CalibrationPoses, PoseListing,
                                VerifyPoses, calibrate_session, verify_guidance)
from rvcal_ros.poses.setups import (default_register, min_register, register_problem,
                                    station_problem, station_role, station_text)
from rvcal_ros.poses.table import write_table
from rvcal_ros.simulate import simulate_session

from instrument_helpers import paper_variant
from ros_helpers import MODEL

N_FIT, N_REG, N_JUDGED = 40, 6, 12


def test_the_recorder_names_a_new_pivot_with_role_verify_only():
    """A typo of a calibrating setup stays refused; with role verify it is a new pivot."""
    model = load_model(MODEL)
    why = station_problem(model, 'V', 'calibrate')
    assert "setup 'V' is not in model 'rv3aj_paper' (it has one unnamed placement)" in why
    assert 'with role verify it names a new pivot' in why
    assert station_problem(model, 'V', 'verify') == ''
    assert station_problem(model, 'V.1', 'verify') != ''
    assert station_role(model, ['', 'V'], 'V', 'verify', 4) == 'register'
    assert station_role(model, ['V'] * 4, 'V', 'verify', 4) == 'verify'
    with pytest.raises(CaptureRefusal, match='set role verify first'):
        station_role(model, ['V'], 'V', 'calibrate', 4)        # the role set back
    assert station_text(model, ['V'], 'V', 4).startswith(
        'new pivot V: registering, 1 of 4 captures (the pivot alone is re-fitted on them, '
        'the bar and the robot kept)')
    assert 'registered on its first 4' in station_text(model, ['V'] * 4, 'V', 4)
    # 3 bars meet at two mirror points: at least 4 register captures
    assert min_register(model) == 4 and register_problem(model, 4) == ''
    assert default_register(model) == 6 and default_register(paper_variant('point')) == 4
    assert 'mirror images' in register_problem(model, 3)


def _said(model, report, plan):
    from rvcal_ros.output.status import calibrator_status, status_values
    from rvcal_ros.pipeline import live_verdict
    targets = {n: 0.05 for n in model.free}
    values = status_values(model, report.poses.q, report.fit.ident.estimated, targets, 5)
    return calibrator_status(model, values, [], targets, None, 0.1,
                             live_verdict(report, plan), '', [])


def _poses(q, verify=None, total=None):
    n = len(q)
    return CalibrationPoses(q, None, None, PoseListing(list(range(n)), total or n),
                            verify=verify)


def test_a_verify_pivot_registered_on_its_first_captures_proves_the_calibration(
        tmp_path, capsys):
    """
    The guidance's pivot, the truth's bar there: registered on 6, judged on 12.

    Without them the verdict is the forecast (blind across the bar) and the guidance
    proposes the pivot; with them the evidence is 'verified', the pivot alone re-fitted
    (its registration error under a mm), the realised error of the size predicted; the
    same captures through ``rvcal verify --register`` give the same figures and verdict.
    """
    model = load_model(MODEL)
    sim = simulate_session(model, N_FIT, seed=1, rate_hz=20.0, hold_s=0.5)
    q = sim.hold_means()
    opts = CalibrationOptions(baseline=False, advice=False)
    first = calibrate_session(_poses(q), model, opts)
    assert first.verdict.blind and first.verdict.evidence is None
    plan = verify_guidance(first)
    assert plan is not None and plan['setup'] == 'verify' and len(plan['poses']) == 12
    assert plan['seen'] > 0.5
    # the live status ends with it: where the pivot goes, the setup to name, the poses
    said = _said(model, first, plan)
    assert 'verify at a new pivot: move the pivot to (' in said.message, said.message
    assert 'rvcal param set /rvcal/recorder setup verify' in said.message
    kv = dict(said.values)
    assert kv['verify_setup'] == 'verify' and kv['verified'] == 'false'
    assert [float(x) for x in kv['verify_pivot_mm'].split()] == plan['pivot']
    assert 'verify_target_deg.12' in kv and 'verify_target_deg.13' not in kv
    # the bar at the proposed pivot on the true robot: another day's holds there
    pivot = dict(zip(('pivot.x', 'pivot.y', 'pivot.z'), plan['pivot']))
    there = sim.truth.with_values(pivot)
    s = simulate_session(model, N_REG + N_JUDGED, seed=9, truth=there, rate_hz=20.0,
                         hold_s=0.5)
    qv = s.hold_means()
    roles = ['register'] * N_REG + ['verify'] * N_JUDGED
    n = len(qv)
    ver = VerifyPoses(qv, ['V'] * n, None, list(range(N_FIT, N_FIT + n)), roles)
    report = calibrate_session(_poses(q, ver, N_FIT + n), model, opts)
    st = report.verify['stations']['V']
    assert report.verify['poses'] == 0
    assert st['placement'] == 'pivot' and st['registered'] == N_REG
    assert st['poses'] == N_JUDGED and st['noise_rms_mm'] > 0
    assert st['registration_rms_mm'] < 0.2 and st['rms_mm'] < 2.5 * st['predicted_rms_mm']
    judged = report.verdict.to_dict()
    assert judged['evidence'] == 'verified', judged
    assert judged['poses'] == N_JUDGED and judged['setups'] == ['V']
    assert verify_guidance(report) is None              # verified: nothing more to propose
    # the calibration's result file and a table of the same captures: rvcal verify
    result, table, out = tmp_path / 'r.yaml', tmp_path / 'v.csv', tmp_path / 'v.yaml'
    result.write_text(report.result_yaml())
    write_table(table, model, qv, roles=roles)
    capsys.readouterr()
    assert main(['verify', str(result), str(table), '--register', 'role=register',
                 '--out', str(out)]) == 0
    doc = yaml.safe_load(out.read_text())
    off = doc['all']
    assert off['registered']['poses'] == N_REG and off['poses'] == N_JUDGED
    assert off['registered']['rms_mm'] == pytest.approx(st['registration_rms_mm'], abs=2e-5)
    for k in ('rms_mm', 'max_mm', 'noise_rms_mm', 'registration_noise_rms_mm'):
        assert off[k] == pytest.approx(st[k], abs=2e-5), k
    assert off['predicted_rms_mm'] == pytest.approx(st['predicted_rms_mm'], rel=2e-3)
    v = doc['verdict']
    assert v['evidence'] == 'verified' and v['status'] == judged['status']
    for k in ('realised_mm', 'upper_mm'):
        assert v[k] == pytest.approx(judged[k], rel=1e-3), k
    print(f"\nnew pivot: registered {st['registration_rms_mm']:.4f} mm RMS on {N_REG}; "
          f"{N_JUDGED} judged: realised {st['rms_mm']:.4f} mm, predicted "
          f"{st['predicted_rms_mm']:.4f} mm; verdict {judged['status']} "
          f"({judged['realised_mm']:.4f}, bound {judged['upper_mm']:.4f})")
    assert np.isfinite(v['realised_mm'])


@pytest.mark.parametrize('kind, word', [('ballbar', 'pivot'), ('point', 'station')])
def test_verify_captures_name_a_new_pivot_a_pivot(kind, word, capsys):
    """`rvcal verify --verify-captures` leaves out a new placement's captures by its name."""
    from rvcal_ros.cli import _without_new_stations
    model = load_model(MODEL) if kind == 'ballbar' else paper_variant(kind)
    q = np.zeros((3, model.n_joints))
    got, _, rec = _without_new_stations('s', q, None, ['verify'] * 3,
                                        ['register', 'verify', 'verify'], model)
    assert len(got) == 0 and rec == []
    assert f'the captures of new {word} verify (3: registered live' in capsys.readouterr().err
