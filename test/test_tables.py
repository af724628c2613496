"""
Pose tables (CSV sessions), rvcal table, rvcal verify and rvcal import --measure.

Tables: the round trip (write, read back, the same numbers; a bag and its table calibrate
alike), ``--columns``, joint values somewhat outside the limits used and counted, every
bad input refused in one line with exit 2 and nothing written. Sessions with measured
values of each instrument through ``rvcal calibrate``. ``rvcal verify`` against an
independent computation (plain numpy forward kinematics of the result's model) on a
simulated held-out session, and its refusals.
"""
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main
from rvcal_ros.estimation.accuracy import predicted_residuals
from rvcal_ros.estimation.calibrate import calibrate
from rvcal_ros.model import load_model
from rvcal_ros.poses.table import (LIMIT_SLACK, TableError, parse_columns, parse_table,
                                   read_table, table_text, write_table)

from fk_helpers import instrument_errors
from instrument_helpers import paper_variant

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / 'config' / 'rv3aj_paper.yaml'
CELLS = ROOT / 'config' / 'rv3aj_paper_cells.yaml'


@pytest.fixture(scope='module')
def models(tmp_path_factory):
    """Model files of the three instruments."""
    root = tmp_path_factory.mktemp('models')
    out = {'ballbar': PAPER}
    for kind in ('point', 'distance'):
        path = root / f'{kind}.yaml'
        paper_variant(kind).save(path)
        out[kind] = path
    return out


@pytest.fixture(scope='module')
def sims(models, tmp_path_factory):
    """Per instrument: a simulated calibration table, its truth, and a held-out table."""
    root = tmp_path_factory.mktemp('sims')
    out = {}
    for kind, model in models.items():
        cal, val, truth = root / f'{kind}.csv', root / f'{kind}_val.csv', root / f'{kind}_t.yaml'
        assert main(['simulate', '--model', str(model), '--out', str(cal), '--poses', '40',
                     '--seed', '4', '--truth-out', str(truth)]) == 0
        assert main(['simulate', '--model', str(model), '--out', str(val), '--poses', '25',
                     '--seed', '9', '--true-model', str(truth)]) == 0
        out[kind] = (cal, val, truth)
    return out


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert err, 'no message'
    assert 'Traceback' not in '\n'.join(err)
    return err[-1]


# ----- the table format --------------------------------------------------------------------
@pytest.mark.parametrize('kind', ['ballbar', 'point', 'distance'])
def test_round_trip_is_exact(kind, tmp_path):
    model = load_model(PAPER) if kind == 'ballbar' else paper_variant(kind)
    rng = np.random.default_rng(1)
    lim = model.q_limits
    q = lim[:, 0] + rng.random((7, model.n_joints)) * (lim[:, 1] - lim[:, 0])
    k = {'ballbar': 0, 'point': 3, 'distance': 1}[kind]
    values = rng.normal(300.0, 100.0, (7, k)) if k else None
    path = tmp_path / 'poses.csv'
    write_table(path, model, q, values)
    back = read_table(path, model)
    assert np.array_equal(back.q, q)
    if k:
        np.testing.assert_allclose(back.values, values, rtol=1e-14)
        # and a second round trip gives the very same text
        write_table(tmp_path / 'again.csv', model, back.q, back.values)
        assert (tmp_path / 'again.csv').read_text() == path.read_text()
    else:
        assert back.values is None
    assert back.setups is None and back.ignored == [] and back.beyond == {}


