"""
Re-registration of a moved instrument (``rvcal verify --register``), simulated, no ROS.

A calibration made with the tracker, pivot or station in one place is judged on a session
recorded with it somewhere else: only the instrument's own parameters are re-fitted on
the named poses, the others are judged with nothing else re-estimated.
"""
import csv

import numpy as np
import pytest
import yaml

from rvcal_ros.cli import main

from instrument_helpers import instrument_model
from ros_helpers import MODEL

SIM = ['--rate', '20', '--hold', '0.5']
MOVE = {'x': 200.0, 'yaw': 10.0}           # the tracker moved by 200 mm and 10 deg


def _moved(src, dst, frame=None, pivot=None):
    """Write a copy of model file ``src`` with its sensor frame or pivot moved."""
    d = yaml.safe_load(open(src))
    for k, v in (frame or {}).items():
        d['measurement']['frame'][k] += v
    for k, v in (pivot or {}).items():
        d['pivot'][k] += v
    with open(dst, 'w') as f:
        yaml.safe_dump(d, f, sort_keys=False)
    return str(dst)


def _read(path):
    return yaml.safe_load(open(path))


@pytest.fixture(scope='module')
def point(tmp_path_factory):
    """Return a point calibration whose model states its tracker frame, its truth, result."""
    tmp = tmp_path_factory.mktemp('register')
    auto = instrument_model(tmp, 'point', sigma_mm=0.05)
    cal, truth, result = tmp / 'cal.csv', tmp / 'truth.yaml', tmp / 'r.yaml'
    assert main(['simulate', '--model', auto, '--out', str(cal), '--poses', '40',
                 '--seed', '1', '--truth-out', str(truth), *SIM]) == 0
    # the model states the frame (where the tracker stood, as surveyed): free, started there
    d = _read(auto)
    d['measurement']['frame'] = dict(_read(truth)['measurement']['frame'])
    frame = [f'frame.{k}' for k in ('x', 'y', 'z', 'roll', 'pitch', 'yaw')]
    d['free'] = [n for n in d['free'] if n not in frame] + frame
    model = tmp / 'stated.yaml'
    with open(model, 'w') as f:
        yaml.safe_dump(d, f, sort_keys=False)
    assert main(['calibrate', str(cal), '--model', str(model), '--out', str(result)]) == 0
    return tmp, str(model), str(truth), str(result)


