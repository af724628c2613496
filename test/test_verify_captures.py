"""
Captures made with the recorder's ``role: verify``, read offline (no ROS).

The live calibrator keeps them out of the fit and reports their realised error; ``rvcal
calibrate`` on the session log must do the same (live and offline answer alike), and
``rvcal verify --verify-captures`` judges a result on them alone.
"""
import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main
from rvcal_ros.estimation.calibrate import calibrate, instrument_baseline
from rvcal_ros.estimation.verify import held_out
from rvcal_ros.model import load_model
from rvcal_ros.simulate import simulate_session
from session_helpers import recorder_session

from ros_helpers import MODEL

VERIFY = (3, 9, 15)


@pytest.fixture(scope='module')
def session(tmp_path_factory):
    model = load_model(MODEL)
    q = simulate_session(model, 20, seed=4, rate_hz=20.0, hold_s=0.5).hold_means()
    path = tmp_path_factory.mktemp('verify') / 'session.mcap'
    recorder_session(path, model, q, discards=(), verify=VERIFY, attachment=False)
    return model, q, path


def test_offline_calibration_keeps_verify_captures_out_and_reports_them(session, tmp_path,
                                                                        capsys):
    model, q, path = session
    out = tmp_path / 'result.yaml'
    assert main(['calibrate', str(path), '--model', MODEL, '--out', str(out)]) == 0
    text = capsys.readouterr()
    assert '3 verify captures (role verify) kept out of the fit' in text.err
    assert 'verify: 3 poses kept out of the fit' in text.out
    data = yaml.safe_load(out.read_text())
    fit = [i for i in range(len(q)) if i not in VERIFY]
    res = calibrate(model, q[fit])
    for name, p in data['parameters'].items():
        assert p['calibrated'] == pytest.approx(res.calibrated.get(name), abs=1e-6), name
    want = held_out(res, q[list(VERIFY)], baseline=instrument_baseline(model, q[fit])[0])
    ver = data['verify']
    assert ver['indices'] == list(VERIFY) and ver['poses'] == 3
    for k in ('rms_mm', 'max_mm', 'nominal_rms_mm', 'predicted_rms_mm'):
        assert ver[k] == pytest.approx(want[k], abs=1e-4), k
    assert data['poses']['total'] == len(q)

    # verify on those captures alone, from the result file: the same figures
    vout = tmp_path / 'verify.yaml'
    assert main(['verify', str(out), str(path), '--verify-captures', '--out', str(vout)]) == 0
    doc = yaml.safe_load(vout.read_text())
    assert doc['all']['poses'] == 3
    assert doc['all']['rms_mm'] == pytest.approx(want['rms_mm'], abs=1e-4)
    # without the flag: every pose of the session, 17 of them fitted: refused, unless
    # --allow-fitted (then counted)
    capsys.readouterr()
    assert main(['verify', str(out), str(path), '--out', str(tmp_path / 'all.yaml')]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and 'is the one the calibration was fitted to' in err[-1]
    assert '--allow-fitted' in err[-1] and not (tmp_path / 'all.yaml').exists()
    assert main(['verify', str(out), str(path), '--allow-fitted', '--out',
                 str(tmp_path / 'all.yaml')]) == 0
    doc = yaml.safe_load((tmp_path / 'all.yaml').read_text())
    assert doc['all']['poses'] == len(q) and doc['all']['fitted_poses'] == len(q) - 3
    assert 'not a verification' in capsys.readouterr().err


def test_a_session_without_verify_captures_is_calibrated_as_before(tmp_path, capsys):
    model = load_model(MODEL)
    q = simulate_session(model, 16, seed=5, rate_hz=20.0, hold_s=0.5).hold_means()
    path = tmp_path / 'plain.mcap'
    recorder_session(path, model, q, discards=(), attachment=False)
    out = tmp_path / 'r.yaml'
    assert main(['calibrate', str(path), '--model', MODEL, '--out', str(out)]) == 0
    text = capsys.readouterr()
    assert 'role verify' not in text.err and 'verify:' not in text.out
    data = yaml.safe_load(out.read_text())
    assert 'verify' not in data
    res = calibrate(model, q)
    name = next(iter(data['parameters']))
    assert data['parameters'][name]['calibrated'] == pytest.approx(
        res.calibrated.get(name), abs=1e-6)
    # --verify-captures on a session that has none: one line, exit 2
    assert main(['verify', str(out), str(path), '--verify-captures']) == 2
    assert 'has no verify capture' in capsys.readouterr().err
    assert np.isfinite(data['parameters'][name]['calibrated'])


def test_a_pose_table_keeps_the_verify_role_and_gives_the_sessions_result(session, tmp_path,
                                                                          capsys):
    """A table of the session has a role column; every reader keeps its verify rows out."""
    model, q, path = session
    table = tmp_path / 't.csv'
    assert main(['table', str(path), '--model', MODEL, '--out', str(table)]) == 0
    assert '3 verify captures' in capsys.readouterr().err
    lines = table.read_text().splitlines()
    assert lines[0].split(',')[-1] == 'role'
    assert [i for i, line in enumerate(lines[1:]) if line.endswith(',verify')] == list(VERIFY)
    bag, csv = tmp_path / 'bag.yaml', tmp_path / 'csv.yaml'
    assert main(['calibrate', str(path), '--model', MODEL, '--out', str(bag)]) == 0
    assert main(['calibrate', str(table), '--model', MODEL, '--out', str(csv)]) == 0
    text = capsys.readouterr()
    assert '3 verify captures (role verify) kept out of the fit' in text.err
    a, b = yaml.safe_load(bag.read_text()), yaml.safe_load(csv.read_text())
    assert a['parameters'] == b['parameters']
    assert a['verify'] == b['verify'] and b['verify']['indices'] == list(VERIFY)
    # the other readers of a table honour it too: info --model, plan --next
    assert main(['info', str(table), '--model', MODEL]) == 0
    assert '17 poses from table' in capsys.readouterr().out
    # verify --verify-captures reads the table's verify rows alone
    vout = tmp_path / 'v.yaml'
    assert main(['verify', str(bag), str(table), '--verify-captures', '--out',
                 str(vout)]) == 0
    assert yaml.safe_load(vout.read_text())['all']['rms_mm'] == a['verify']['rms_mm']


def test_a_table_role_other_than_calibrate_or_verify_is_refused(session, tmp_path, capsys):
    model, q, path = session
    table = tmp_path / 't.csv'
    assert main(['table', str(path), '--model', MODEL, '--out', str(table)]) == 0
    bad = tmp_path / 'bad.csv'
    bad.write_text(table.read_text().replace(',verify\n', ',check\n', 1))
    capsys.readouterr()
    assert main(['calibrate', str(bad), '--model', MODEL]) == 2
    err = capsys.readouterr().err
    assert "'check' is not a role (calibrate, verify or register)" in err and 'line 5' in err


def test_verify_refuses_a_session_of_another_placement(tmp_path, capsys):
    """Its recorded model has another pivot: the calibrated pivot is not the session's."""
    from pathlib import Path
    root = Path(MODEL).resolve().parents[1] / 'config'
    paper, cups = root / 'rv3aj_paper.yaml', root / 'rv3aj_paper_cups.yaml'
    cal, other, result = tmp_path / 'cal', tmp_path / 'other', tmp_path / 'r.yaml'
    assert main(['simulate', '--model', str(paper), '--out', str(cal), '--poses', '30',
                 '--seed', '2']) == 0
    assert main(['simulate', '--model', str(cups), '--out', str(other), '--poses', '12',
                 '--seed', '3']) == 0
    assert main(['calibrate', str(cal), '--model', str(paper), '--out', str(result)]) == 0
    capsys.readouterr()
    out = tmp_path / 'v.yaml'
    assert main(['verify', str(result), str(other), '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'recorded at another placement' in err[0], err
    assert 'pivot.x 200 against 417 mm' in err[0] and '--register N' in err[0]
    assert not out.exists()


def test_a_session_and_a_table_that_lost_its_roles_are_refused(session, tmp_path, capsys):
    """Another session holding the verify captures (or part of the fit) would leak them."""
    import csv
    model, q, path = session
    table = tmp_path / 't.csv'
    assert main(['table', str(path), '--model', MODEL, '--out', str(table)]) == 0
    rows = list(csv.reader(table.read_text().splitlines()))
    assert rows[0][-1] == 'role'

    def write(name, keep):
        with open(tmp_path / name, 'w', newline='') as f:
            csv.writer(f).writerows([rows[0][:-1]] + [r[:-1] for i, r in
                                                      enumerate(rows[1:]) if keep(i)])
        return str(tmp_path / name)
    lost = write('lost.csv', lambda i: True)              # every row, no role column
    verify_only = write('v.csv', lambda i: i in VERIFY)   # the verify rows, as calibrate
    for other, what in ((lost, 'share 17 of their poses'),
                        (verify_only, '3 verify captures (role verify) are also among')):
        capsys.readouterr()
        assert main(['calibrate', str(path), other, '--model', MODEL]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and what in err[0], err