def test_setup_column_and_columns_mapping():
    model = paper_variant('point')
    text = ('stamp,J5,J4,J3,J2,J1,px,py,pz,note\n'
            '1,0.1,0.2,0.3,0.4,0.5,1.0,2.0,3.0,a\n'
            '2,0.0,0.0,0.1,0.0,0.0,1.5,2.5,3.5,b\n')
    t = parse_table(text, model, parse_columns('x=px, y=py,z=pz'))
    np.testing.assert_array_equal(t.q[0], [0.5, 0.4, 0.3, 0.2, 0.1])    # model joint order
    np.testing.assert_allclose(t.values[1], [1500.0, 2500.0, 3500.0])   # m -> mm
    assert t.ignored == ['stamp', 'note']
    cells = load_model(CELLS)
    text = ','.join(cells.joint_names) + ',setup\n' + '\n'.join(
        ','.join(['0.1'] * 2 + ['0.5'] * 3) + f',{s}' for s in ('A', 'B', 'A')) + '\n'
    assert parse_table(text, cells).setups == ['A', 'B', 'A']


def test_values_somewhat_outside_limits_are_used_and_counted():
    model = load_model(PAPER)
    lim = model.q_limits
    q = np.tile(lim.mean(axis=1), (4, 1))
    span = lim[2, 1] - lim[2, 0]
    q[1, 2] = lim[2, 1] + 0.5 * LIMIT_SLACK * span
    q[3, 2] = lim[2, 0] - 0.2 * LIMIT_SLACK * span
    t = parse_table(table_text(model, q), model, source='p.csv')
    np.testing.assert_array_equal(t.q, q)
    assert t.beyond == {'J3': (2, q[1, 2])}
    line = t.limits_line(model)
    assert line.startswith('p.csv: 2 joint values outside') and 'J3' in line and \
        '\n' not in line


@pytest.mark.parametrize('text, where', [
    ('J1,J2,J3,J4\n0,0,0,0\n', "model joint 'J5'"),
    ('J1,J2,J3,J4,J_5,x,y,z\n0,0,0.1,0,0,1,1,1\n',
     "no column 'J5' for model joint 'J5' (did you mean 'J_5'?)"),
    ('J1,J2,J3,J4,J5,x,y\n0,0,0.1,0,0,1,1\n', "point measurement column 'z'"),
    ('J1,J2,J3,J4,J5,x,y,z\n0,0,0.1,0,0,1,1,1\n0,0,abc,0,0,1,1,1\n',
     "line 3 (pose 1), column 'J3': 'abc' is not a finite number (rad)"),
    ('J1,J2,J3,J4,J5,x,y,z\n0,0,0.1,0,0,1,1,\n', "line 2 (pose 0), column 'z': '' is not a "
     "finite number (m)"),
    ('J1,J2,J3,J4,J5,x,y,z\n0,0,0.1,0,0,1,nan,1\n', "column 'y': 'nan'"),
    ('J1,J2,J3,J4,J5,x,y,z\n0,0,0.1,0,0,1,1,1\n0,0,45,0,0,1,1,1\n',
     "line 3 (pose 1), column 'J3': 45 rad is far outside"),
    ('J1,J2,J3,J4,J5,x,y,z\n0,0,0.1,0,0,1,1\n', 'line 2 (pose 0) has 7 cells'),
    ('J1,J2,J3,J3,J5,x,y,z\n', "column 'J3' twice"),
    ('J1,J2,J3,J4,J5,x,y,z\n', 'no pose'),
    ('', 'empty'),
])
def test_bad_tables_name_the_problem(text, where):
    with pytest.raises(TableError) as exc:
        parse_table(text, paper_variant('point'), source='t.csv')
    msg = str(exc.value)
    assert where in msg and msg.startswith('t.csv') and '\n' not in msg


def test_bad_columns_option():
    for text, what in (('x', 'not NAME=COLUMN'), ('x=a,x=b', 'twice')):
        with pytest.raises(TableError, match=what):
            parse_columns(text)
    with pytest.raises(TableError, match="'w' is not a column of model"):
        parse_table('J1\n0\n', paper_variant('point'), {'w': 'x'})