def test_a_moved_tracker_is_refused_then_registered(point, capsys):
    """
    Refused without --register (the session's recorded frame is another); with it, on 6.

    The judged error of the 14 other poses is the size predicted (with the registration's
    own uncertainty) and of the size a session of the tracker where it stood gives after
    the same registration; without it the frame's 200 mm show.
    """
    tmp, model, truth, result = point
    moved_model = _moved(model, tmp / 'moved_model.yaml', MOVE)
    moved_truth = _moved(truth, tmp / 'moved_truth.yaml', MOVE)
    bag, same = tmp / 'moved_bag', tmp / 'same.csv'
    assert main(['simulate', '--model', moved_model, '--true-model', moved_truth,
                 '--out', str(bag), '--poses', '20', '--seed', '5', '--captures',
                 *SIM]) == 0
    assert main(['simulate', '--model', model, '--true-model', truth, '--out', str(same),
                 '--poses', '20', '--seed', '5', *SIM]) == 0
    capsys.readouterr()
    out = tmp / 'v.yaml'
    assert main(['verify', result, str(bag), '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'recorded with another sensor frame' in err[-1], err
    assert 'frame.x' in err[-1] and '--register N' in err[-1], err
    assert not out.exists()
    assert main(['verify', result, str(bag), '--register', '6', '--out', str(out)]) == 0
    text = capsys.readouterr()
    assert 'registered on 6 poses' in text.out and '6 poses, 14 judged' in text.err
    doc = _read(out)
    s = doc['sessions'][0]
    assert s['poses'] == 14 and doc['all']['poses'] == 14
    assert s['registered']['poses'] == 6 and s['registered']['per'] is None
    reg = s['registered']['parameters']
    stated = _read(model)['measurement']['frame']
    assert reg['frame.x'] - stated['x'] == pytest.approx(200.0, abs=2.0)
    assert reg['frame.yaw'] - stated['yaw'] == pytest.approx(10.0, abs=0.1)
    assert s['rms_mm'] < 1.0 and s['registered']['rms_mm'] < 0.5
    assert 0.4 < s['rms_mm'] / s['predicted_rms_mm'] < 2.5
    # the tracker where it stood, registered on the same six: the same figure within noise
    sv = tmp / 'same.yaml'
    assert main(['verify', result, str(same), '--register', '6', '--out', str(sv)]) == 0
    plain = tmp / 'plain.yaml'
    assert main(['verify', result, str(same), '--out', str(plain)]) == 0
    here = _read(sv)['all']
    assert abs(here['rms_mm'] - s['rms_mm']) < here['predicted_rms_mm']
    assert here['predicted_rms_mm'] == pytest.approx(s['predicted_rms_mm'], rel=0.05)
    # the registration's own uncertainty: predicted above the unregistered prediction
    assert here['predicted_rms_mm'] > _read(plain)['all']['predicted_rms_mm']
    # no registration on the moved table (nothing recorded says it moved): 200 mm off
    table = tmp / 'moved.csv'
    assert main(['simulate', '--model', moved_model, '--true-model', moved_truth,
                 '--out', str(table), '--poses', '20', '--seed', '5', *SIM]) == 0
    off = tmp / 'off.yaml'
    assert main(['verify', result, str(table), '--out', str(off)]) == 0
    assert _read(off)['all']['rms_mm'] > 100.0


def _station_table(tmp, model, truth, frames, name, n=15, roles=5):
    """Write one table of two stations (the tracker set up twice): station, role columns."""
    rows = []
    for k, (station, move) in enumerate(frames.items()):
        t = _moved(truth, tmp / f'truth_{station}.yaml', move)
        part = tmp / f'part_{station}.csv'
        assert main(['simulate', '--model', model, '--true-model', t, '--out', str(part),
                     '--poses', str(n), '--seed', str(7 + k), '--force', *SIM]) == 0
        got = list(csv.reader(open(part)))
        head = got[0] + ['station', 'role']
        rows += [r + [station, 'stationing' if i < roles else 'check']
                 for i, r in enumerate(got[1:])]
    path = tmp / name
    with open(path, 'w', newline='') as f:
        csv.writer(f).writerows([head] + rows)
    return str(path)


def test_registered_per_station_on_the_stationing_rows(point, capsys):
    """Two stations in one table: a frame each, on its rows of role stationing."""
    tmp, model, truth, result = point
    frames = {'A': MOVE, 'B': {'y': -300.0, 'roll': 5.0}}
    table = _station_table(tmp, model, truth, frames, 'stations.csv')
    out = tmp / 'per.yaml'
    capsys.readouterr()
    assert main(['verify', result, table, '--register', 'role=stationing',
                 '--register-per', 'station', '--out', str(out)]) == 0
    # the registration reads its columns itself: none is said to be left unread
    assert 'columns not read' not in capsys.readouterr().err
    s = _read(out)['sessions'][0]
    assert s['poses'] == 20 and s['registered']['poses'] == 10
    assert s['registered']['per'] == 'station'
    groups = s['registered']['groups']
    assert sorted(groups) == ['A', 'B'] and all(g['poses'] == 5 and g['judged'] == 10
                                                for g in groups.values())
    stated = _read(model)['measurement']['frame']
    assert groups['B']['parameters']['frame.y'] - stated['y'] == pytest.approx(-300, abs=2)
    assert s['rms_mm'] < 1.0 and 0.4 < s['rms_mm'] / s['predicted_rms_mm'] < 2.5
    # what the prediction is made of: its parts' squares sum to it, here and over all
    for f in (s, _read(out)['all']):
        parts = f['predicted_parts_mm']
        assert sorted(parts) == ['calibration', 'registration', 'rows']
        assert np.hypot.reduce(list(parts.values())) == pytest.approx(
            f['predicted_rms_mm'], rel=1e-3)
        assert parts['registration'] > 0.0 and parts['rows'] > 0.0
    # one frame for both stations cannot fit them
    assert main(['verify', result, table, '--register', 'role=stationing']) == 0
    said = capsys.readouterr()
    assert 'registered on 10 poses' in said.out
    assert 'columns not read: station' in said.err      # read by nothing this time
    one = tmp / 'one.yaml'
    assert main(['verify', result, table, '--register', 'role=stationing', '--out',
                 str(one)]) == 0
    assert _read(one)['all']['rms_mm'] > 20.0


@pytest.mark.parametrize('args, why', [
    (['--register', 'role=stationing', '--register-per', 'stand'],
     "--register-per names column 'stand'"),
    (['--register', 'use=stationing'], "--register names column 'use'"),
    (['--register', 'role=survey'], "no row has role 'survey'"),
    (['--register', '2'], '2 registering poses cannot determine the sensor frame'),
    (['--register', '30'], 'none is left to judge'),
    (['--register', 'many'], "--register 'many': give N"),
    (['--register-per', 'station'], '--register-per COLUMN needs --register'),
])
def test_registration_refusals(point, args, why, capsys):
    """One line, exit 2, nothing written: a column or value missing, too few, none left."""
    tmp, model, truth, result = point
    table = tmp / 'stations.csv'
    if not table.exists():
        _station_table(tmp, model, truth, {'A': MOVE, 'B': {'y': -300.0}}, table.name)
    out = tmp / 'refused.yaml'
    capsys.readouterr()
    assert main(['verify', result, str(table), *args, '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert why in err[-1] and 'Traceback' not in '\n'.join(err), err
    assert not out.exists()


def test_a_ballbar_session_at_another_pivot_registers_the_pivot(tmp_path, capsys):
    """The paper's pivot moved to the cups' placement: refused, then registered on 8."""
    from pathlib import Path
    root = Path(MODEL).resolve().parents[1] / 'config'
    paper, cups = root / 'rv3aj_paper.yaml', root / 'rv3aj_paper_cups.yaml'
    cal, truth, result = tmp_path / 'cal', tmp_path / 'truth.yaml', tmp_path / 'r.yaml'
    assert main(['simulate', '--model', str(paper), '--out', str(cal), '--poses', '30',
                 '--seed', '2', '--truth-out', str(truth), '--captures', *SIM]) == 0
    assert main(['calibrate', str(cal), '--model', str(paper), '--out', str(result)]) == 0
    # the same robot, its pivot where the cups model has it (200 mm from the paper's 417)
    d, c = _read(truth), _read(cups)
    d['pivot'] = dict(c['pivot'])
    moved = tmp_path / 'moved_truth.yaml'
    with open(moved, 'w') as f:
        yaml.safe_dump(d, f, sort_keys=False)
    other = tmp_path / 'other'
    assert main(['simulate', '--model', str(cups), '--true-model', str(moved), '--out',
                 str(other), '--poses', '20', '--seed', '3', '--captures', *SIM]) == 0
    capsys.readouterr()
    assert main(['verify', str(result), str(other)]) == 2
    err = capsys.readouterr().err
    assert 'recorded at another placement' in err and '--register N' in err
    out = tmp_path / 'v.yaml'
    assert main(['verify', str(result), str(other), '--register', '8', '--out',
                 str(out)]) == 0
    s = _read(out)['sessions'][0]
    assert s['poses'] == 12 and s['registered']['poses'] == 8
    reg = s['registered']['parameters']
    for k in ('x', 'y', 'z'):
        assert reg[f'pivot.{k}'] == pytest.approx(c['pivot'][k], abs=1.0), reg
    assert s['rms_mm'] < 0.1 * s['nominal_rms_mm']
    assert 0.3 < s['rms_mm'] / s['predicted_rms_mm'] < 3.0
    # registered at a placement of its own, the ball-bar's verify poses can prove: the
    # verdict is decided by them (main's said 'not proven' whatever they showed)
    verdict = _read(out)['verdict']
    assert verdict['evidence'] == 'verified', verdict
    assert verdict['status'] in ('met', 'not_met'), verdict


def test_distance_stations_registered_per_station(tmp_path, capsys):
    """A distance instrument set up at two new stations: each station's pivot re-fitted."""
    model = instrument_model(tmp_path, 'distance', sigma_mm=0.02)
    cal, truth, result = tmp_path / 'cal.csv', tmp_path / 'truth.yaml', tmp_path / 'r.yaml'
    assert main(['simulate', '--model', model, '--out', str(cal), '--poses', '40',
                 '--seed', '4', '--truth-out', str(truth), *SIM]) == 0
    assert main(['calibrate', str(cal), '--model', model, '--out', str(result)]) == 0
    moves = {'east': {'x': 150.0, 'y': 250.0}, 'west': {'x': -100.0, 'z': 120.0}}
    rows = []
    for k, (station, move) in enumerate(moves.items()):
        t = _moved(truth, tmp_path / f't_{station}.yaml', pivot=move)
        part = tmp_path / f'{station}.csv'
        assert main(['simulate', '--model', model, '--true-model', t, '--out', str(part),
                     '--poses', '16', '--seed', str(11 + k), *SIM]) == 0
        got = list(csv.reader(open(part)))
        head = got[0] + ['station']
        rows += [r + [station] for r in got[1:]]
    table = tmp_path / 'stations.csv'
    with open(table, 'w', newline='') as f:
        csv.writer(f).writerows([head] + rows)
    out = tmp_path / 'v.yaml'
    capsys.readouterr()
    assert main(['verify', str(result), str(table), '--register', '6', '--register-per',
                 'station', '--out', str(out)]) == 0
    s = _read(out)['sessions'][0]
    assert s['poses'] == 20 and s['registered']['poses'] == 12
    pivot = _read(truth)['pivot']
    for station, move in moves.items():
        got = s['registered']['groups'][station]['parameters']
        for k in ('x', 'y', 'z'):
            assert got[f'pivot.{k}'] == pytest.approx(pivot[k] + move.get(k, 0.0),
                                                      abs=1.0), (station, got)
    assert s['rms_mm'] < 0.2 and 0.3 < s['rms_mm'] / s['predicted_rms_mm'] < 3.0
    # without re-registering, the calibrated station is 290 mm from either
    assert main(['verify', str(result), str(table), '--out', str(out)]) == 0
    assert _read(out)['all']['rms_mm'] > 50.0


def test_the_registered_prediction_is_the_size_realised():
    """
    Over sessions of a moved tracker, registered on 5 poses: realised RMS as predicted.

    The core alone (estimation/register.py): the first-order prediction with the
    registration's own uncertainty against the realised error of 11 judged poses each,
    over 10 sessions; the prediction without it (the calibration's frame) is too small.
    """
    from rvcal_ros.estimation.accuracy import predicted_residuals
    from rvcal_ros.estimation.calibrate import calibrate
    from rvcal_ros.estimation.register import register, registered_prediction
    from rvcal_ros.estimation.residual import rows
    from rvcal_ros.simulate import simulate_session
    from instrument_helpers import paper_variant
    model = paper_variant('point')
    sim = simulate_session(model, 40, seed=1, rate_hz=20.0, hold_s=0.5)
    res = calibrate(model, sim.hold_means(), values=sim.values)
    moved = sim.truth.with_values({'frame.x': sim.truth.get('frame.x') + 200.0,
                                   'frame.yaw': sim.truth.get('frame.yaw') + 10.0})
    real, pred, plain = [], [], []
    for seed in range(10):
        s = simulate_session(model, 16, seed=100 + seed, truth=moved, rate_hz=20.0,
                             hold_s=0.5)
        q, V = s.hold_means(), s.values
        reg = register(res.calibrated, q[:5], None, V[:5], res.estimator.weights)
        assert abs(reg.model.get('frame.x') - moved.get('frame.x')) < 5.0
        r = rows(reg.model, q[5:], jacobians=False, values=V[5:]).r
        real += list(np.sum(r ** 2, axis=1))
        pred += list(registered_prediction(res, reg, q[:5], None, q[5:]) ** 2)
        plain += list(predicted_residuals(res, q[5:]) ** 2)
    ratio = np.sqrt(np.mean(real) / np.mean(pred))
    assert 0.75 < ratio < 1.33, ratio
    assert np.sqrt(np.mean(real) / np.mean(plain)) > 1.2 * ratio


def test_the_registered_prediction_parts():
    """
    The registered prediction's parts: the calibration's, the registration's, the rows'.

    Their sum is the prediction squared, pose by pose; the registration's part is its
    covariance carried to the judged rows; fewer registering poses, a larger part.
    """
    from rvcal_ros.estimation.calibrate import calibrate
    from rvcal_ros.estimation.register import (PARTS, register, registered_parts,
                                               registered_prediction)
    from rvcal_ros.estimation.residual import rows
    from rvcal_ros.simulate import simulate_session
    from instrument_helpers import paper_variant
    model = paper_variant('point')
    sim = simulate_session(model, 40, seed=1, rate_hz=20.0, hold_s=0.5)
    res = calibrate(model, sim.hold_means(), values=sim.values)
    s = simulate_session(model, 16, seed=7, truth=sim.truth, rate_hz=20.0, hold_s=0.5)
    q, V = s.hold_means(), s.values
    own = []
    for n in (4, 8):
        reg = register(res.calibrated, q[:n], None, V[:n], res.estimator.weights)
        parts = registered_parts(res, reg, q[:n], None, q[8:])
        assert tuple(parts) == PARTS and all(np.all(v >= 0.0) for v in parts.values())
        assert np.allclose(np.sqrt(sum(parts.values())),
                           registered_prediction(res, reg, q[:n], None, q[8:]))
        Ap = rows(reg.model, q[8:], columns=reg.model.layout.indices(reg.names)).dr_dp
        Ap = Ap[:, :, reg.model.layout.indices(reg.names)]
        carried = np.einsum('nkp,pq,nkq->n', Ap, reg.covariance, Ap)
        assert np.allclose(parts['registration'], carried, rtol=1e-2)
        own.append(float(np.mean(parts['registration'])))
    assert own[0] > own[1]


def test_a_new_station_of_the_recorder_and_its_figures():
    """The recorder's new station (poses/setups.py) and the figures verify_captures gives."""
    from rvcal_ros.estimation.calibrate import calibrate
    from rvcal_ros.estimation.verify import verify_captures, verify_line
    from rvcal_ros.model import load_model
    from rvcal_ros.poses.setups import station_problem, station_role, station_text
    from rvcal_ros.simulate import simulate_session
    from instrument_helpers import paper_variant
    model = paper_variant('point')
    ballbar = load_model(MODEL)
    assert station_problem(model, 'B2') == '' and station_problem(model, 'B.2') != ''
    assert 'is not in model' in station_problem(ballbar, 'B2')    # a setup of a model
    taken = ['', '', 'B2']
    assert station_role(model, taken, '', 'calibrate', 4) == 'calibrate'
    assert station_role(model, taken, 'B2', 'calibrate', 4) == 'register'
    assert station_role(model, taken + ['B2'] * 3, 'B2', 'calibrate', 4) == 'verify'
    assert 'registering, 1 of 4' in station_text(model, taken, 'B2', 4)
    assert 'registered on its first 4' in station_text(model, taken + ['B2'] * 3, 'B2', 4)
    sim = simulate_session(model, 30, seed=1, rate_hz=20.0, hold_s=0.5)
    res = calibrate(model, sim.hold_means(), values=sim.values)
    moved = sim.truth.with_values({'frame.x': sim.truth.get('frame.x') + 200.0})
    s = simulate_session(model, 7, seed=9, truth=moved, rate_hz=20.0, hold_s=0.5)
    q, V = s.hold_means(), s.values
    roles = ['register'] * 4 + ['verify'] * 3
    got = verify_captures(res, q, ['B2'] * 7, V, None, list(range(7)), roles)
    st = got['stations']['B2']
    assert got['poses'] == 0 and st['registered'] == 4 and st['poses'] == 3
    assert st['rms_mm'] < 1.0 and st['predicted_rms_mm'] > 0
    assert 'station B2: registered on 4 captures' in verify_line(got)
    # two registering captures: not registered yet, said
    few = verify_captures(res, q[:3], ['B2'] * 3, V[:3], None, [0, 1, 2],
                          ['register'] * 2 + ['verify'])
    assert few['stations']['B2']['registration_rms_mm'] is None
    assert 'station B2: registering, 2 captures' in verify_line(few)
