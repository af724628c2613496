"""
The one calibration use case (rvcal_ros/pipeline.py), without ROS.

``rvcal calibrate`` maps its session logs and options, the live calibrator its pose list
and parameters, to the same :func:`calibrate_session`: for the same poses they give the
same report (fit, accuracy, verdict, verify figures, geometry-only section).
"""
import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main
from rvcal_ros.model import load_model
from rvcal_ros.pipeline import (CalibrationOptions, CalibrationReport, VerifyPoses,
                                calibrate_session, live_poses, load_session, load_sessions)
from rvcal_ros.simulate import simulate_session
from session_helpers import recorder_session

from ros_helpers import MODEL

VERIFY = (3, 9, 15)


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    model = load_model(MODEL)
    q = simulate_session(model, 20, seed=4, rate_hz=20.0, hold_s=0.5).hold_means()
    path = tmp_path_factory.mktemp('pipeline') / 'session.mcap'
    recorder_session(path, model, q, discards=(), verify=VERIFY, attachment=False)
    return model, q, path


def _offline(model, path) -> CalibrationReport:
    """Compute what rvcal calibrate SESSION --allow-missing-setups does."""
    poses, fitted = load_sessions([path], model, allow_missing=True)
    return calibrate_session(poses, fitted, CalibrationOptions())


def _live(model, path) -> CalibrationReport:
    """Compute what the live calibrator does with the same poses (its pose list's terms)."""
    s = load_session(path, model)
    fit = s.poses.q
    v = s.poses.verify
    verify = VerifyPoses(v['q'], [''] * len(v['q']), v['values'], list(v['indices']))
    poses, fitted = live_poses(model, 'live', fit, [''] * len(fit), list(s.poses.indices),
                               s.poses.total, list(s.poses.skipped_poses), s.poses.values,
                               verify)
    return calibrate_session(poses, fitted, CalibrationOptions(target_accuracy=0.1,
                                                               baseline=False))


def test_the_cli_and_the_node_paths_give_the_same_report(session):
    model, q, path = session
    off, live = _offline(model, path), _live(model, path)
    assert isinstance(off, CalibrationReport) and off.fit.n_poses == len(q) - len(VERIFY)
    a, b = off.result(), live.result()
    for key in ('parameters', 'residuals_mm', 'accuracy', 'verdict', 'identifiability',
                'verify', 'poses'):
        assert a[key] == b[key], key
    assert a['verify']['poses'] == len(VERIFY)
    assert np.array_equal(off.fit.calibrated.vector, live.fit.calibrated.vector)
    # what each writer adds: the offline file its sessions and baseline, the live its id
    assert 'baseline' in a and 'sessions' in a and 'session' not in a
    assert 'baseline' not in b and 'sessions' not in b and b['session'] == 'live'


def test_the_report_is_the_result_file_rvcal_calibrate_writes(session, tmp_path, capsys):
    model, q, path = session
    out = tmp_path / 'result.yaml'
    assert main(['calibrate', str(path), '--model', MODEL, '--out', str(out),
                 '--allow-missing-setups']) == 0
    capsys.readouterr()
    report = _offline(model, path)
    assert out.read_text() == report.result_yaml()
    assert yaml.safe_load(report.result_yaml()) == report.result()
    live = _live(model, path)       # the live one: one YAML document, the same content
    assert yaml.safe_load(live.result_yaml()) == live.result()


def test_a_bending_model_s_geometry_only_fit_is_judged_on_the_verify_captures_live_too(
        tmp_path, capsys):
    """The live result's geometry_only carries the verify figures, as rvcal calibrate's."""
    from conftest import ROOT
    m, table = tmp_path / 'ur.yaml', tmp_path / 'S.csv'
    assert main(['import', str(ROOT / 'config' / 'ur5e.urdf'), '--base', 'base_link',
                 '--tip', 'tool0', '--ball', '0,0,120', '--pivot', '500,-200,80', '--bar',
                 '400', '--compliance', '--out', str(m)]) == 0
    assert main(['simulate', '--model', str(m), '--out', str(table), '--poses', '40',
                 '--compliance', '0.005', '--truth-out', str(tmp_path / 't.yaml')]) == 0
    capsys.readouterr()
    lines = table.read_text().splitlines()
    roles = [f'{ln},{"verify" if k % 7 == 6 else "calibrate"}'
             for k, ln in enumerate(lines[1:])]
    table.write_text('\n'.join([lines[0] + ',role', *roles]) + '\n')
    model = load_model(m)
    off, live = _offline(model, table), _live(model, table)
    a, b = off.result()['geometry_only'], live.result()['geometry_only']
    assert a['verify']['poses'] == len(lines[1:]) // 7 and a['verify'] == b['verify']
    assert a == b