# ----- rvcal calibrate, table and plan --next on tables ------------------------------------
def test_bag_and_its_table_calibrate_alike(tmp_path, capsys):
    bag, csv = tmp_path / 'bag', tmp_path / 'bag.csv'
    assert main(['simulate', '--model', str(PAPER), '--out', str(bag), '--poses', '25',
                 '--seed', '3', '--captures']) == 0
    assert main(['table', str(bag), '--model', str(PAPER), '--out', str(csv)]) == 0
    assert csv.read_text().splitlines()[0] == 'J1,J2,J3,J4,J5'
    r1, r2 = tmp_path / 'r1.yaml', tmp_path / 'r2.yaml'
    assert main(['calibrate', str(bag), '--model', str(PAPER), '--out', str(r1)]) == 0
    assert main(['calibrate', str(csv), '--model', str(PAPER), '--out', str(r2)]) == 0
    a, b = (yaml.safe_load(p.read_text()) for p in (r1, r2))
    a.pop('sessions'), b.pop('sessions')
    assert a == b
    assert set(a['baseline']['parameters']) == {'pivot.x', 'pivot.z'}
    # the table of a table is the same table
    again = tmp_path / 'again.csv'
    assert main(['table', str(csv), '--model', str(PAPER), '--out', str(again)]) == 0
    assert again.read_text() == csv.read_text()
    capsys.readouterr()
    assert main(['plan', '--model', str(PAPER), '--next', str(csv), '-k', '2']) == 0
    assert '25 poses captured' in capsys.readouterr().out


@pytest.mark.parametrize('kind', ['ballbar', 'point', 'distance'])
def test_calibrate_a_table_of_each_instrument(kind, models, sims, tmp_path, capsys):
    cal, _, truth_file = sims[kind]
    out = tmp_path / 'r.yaml'
    assert main(['calibrate', str(cal), '--model', str(models[kind]), '--out', str(out)]) == 0
    assert '40 poses from table' in capsys.readouterr().err
    res = yaml.safe_load(out.read_text())
    assert (res['model'].get('measurement') or {}).get('type', 'ballbar') == kind
    assert res['poses']['used'] >= 38
    # the residuals it reports, from the result file's numbers with the test's own numpy
    table = read_table(cal, load_model(models[kind]))
    rejected = {int(r) if not isinstance(r, dict) else int(r['pose'])
                for r in res['poses']['rejected']}
    used = [i for i in range(len(table.q)) if i not in rejected]
    assert len(used) == res['poses']['used']
    e = np.linalg.norm(_independent_rows(res['model'], table.q[used], table.values[used]
                                         if table.values is not None else None), axis=1)
    assert res['residuals_mm']['after_rms'] == pytest.approx(np.sqrt(np.mean(e ** 2)),
                                                             abs=2e-5)
    assert res['residuals_mm']['after_max'] == pytest.approx(e.max(), abs=2e-5)
    truth = load_model(truth_file)
    robot = [n for n, e in res['parameters'].items() if e['status'] == 'estimated'
             and load_model(models[kind]).layout.param(n).group == 'joint']
    assert robot
    for n in robot:            # the robot's parameters come back to the truth
        e = res['parameters'][n]
        assert abs(e['calibrated'] - truth.get(n)) < 6 * e['std'] + 1e-3, n
    assert res['residuals_mm']['after_rms'] < 0.3 * res['residuals_mm']['before_rms']
    assert 'baseline' in res


def _run_bad(argv, capsys):
    code = main(argv)
    return code, _err_line(capsys)


def test_calibrate_refusals_one_line_nothing_written(models, tmp_path, capsys):
    out = tmp_path / 'r.yaml'
    point = str(models['point'])
    for name, text, what in [
            ('few', 'J1,J2,J3,J4,J5,x,y,z\n0,0,0.1,0,0,1,1,1\n0.1,0.2,0.3,0.1,0,1,1.1,1\n',
             'needs at least 3 poses'),
            ('nojoint', 'J1,J2,J3,J4,x,y,z\n0,0,0.1,0,1,1,1\n',
             "model joint 'J5'"),
            ('nomeasure', 'J1,J2,J3,J4,J5\n0,0,0.1,0,0\n',
             "point measurement column 'x'"),
            ('text', 'J1,J2,J3,J4,J5,x,y,z\n0,0,0.1,0,0,1,1,1\n0,0,0.1,zero,0,1,1,1\n',
             "line 3 (pose 1), column 'J4'"),
            ('deg', 'J1,J2,J3,J4,J5,x,y,z\n0,0,0.1,0,0,1,1,1\n0,30,0.1,0,0,1,1,1\n',
             "line 3 (pose 1), column 'J2': 30 rad is far outside"),
    ]:
        path = tmp_path / f'{name}.csv'
        path.write_text(text)
        code, line = _run_bad(['calibrate', str(path), '--model', point, '--out', str(out)],
                              capsys)
        assert code == 2 and line.startswith('rvcal calibrate: error:') and what in line, line
        assert not out.exists()


def test_ignored_columns_named_once(models, sims, tmp_path, capsys):
    cal = sims['point'][0]
    lines = cal.read_text().splitlines()
    renamed = tmp_path / 'renamed.csv'
    renamed.write_text('\n'.join(
        [lines[0].replace('x,y,z', 'x1,y1,z1') + ',marker_std_mm']
        + [ln + ',0.1' for ln in lines[1:]]) + '\n')
    out = tmp_path / 'r.yaml'
    assert main(['calibrate', str(renamed), '--model', str(models['point']), '--columns',
                 'x=x1,y=y1,z=z1', '--out', str(out)]) == 0
    err = capsys.readouterr().err
    assert err.count('columns not read: marker_std_mm') == 1
    ref = tmp_path / 'ref.yaml'
    assert main(['calibrate', str(cal), '--model', str(models['point']), '--out',
                 str(ref)]) == 0
    a, b = (yaml.safe_load(p.read_text()) for p in (out, ref))
    assert a['parameters'] == b['parameters']


# ----- rvcal verify ---------------------------------------------------------------------------
def _nominal_dict(res: dict) -> dict:
    """Return the result's model dict with every free parameter back at nominal."""
    d = yaml.safe_load(yaml.safe_dump(res['model']))
    values = {n: e['nominal'] for n, e in res['parameters'].items()}
    values.update(res['baseline']['parameters'])
    for name, v in values.items():
        head, _, field = name.rpartition('.')
        if head == 'tool':
            d['tool'][field] = v
        elif head == 'frame':
            d['measurement']['frame'][field] = v
        elif head == 'pivot':
            d['pivot'][field] = v
        elif name in ('length0', 'bar_length'):
            d[name] = v
        else:
            next(j for j in d['joints'] if j['name'] == head)[field] = v
    return d


def _independent_rows(d: dict, q: np.ndarray, values) -> np.ndarray:
    """Return each pose's error (N, k) in mm, from the model dict alone (fk_helpers)."""
    return instrument_errors(d, q, values)


@pytest.mark.parametrize('kind', ['point', 'distance', 'ballbar'])
def test_verify_against_an_independent_computation(kind, models, sims, tmp_path, capsys):
    cal, val, _ = sims[kind]
    result, out = tmp_path / 'r.yaml', tmp_path / 'verify.yaml'
    assert main(['calibrate', str(cal), '--model', str(models[kind]), '--out',
                 str(result)]) == 0
    assert main(['verify', str(result), str(val), '--out', str(out)]) == 0
    printed = capsys.readouterr().out
    doc = yaml.safe_load(out.read_text())
    assert doc['rvcal_verify'] == 1 and doc['measurement'] == kind
    assert [s['name'] for s in doc['sessions']] == [str(val)]
    s = doc['sessions'][0]
    assert set(s) == {'name', 'poses', 'rms_mm', 'rms_axis_mm', 'max_mm', 'nominal_rms_mm',
                      'predicted_rms_mm', 'noise_rms_mm'}
    # the sessions' evidence decides (a ball-bar at one placement: refutes, never proves)
    assert doc['verdict']['evidence'] == ('forecast' if kind == 'ballbar' else 'verified')
    res = yaml.safe_load(result.read_text())
    model = load_model(models[kind])
    table = read_table(val, model)
    # the calibrated model's errors, from the result file's numbers with plain numpy
    e = _independent_rows(res['model'], table.q, table.values)
    norms = np.linalg.norm(e, axis=1)
    assert s['poses'] == len(table.q) == 25
    assert s['rms_mm'] == pytest.approx(np.sqrt(np.mean(norms ** 2)), abs=2e-5)
    assert s['max_mm'] == pytest.approx(norms.max(), abs=2e-5)
    if kind == 'point':
        np.testing.assert_allclose(s['rms_axis_mm'], np.sqrt(np.mean(e ** 2, axis=0)),
                                   atol=2e-5)
    else:
        assert s['rms_axis_mm'] is None
    # the nominal robot with the instrument's own parameters as the baseline fitted them
    eb = _independent_rows(_nominal_dict(res), table.q, table.values)
    assert s['nominal_rms_mm'] == pytest.approx(
        np.sqrt(np.mean(np.sum(eb ** 2, axis=1))), rel=1e-5, abs=1e-4)
    assert s['nominal_rms_mm'] > 3 * s['rms_mm']           # calibration helped, held out
    # the prediction: the seam's, from the in-memory calibration of the same poses
    cal_table = read_table(cal, model)
    mem = calibrate(model, cal_table.q, values=cal_table.values)
    pred = predicted_residuals(mem, table.q)
    assert s['predicted_rms_mm'] == pytest.approx(np.sqrt(np.mean(pred ** 2)), rel=2e-3)
    # held out, the realised error is about what was predicted (simulated: the model's noise)
    assert 0.6 < s['rms_mm'] / s['predicted_rms_mm'] < 1.6
    assert doc['all'] == {k: v for k, v in s.items() if k != 'name'}
    assert str(val) in printed and 'all' in printed


def test_verify_several_sessions_pool_into_all(models, sims, tmp_path):
    cal, val, _ = sims['point']
    result, out = tmp_path / 'r.yaml', tmp_path / 'v.yaml'
    assert main(['calibrate', str(cal), '--model', str(models['point']), '--out',
                 str(result)]) == 0
    # cal is the calibration's own table: refused, unless --allow-fitted (then counted)
    assert main(['verify', str(result), str(val), str(cal), '--out', str(out)]) == 2
    assert main(['verify', str(result), str(val), str(cal), '--allow-fitted', '--out',
                 str(out)]) == 0
    doc = yaml.safe_load(out.read_text())
    a, b = doc['sessions']
    assert 'fitted_poses' not in a and b['fitted_poses'] == 40 and b['fitted'] is True
    assert doc['all']['fitted_poses'] == 40 and doc['all']['fitted'] is True
    assert doc['all']['poses'] == a['poses'] + b['poses'] == 65
    pooled = math.sqrt((a['rms_mm'] ** 2 * a['poses'] + b['rms_mm'] ** 2 * b['poses']) / 65)
    assert doc['all']['rms_mm'] == pytest.approx(pooled, abs=1e-4)
    assert doc['all']['max_mm'] == max(a['max_mm'], b['max_mm'])


def test_verify_refuses_another_robot_or_instrument(models, sims, tmp_path, capsys):
    results = {}
    for kind in ('point', 'distance', 'ballbar'):
        results[kind] = tmp_path / f'{kind}.yaml'
        assert main(['calibrate', str(sims[kind][0]), '--model', str(models[kind]),
                     '--out', str(results[kind])]) == 0
    out = tmp_path / 'v.yaml'
    other_robot = tmp_path / 'six.csv'
    six = load_model(ROOT / 'config' / 'ur_like_6axis.yaml')
    other_robot.write_text(','.join(six.joint_names) + ',x,y,z\n'
                           + ','.join(['0.1'] * six.n_joints) + ',1,1,1\n')
    for result, session, what in (
            (results['point'], sims['distance'][1], "point measurement column 'x'"),
            (results['distance'], sims['point'][1], "distance measurement column"),
            (results['ballbar'], sims['point'][1], 'holds point measurements'),
            (results['ballbar'], sims['distance'][1], 'holds distance measurements'),
            (results['point'], other_robot, 'model joint'),
            (results['point'], sims['ballbar'][1], "point measurement column 'x'")):
        capsys.readouterr()
        code, line = _run_bad(['verify', str(result), str(session), '--out', str(out)],
                              capsys)
        assert code == 2 and line.startswith('rvcal verify: error:') and what in line, line
        assert not out.exists()
    code, line = _run_bad(['verify', str(tmp_path / 'none.yaml'), str(sims['point'][1])],
                          capsys)
    assert code == 2 and 'not found' in line
    model_as_result = models['point']
    code, line = _run_bad(['verify', str(model_as_result), str(sims['point'][1])], capsys)
    assert code == 2 and 'not a result file' in line


# ----- rvcal import --measure ---------------------------------------------------------------
def test_import_measure(tmp_path, capsys):
    urdf = str(ROOT / 'config' / 'ur5e.urdf')
    base = ['import', urdf, '--base', 'base_link', '--tip', 'tool0', '--ball', '0,0,100']
    out = tmp_path / 'p.yaml'
    assert main(base + ['--measure', 'point', '--topic-measure', '/tracker/point',
                        '--sigma-mm', '0.03', '--out', str(out)]) == 0
    m = load_model(out)
    assert m.measurement.type == 'point' and m.measurement.topic == '/tracker/point'
    assert m.measurement.sigma_mm == 0.03
    d = yaml.safe_load(out.read_text())
    assert 'pivot' not in d and 'bar_length' not in d and d['measurement']['frame'] == 'auto'
    out = tmp_path / 'd.yaml'
    assert main(base + ['--measure', 'distance', '--pivot', '400,0,50', '--length0', '300',
                        '--relative', '--out', str(out)]) == 0
    assert 'the default' in capsys.readouterr().err          # sigma_mm not given: said
    d = yaml.safe_load(out.read_text())
    assert d['measurement']['type'] == 'distance' and d['measurement']['relative'] is True
    assert d['length0'] == 300.0 and 'bar_length' not in d
    bad = tmp_path / 'bad.yaml'
    for extra, what in ((['--measure', 'point', '--pivot', '1,2,3'], 'does not take --pivot'),
                        (['--measure', 'distance'], 'needs --pivot'),
                        (['--measure', 'ballbar', '--pivot', '1,2,3'], 'needs --bar'),
                        (['--measure', 'point', '--sigma-mm', '-1'], '--sigma-mm must be')):
        code, line = _run_bad(base + extra + ['--out', str(bad)], capsys)
        assert code == 2 and what in line, line
        assert not bad.exists()


def test_verify_a_result_without_baseline(models, sims, tmp_path, capsys):
    cal, val, _ = sims['point']
    result, out = tmp_path / 'r.yaml', tmp_path / 'v.yaml'
    assert main(['calibrate', str(cal), '--model', str(models['point']), '--out',
                 str(result)]) == 0
    data = yaml.safe_load(result.read_text())
    data.pop('baseline')                      # a result written before verify existed
    result.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(['verify', str(result), str(val), '--out', str(out)]) == 0
    s = yaml.safe_load(out.read_text())['sessions'][0]
    assert s['nominal_rms_mm'] is None and s['rms_mm'] > 0 and s['predicted_rms_mm'] > 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if str(val) in ln)
    assert line.split()[4] == '-'                 # the nominal column: not known
